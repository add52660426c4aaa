//! The service's contract: the OpenAPI 3 document of every route (`openapi.json` beside this
//! file, kept by hand with the router of [`super::http`]; `tests/serve_fire.rs` checks that
//! both name the same routes and methods), served at `GET /api/openapi.json`.
//! `tests/api/run` runs schemathesis against it.

use axum::http::header;
use axum::response::{IntoResponse, Response};

/// The document, as in the repository.
pub const DOCUMENT: &str = include_str!("openapi.json");

/// `GET /api/openapi.json`.
pub async fn document() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], DOCUMENT).into_response()
}
