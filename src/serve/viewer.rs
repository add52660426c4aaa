//! The fit page's 3D view: `GET /static/view.js`, the viewer (web/src/view.js bundled with
//! three.js by `web/build`, kept in the repository with three.js's licence and embedded in the
//! binary, so that the page works with no network and `cargo build` needs no Node). It reads
//! the fit's scene from `GET /api/fits/ID/view.bin` ([`crate::plot::view`]).

use axum::http::header;
use axum::response::{IntoResponse, Response};

/// The bundled viewer.
pub const VIEW_JS: &str = include_str!("../../web/dist/view.js");

/// `GET /static/view.js`.
pub async fn script() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
            (header::CACHE_CONTROL, "max-age=3600"),
        ],
        VIEW_JS,
    )
        .into_response()
}
