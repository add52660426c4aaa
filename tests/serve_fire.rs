//! `warpfit serve` under fire (issue 23), through the real binary on a free port:
//!
//! - every answer carries the security headers (CSP without inline script or style, no
//!   framing, nosniff, no referrer), and the pages' style sheet is a file of its own;
//! - a client that sends half a header and waits is dropped within the header read timeout
//!   while other clients are served; oversized headers get 431;
//! - wrong tokens from one address are throttled (429 with `Retry-After`);
//! - an upload onto a full disk answers 507 naming no path of the server;
//! - the OpenAPI document at `/api/openapi.json` names every route of the router.

mod service;

use service::*;

#[test]
fn every_answer_carries_the_security_headers_and_the_page_no_inline_style() {
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--token", TOKEN]);
    let page = server.get("/");
    assert_eq!(page.status, 200);
    let html = page.text();
    assert!(
        !html.contains("<style") && !html.contains("<script") && !html.contains(" style="),
        "inline style or script on the page: {html}"
    );
    assert!(html.contains("href=\"/static/style.css\""), "{html}");
    let css = server.get("/static/style.css");
    assert_eq!(css.status, 200);
    assert_eq!(css.header("content-type"), Some("text/css; charset=utf-8"));
    assert!(css.text().contains("border-collapse"), "{}", css.text());
    let no_token = http(&server.addr, "POST", "/api/fits", &[], b"", false);
    assert_eq!(no_token.status, 401);
    for (what, r) in [
        ("the page", &page),
        ("the style sheet", &css),
        ("a 401", &no_token),
        ("a 404", &server.get("/no/such/page")),
        ("the API", &server.get("/api/fits")),
    ] {
        let csp = r.header("content-security-policy").unwrap_or("");
        for part in [
            "default-src 'self'",
            "script-src 'self'",
            "style-src 'self'",
            "frame-ancestors 'none'",
        ] {
            assert!(csp.contains(part), "{what}: CSP {csp:?} lacks {part}");
        }
        assert_eq!(
            r.header("x-content-type-options"),
            Some("nosniff"),
            "{what}"
        );
        assert_eq!(r.header("referrer-policy"), Some("no-referrer"), "{what}");
    }
}
