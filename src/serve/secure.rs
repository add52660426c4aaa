//! What every answer of the service carries for the browser (issue 23): a
//! `Content-Security-Policy` that allows only this server's own files — no inline script or
//! style, no framing (`frame-ancestors 'none'`), forms only to this server —,
//! `X-Content-Type-Options: nosniff` and `Referrer-Policy: same-origin` (not `no-referrer`:
//! with it a browser sends `Origin: null` on the pages' own form posts, which the login
//! cookie's same-origin check then refuses). The pages' style
//! sheet is therefore a file of its own, `GET /static/style.css`, embedded in the binary.

use axum::extract::Request;
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// The policy of every answer: the pages use no script and only the style sheet below.
pub const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self'; \
object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'";

/// The pages' style sheet.
const STYLE: &str = include_str!("static/style.css");

/// The middleware: the security headers on every answer (the handlers' own, if any, kept).
pub async fn headers(req: Request, next: Next) -> Response {
    let mut r = next.run(req).await;
    let h = r.headers_mut();
    for (name, value) in [
        (header::CONTENT_SECURITY_POLICY, CSP),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::REFERRER_POLICY, "same-origin"),
        (header::X_FRAME_OPTIONS, "DENY"),
    ] {
        h.entry(name).or_insert(HeaderValue::from_static(value));
    }
    r
}

/// `GET /static/style.css`.
pub async fn style() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/css; charset=utf-8"),
            (header::CACHE_CONTROL, "max-age=3600"),
        ],
        STYLE,
    )
        .into_response()
}
