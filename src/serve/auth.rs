//! Access (INTERFACE.md "The service"): with a token, every request that writes or computes
//! needs it — `POST`/`DELETE`, the compensated STL, the study model and table, the study
//! page — and reading stored fits and plots stays open. The token comes as
//! `Authorization: Bearer TOKEN`, or from the web page's login as a cookie: `HttpOnly` (no
//! script can read it), `SameSite=Strict` (no other site's page can send it), and a request
//! that writes with the cookie must come from the service's own pages (`Origin`, when the
//! browser sends it, names this host). Wrong tokens are counted per client address
//! ([`super::throttle`]): a locked-out address gets `429` with `Retry-After` for everything
//! that shows or needs the token, the login included.

use std::net::{IpAddr, SocketAddr};
use std::time::{Duration, Instant};

use axum::extract::{ConnectInfo, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};

use super::html::{esc, page};
use super::state::{ApiError, Shared};

/// The cookie of the web page's login (the token, hex-encoded).
pub const COOKIE: &str = "warpfit_token";
/// How long the login lasts, seconds (30 days).
const COOKIE_MAX_AGE: u64 = 30 * 86_400;

/// Compares in a time that depends on the token's length only: every byte of the token is
/// compared, whatever the first difference and whatever the length of `given`.
pub fn token_matches(given: &str, token: &str) -> bool {
    let (g, t) = (given.as_bytes(), token.as_bytes());
    let mut diff = u8::from(g.len() != t.len());
    for (i, b) in t.iter().enumerate() {
        diff |= std::hint::black_box(g.get(i).copied().unwrap_or(!b) ^ b);
    }
    diff == 0
}

fn hex(s: &str) -> String {
    s.bytes().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Option<String> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    let bytes: Option<Vec<u8>> = (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect();
    String::from_utf8(bytes?).ok()
}

/// Whether a request to `path` with `method` needs the token.
pub fn needs_token(method: &Method, path: &str) -> bool {
    if path == "/login" || path == "/logout" {
        return false;
    }
    if !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
        return true;
    }
    matches!(path, "/api/model" | "/api/table" | "/study")
        || (path.starts_with("/api/fits/") && path.ends_with("/compensated.stl"))
        || path.starts_with("/api/recipes")
}

/// How a request shows the token, if it does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shown {
    Bearer,
    Cookie,
    No,
}

/// Whether the headers carry `token`, and how.
pub fn shown(headers: &HeaderMap, token: &str) -> Shown {
    let bearer = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    if bearer.is_some_and(|t| token_matches(t.trim(), token)) {
        return Shown::Bearer;
    }
    let cookie = headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|c| c.trim().strip_prefix(&format!("{COOKIE}=")))
        .filter_map(unhex)
        .any(|t| token_matches(&t, token));
    if cookie {
        Shown::Cookie
    } else {
        Shown::No
    }
}

/// Whether the request may do what needs the token (always, on a server without one).
pub fn allowed(s: &Shared, headers: &HeaderMap) -> bool {
    s.token
        .as_deref()
        .is_none_or(|t| shown(headers, t) != Shown::No)
}

/// A page's answer with the cookie: whether `Origin`, if sent, is this host.
fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok()) else {
        return true;
    };
    let host = headers
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let origin_host = origin.split_once("://").map_or(origin, |(_, h)| h);
    !host.is_empty() && origin_host == host
}

/// The client's address (set by [`super::listen`]).
fn client(req: &Request) -> Option<IpAddr> {
    req.extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip().to_canonical())
}

/// Whether the headers offer a token at all (a wrong one counts against the address).
fn offers(headers: &HeaderMap) -> bool {
    headers.contains_key(header::AUTHORIZATION)
        || headers
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(';'))
            .any(|c| c.trim().starts_with(&format!("{COOKIE}=")))
}

/// `429` with `Retry-After` for a locked-out address (a page for the pages).
fn locked_out(path: &str, wait: Duration) -> Response {
    let secs = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
    let msg = format!("too many wrong tokens from this address: try again in {secs} s");
    let mut r = if path.starts_with("/api/") {
        ApiError::new(StatusCode::TOO_MANY_REQUESTS, msg).into_response()
    } else {
        let body = format!("<h1>Log in</h1><p class=\"failed\">{}</p>", esc(&msg));
        (
            StatusCode::TOO_MANY_REQUESTS,
            page("warpfit: log in", &body),
        )
            .into_response()
    };
    r.headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from(secs));
    r
}

/// Counts a wrong token from the request's address, and says so when it starts a lockout.
fn count_wrong(s: &Shared, ip: Option<IpAddr>) {
    let Some(ip) = ip else { return };
    if let Some(d) = s.throttle.failed(ip, Instant::now()) {
        tracing::warn!(
            "{ip}: too many wrong tokens; what needs the token answers 429 for {} s",
            d.as_secs()
        );
    }
}

/// The middleware: 429 for an address locked out by wrong tokens, 401 for a request that
/// needs the token and lacks it (JSON for the API, a page with the login for the pages), 403
/// for a write with the cookie from another origin.
pub async fn guard(State(s): State<Shared>, req: Request, next: Next) -> Response {
    let Some(token) = &s.token else {
        return next.run(req).await;
    };
    let path = req.uri().path().to_string();
    let login = path == "/login" && *req.method() == Method::POST;
    if !login && !needs_token(req.method(), &path) {
        return next.run(req).await;
    }
    let ip = client(&req);
    if let Some(wait) = ip.and_then(|ip| s.throttle.locked(ip, Instant::now())) {
        return locked_out(&path, wait);
    }
    if login {
        // the login counts its own wrong tokens
        return next.run(req).await;
    }
    match shown(req.headers(), token) {
        Shown::Bearer => next.run(req).await,
        Shown::Cookie if *req.method() == Method::GET || same_origin(req.headers()) => {
            next.run(req).await
        }
        Shown::Cookie => ApiError::new(
            StatusCode::FORBIDDEN,
            "a request that writes with the login cookie must come from this server's own pages",
        )
        .into_response(),
        Shown::No => {
            if offers(req.headers()) {
                count_wrong(&s, ip);
            }
            unauthorised(&path)
        }
    }
}

/// The 401 of a request that needs the token.
fn unauthorised(path: &str) -> Response {
    if !path.starts_with("/api/") {
        let body = format!(
            "<h1>Log in</h1><p>This needs the server's token.</p>{}",
            login_form(path)
        );
        return (StatusCode::UNAUTHORIZED, page("warpfit: log in", &body)).into_response();
    }
    let mut r = ApiError::new(
        StatusCode::UNAUTHORIZED,
        "this server needs 'Authorization: Bearer TOKEN' (the token it was started with) for requests that write or compute",
    )
    .into_response();
    r.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    r
}

/// A local path to go back to after the login (anything else: `/`).
fn local_next(next: &str) -> &str {
    if next.starts_with('/') && !next.starts_with("//") && !next.contains('\\') {
        next
    } else {
        "/"
    }
}

/// The login form, going back to `next`.
pub fn login_form(next: &str) -> String {
    format!(
        "<form method=\"post\" action=\"/login\" id=\"login\">token <input type=\"password\" name=\"token\" autocomplete=\"current-password\"><input type=\"hidden\" name=\"next\" value=\"{}\"> <button>log in</button></form>\n",
        esc(local_next(next))
    )
}

/// `GET /login`.
pub async fn login_page(State(s): State<Shared>) -> Response {
    let body = if s.token.is_some() {
        format!("<h1>Log in</h1>{}", login_form("/"))
    } else {
        "<h1>Log in</h1><p>This server has no token: nothing to log in to.</p>".to_string()
    };
    page("warpfit: log in", &body).into_response()
}

/// `POST /login` (form `token`, `next`): the cookie and back to `next`, or 401.
pub async fn login(State(s): State<Shared>, req: Request) -> Response {
    let ip = client(&req);
    let body = axum::body::to_bytes(req.into_body(), 64 * 1024)
        .await
        .unwrap_or_default();
    let fields: Vec<(String, String)> = serde_urlencoded::from_bytes(&body).unwrap_or_default();
    let get = |k: &str| {
        fields
            .iter()
            .find(|(n, _)| n == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    let (given, next) = (get("token"), get("next"));
    let Some(token) = &s.token else {
        return Redirect::to(local_next(&next)).into_response();
    };
    if !token_matches(given.trim(), token) {
        count_wrong(&s, ip);
        let body = format!(
            "<h1>Log in</h1><p class=\"failed\">That is not the server's token.</p>{}",
            login_form(&next)
        );
        return (StatusCode::UNAUTHORIZED, page("warpfit: log in", &body)).into_response();
    }
    let mut r = Redirect::to(local_next(&next)).into_response();
    let cookie = format!(
        "{COOKIE}={}; HttpOnly; SameSite=Strict; Path=/; Max-Age={COOKIE_MAX_AGE}",
        hex(token)
    );
    if let Ok(v) = HeaderValue::from_str(&cookie) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

/// `POST /logout`: the cookie expires.
pub async fn logout() -> Response {
    let mut r = Redirect::to("/").into_response();
    r.headers_mut().insert(
        header::SET_COOKIE,
        HeaderValue::from_static("warpfit_token=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0"),
    );
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_token_is_compared_in_full_and_read_from_header_or_cookie() {
        assert!(token_matches("abc", "abc"));
        assert!(!token_matches("abd", "abc") && !token_matches("ab", "abc"));
        assert!(!token_matches("abcd", "abc") && !token_matches("", "abc"));
        // a given byte equal to the complement of the token's cannot pass for a missing one
        assert!(!token_matches("a", "a\u{0}") && token_matches("", ""));
        let t = "s3cret; token=x";
        assert_eq!(unhex(&hex(t)).as_deref(), Some(t));
        assert_eq!(unhex("zz"), None);
        assert_eq!(unhex("abc"), None);
        let mut h = HeaderMap::new();
        assert_eq!(shown(&h, t), Shown::No);
        h.insert(
            header::COOKIE,
            HeaderValue::from_str(&format!("a=b; {COOKIE}={}", hex(t))).unwrap(),
        );
        assert_eq!(shown(&h, t), Shown::Cookie);
        assert_eq!(shown(&h, "other"), Shown::No);
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_str(&format!("Bearer {t}")).unwrap(),
        );
        assert_eq!(shown(&h, t), Shown::Bearer);
    }

    #[test]
    fn what_computes_or_writes_needs_the_token_and_reading_does_not() {
        let id = "0123456789abcdef0123456789abcdef";
        for (m, p) in [
            (Method::POST, "/api/fits".to_string()),
            (Method::DELETE, format!("/api/fits/{id}")),
            (Method::GET, format!("/api/fits/{id}/compensated.stl")),
            (Method::GET, "/api/model".into()),
            (Method::GET, "/api/table".into()),
            (Method::POST, "/api/table".into()),
            (Method::GET, "/study".into()),
            (Method::POST, "/fits".into()),
        ] {
            assert!(needs_token(&m, &p), "{m} {p}");
        }
        for (m, p) in [
            (Method::GET, "/api/fits".to_string()),
            (Method::GET, format!("/api/fits/{id}")),
            (Method::GET, format!("/api/fits/{id}/fit.json")),
            (Method::GET, format!("/api/fits/{id}/deviation.png")),
            (Method::GET, "/api/study.csv".into()),
            (Method::GET, "/".into()),
            (Method::GET, "/healthz".into()),
            (Method::POST, "/login".into()),
        ] {
            assert!(!needs_token(&m, &p), "{m} {p}");
        }
        assert_eq!(local_next("//evil.example/"), "/");
        assert_eq!(local_next("https://evil.example/"), "/");
        assert_eq!(local_next("/study"), "/study");
    }

    #[test]
    fn a_write_with_the_cookie_must_come_from_this_host() {
        let mut h = HeaderMap::new();
        h.insert(header::HOST, HeaderValue::from_static("127.0.0.1:8080"));
        assert!(same_origin(&h));
        h.insert(
            header::ORIGIN,
            HeaderValue::from_static("http://127.0.0.1:8080"),
        );
        assert!(same_origin(&h));
        h.insert(
            header::ORIGIN,
            HeaderValue::from_static("http://evil.example"),
        );
        assert!(!same_origin(&h));
    }
}
