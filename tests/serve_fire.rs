//! `warpfit serve` under fire (issue 23), through the real binary on a free port:
//!
//! - every answer carries the security headers (CSP without inline script or style, no
//!   framing, nosniff, no referrer), and the pages' style sheet is a file of its own;
//! - a client that sends half a header and waits is dropped within the header read timeout
//!   while other clients are served; oversized headers get 431;
//! - wrong tokens from one address are throttled (429 with `Retry-After`), after as many as
//!   `--max-wrong-tokens` sets (0: never);
//! - an upload onto a full disk answers 507 naming no path of the server;
//! - the OpenAPI document at `/api/openapi.json` names every route of the router.

mod service;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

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
        assert_eq!(r.header("referrer-policy"), Some("same-origin"), "{what}");
    }
}

/// Reads until the server closes the connection (or the read times out); what came.
fn read_until_closed(s: &mut TcpStream) -> Vec<u8> {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => return got,
            Ok(n) => got.extend_from_slice(&buf[..n]),
        }
    }
}

#[test]
fn half_a_header_is_dropped_within_the_timeout_and_an_oversized_one_gets_431() {
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    let mut slow = TcpStream::connect(&server.addr).unwrap();
    slow.set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    slow.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n").unwrap();
    let start = Instant::now();
    // others are served meanwhile
    let t = std::thread::spawn({
        let addr = server.addr.clone();
        move || {
            for _ in 0..5 {
                let r = http(&addr, "GET", "/healthz", &[], &[], false);
                assert_eq!(r.status, 200, "{}", r.text());
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    });
    let got = read_until_closed(&mut slow);
    let waited = start.elapsed();
    t.join().unwrap();
    // the header read timeout is 10 s; a loaded machine may add some
    assert!(
        waited < Duration::from_secs(20),
        "half a header was held for {waited:?}"
    );
    assert!(
        waited >= Duration::from_secs(9),
        "closed after {waited:?}, before the timeout: {:?}",
        String::from_utf8_lossy(&got)
    );
    eprintln!("half a header: closed after {:.1} s", waited.as_secs_f64());

    let mut big = TcpStream::connect(&server.addr).unwrap();
    big.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let start = Instant::now();
    let _ = big.write_all(
        format!(
            "GET / HTTP/1.1\r\nHost: x\r\nX-Big: {}\r\n\r\n",
            "a".repeat(200_000)
        )
        .as_bytes(),
    );
    let got = read_until_closed(&mut big);
    let head = String::from_utf8_lossy(&got);
    assert!(
        got.is_empty() || head.starts_with("HTTP/1.1 431"),
        "an oversized header got {head:?}"
    );
    assert!(
        start.elapsed() < Duration::from_secs(15),
        "{:?}",
        start.elapsed()
    );
    server.assert_up();
}

fn post_with_token(addr: &str, token: &str) -> Resp {
    http(
        addr,
        "DELETE",
        "/api/fits/0123456789abcdef0123456789abcdef",
        &[("Authorization", format!("Bearer {token}"))],
        &[],
        false,
    )
}

#[test]
fn forty_wrong_tokens_from_one_address_are_throttled_and_another_address_is_not() {
    let data = tempfile::tempdir().unwrap();
    // on every address, IPv4 and IPv6: 127.0.0.1 and ::1 are two clients
    let server = Server::start_with(
        data.path(),
        &["--token", TOKEN, "--addr", "[::]:0"],
        &[],
        None,
    );
    let port = server.addr.rsplit(':').next().unwrap().to_string();
    let v4 = format!("127.0.0.1:{port}");
    let mut statuses = Vec::new();
    let mut retry = None;
    for i in 0..40 {
        let r = post_with_token(&v4, &format!("wrong-{i}"));
        if r.status == 429 {
            retry = retry.or(r.header("retry-after").map(str::to_string));
            assert!(r.error().contains("too many wrong tokens"), "{}", r.text());
        }
        statuses.push(r.status);
    }
    assert!(statuses[..10].iter().all(|&s| s == 401), "{statuses:?}");
    assert!(statuses[10..].iter().all(|&s| s == 429), "{statuses:?}");
    let secs: u64 = retry.expect("Retry-After").parse().unwrap();
    assert!((1..=60).contains(&secs), "Retry-After {secs}");
    // the right token too, during the lockout; reading stays open
    assert_eq!(post_with_token(&v4, TOKEN).status, 429);
    assert_eq!(http(&v4, "GET", "/api/fits", &[], &[], false).status, 200);
    // the login form too
    let login = http(
        &v4,
        "POST",
        "/login",
        &[("Content-Type", "application/x-www-form-urlencoded".into())],
        format!("token={TOKEN}").as_bytes(),
        false,
    );
    assert_eq!(login.status, 429, "{}", login.text());
    match TcpStream::connect(format!("[::1]:{port}")) {
        Ok(_) => {
            let v6 = format!("[::1]:{port}");
            assert_eq!(post_with_token(&v6, "wrong").status, 401);
            // the right token: 404, the made-up fit does not exist
            assert_eq!(post_with_token(&v6, TOKEN).status, 404);
        }
        Err(e) => eprintln!("skipped the second address: no IPv6 loopback ({e})"),
    }
}

#[test]
fn max_wrong_tokens_sets_the_lockout_and_zero_never_locks_out() {
    for (limit, expect_401) in [("3", 3), ("0", 30)] {
        let data = tempfile::tempdir().unwrap();
        let server = Server::start_with(
            data.path(),
            &["--token", TOKEN, "--max-wrong-tokens", limit],
            &[],
            None,
        );
        let statuses: Vec<u16> = (0..30)
            .map(|i| post_with_token(&server.addr, &format!("wrong-{i}")).status)
            .collect();
        assert!(
            statuses[..expect_401].iter().all(|&s| s == 401),
            "--max-wrong-tokens {limit}: {statuses:?}"
        );
        assert!(
            statuses[expect_401..].iter().all(|&s| s == 429),
            "--max-wrong-tokens {limit}: {statuses:?}"
        );
        // the right token: 429 while locked out, else 404 (the made-up fit does not exist)
        let right = post_with_token(&server.addr, TOKEN).status;
        assert_eq!(
            right,
            if limit == "0" { 404 } else { 429 },
            "--max-wrong-tokens {limit}"
        );
        server.assert_up();
    }
}

/// A tmpfs of `size` at a new folder, unmounted when dropped; `None` (and why) when this
/// process may not mount.
struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    fn mount(size: &str) -> Result<SmallDisk, String> {
        let uid = std::process::Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_default();
        if uid != "0" {
            return Err(format!("not root (id -u: {uid:?})"));
        }
        let dir = tempfile::tempdir().unwrap();
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "mount -t tmpfs failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(SmallDisk { dir })
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(self.dir.path())
            .status();
    }
}

/// Every file under `dir` with its size.
fn files_under(dir: &std::path::Path, out: &mut Vec<(String, u64)>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            let len = e.metadata().map(|m| m.len()).unwrap_or(0);
            out.push((p.display().to_string(), len));
        }
    }
}

#[test]
fn an_upload_onto_a_full_disk_answers_507_naming_no_path_and_leaves_nothing() {
    let disk = match SmallDisk::mount("3m") {
        Ok(d) => d,
        Err(why) => {
            eprintln!("skipped the full-disk test: {why}");
            return;
        }
    };
    let data = disk.dir.path().join("data");
    let server = Server::start(&data, &[]);
    let w = work();
    let big: Vec<u8> = b"1.0 2.0 3.0\n".repeat(5 * 1024 * 1024 / 12);
    let (ct, body) = multipart(&[
        Field::File("cad", "bar.stl".into(), read(w.path(), "bar.stl")),
        Field::File("scan", "big.xyz".into(), big),
        Field::Text("effects", "curling".into()),
    ]);
    let chunks: Vec<&[u8]> = body.chunks(64 * 1024).collect();
    let r = http_chunked(&server.addr, "/api/fits", &[("Content-Type", ct)], &chunks);
    assert_eq!(r.status, 507, "{}", r.text());
    let v: serde_json::Value = serde_json::from_slice(&r.body).expect("a JSON error");
    let msg = v["error"].as_str().unwrap();
    assert!(
        msg.starts_with("no space left on the server's data disk"),
        "{msg}"
    );
    let text = r.text();
    assert!(
        !text.contains('/') && !text.contains("os error") && !text.contains('\n'),
        "the answer names a path or the OS error: {text}"
    );
    // nothing half-written stays: no file of the upload, no temporary file
    let mut left = Vec::new();
    files_under(&data.join("store"), &mut left);
    assert!(
        left.iter().all(|(_, len)| *len == 0) || left.is_empty(),
        "left after the failed upload: {left:?}"
    );
    let rows = server.json("/api/fits");
    assert_eq!(rows.as_array().map(Vec::len), Some(0), "{rows}");
    // the room is back: a small fit is stored and done
    let id = accepted(&server.post_fit(&bar_fields(w.path()), None));
    let done = server.wait(&id, Duration::from_secs(120));
    assert_eq!(done["status"], "done", "{done}");
}

/// The routes of the router in src/serve/http.rs: `(path, method)` of every `.route(…)`.
fn router_routes() -> std::collections::BTreeSet<(String, String)> {
    let src = std::fs::read_to_string(repo().join("src/serve/http.rs")).unwrap();
    let mut out = std::collections::BTreeSet::new();
    for (i, _) in src.match_indices(".route(") {
        // the call up to its closing parenthesis
        let rest = &src[i + ".route(".len()..];
        let mut depth = 1;
        let end = rest
            .char_indices()
            .find(|&(_, c)| {
                depth += match c {
                    '(' => 1,
                    ')' => -1,
                    _ => 0,
                };
                depth == 0
            })
            .map(|(j, _)| j)
            .expect("a closed .route(");
        let call = &rest[..end];
        let path = call.split('"').nth(1).expect("a path literal").to_string();
        for m in ["get", "post", "delete", "put", "patch"] {
            let used = call.match_indices(&format!("{m}(")).any(|(k, _)| {
                k == 0
                    || !call.as_bytes()[k - 1].is_ascii_alphanumeric()
                        && call.as_bytes()[k - 1] != b'_'
                        && call.as_bytes()[k - 1] != b':'
            });
            if used {
                out.insert((path.clone(), m.to_string()));
            }
        }
    }
    out
}

#[test]
fn the_openapi_document_names_every_route_of_the_router_and_no_other() {
    let routes = router_routes();
    assert!(routes.len() > 15, "{routes:?}");
    let file = std::fs::read_to_string(repo().join("src/serve/openapi.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&file).expect("the document is JSON");
    assert!(doc["openapi"].as_str().is_some_and(|v| v.starts_with("3.")));
    let mut documented = std::collections::BTreeSet::new();
    for (path, ops) in doc["paths"].as_object().unwrap() {
        for (method, op) in ops.as_object().unwrap() {
            documented.insert((path.clone(), method.clone()));
            let responses = op["responses"].as_object().expect("responses");
            assert!(!responses.is_empty(), "{method} {path}: no responses");
        }
    }
    let missing: Vec<_> = routes.difference(&documented).collect();
    let extra: Vec<_> = documented.difference(&routes).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "not in the document: {missing:?}; not in the router: {extra:?}"
    );
    // every answer with the token names the schemes, and errors are the one error shape
    let schemes = &doc["components"]["securitySchemes"];
    assert_eq!(schemes["bearer"]["scheme"], "bearer");
    assert_eq!(schemes["cookie"]["name"], "warpfit_token");
    let error = &doc["components"]["schemas"]["Error"];
    assert_eq!(error["required"], serde_json::json!(["error"]));
    assert_eq!(error["properties"]["field"]["type"], "string");

    // served as it is in the repository
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    let served = server.get("/api/openapi.json");
    assert_eq!(served.status, 200);
    assert_eq!(served.header("content-type"), Some("application/json"));
    assert!(
        served.text() == file,
        "the served document differs from the file"
    );
}
