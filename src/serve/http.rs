//! The HTTP API (axum 0.8, INTERFACE.md "The service"): the router, the shared state, the
//! error answer and the request log. The routes live by resource:
//!
//! | request | answer | module |
//! |---|---|---|
//! | `POST /api/fits` (multipart: `cad` STL file or `part` name, `scan` file — repeat for more views —, `effects`, optional `factors`) | `202 {"id", "status": "queued"}` | [`super::upload`] |
//! | `GET /api/fits/{id}` | status, progress 0…1, the fit when done, the error when failed; `404` unknown | [`super::fits`] |
//! | `GET /api/fits[?part=&material=&since=&status=&limit=&offset=]` | a page of the list (default 100), newest first, without `fit`; `X-Total-Count` | [`super::fits`] |
//! | `DELETE /api/fits/{id}` (token) | `204`; `409` while it runs | [`super::fits`] |
//! | `GET /api/fits/{id}/fit.json`, `…/{deviation,profile,histogram}.png` | the fit file as `warpfit fit` writes it, its plots | [`super::files`] |
//! | `GET /api/fits/{id}/compensated.stl[?method=&tolerance=&factor=]` (token) | `warpfit compensate` of the fit, cached | [`super::files`] |
//! | `GET /api/study.csv`; `GET /api/model`, `GET /api/table` / `POST /api/table` (token) | the stored fits with process factors as a study; `warpfit regress` and `table` of it, cached per change of the stored fits | [`super::study`] |
//! | `GET /healthz` | `200 {"status": "ok", …}` while the store answers, else `503` | [`super::ops`] |
//! | `GET /login`, `POST /login`, `POST /logout` | the page's login with the token (a cookie) | [`super::auth`] |
//!
//! Errors are `{"error": MESSAGE}` (and `"field"` when one query parameter or form field is
//! at fault), one line, with the message the CLI gives for the same input (file paths of the
//! store replaced by the uploaded names). Every request is logged on standard error: method,
//! path, status, time.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, Request};
use axum::http::StatusCode;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};

use super::jobs::Jobs;
use super::store::Store;
use super::{auth, files, fits, ops, study, upload, web};
use crate::error::one_line;

/// Limits on what a request may make the service compute.
#[derive(Clone, Debug)]
pub struct Budget {
    /// Largest request body, bytes.
    pub max_upload: u64,
    /// Most triangles of a compensated mesh.
    pub max_triangles: usize,
    /// Most bytes of compensated STLs kept in `store/compensated`.
    pub compensated_cache_bytes: u64,
}

/// What every handler shares.
pub struct AppState {
    pub store: Arc<Store>,
    pub jobs: Jobs,
    pub token: Option<String>,
    pub budget: Budget,
}

pub type Shared = Arc<AppState>;

/// An error answer: status, one line, and the query parameter or field at fault.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
    pub field: Option<String>,
}

impl ApiError {
    pub fn new(status: StatusCode, msg: impl Into<String>) -> Self {
        ApiError {
            status,
            message: msg.into(),
            field: None,
        }
    }
    pub fn bad(msg: impl Into<String>) -> Self {
        ApiError::new(StatusCode::BAD_REQUEST, msg)
    }
    /// A 400 about the parameter or field `field`.
    pub fn bad_field(field: &str, msg: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::BAD_REQUEST,
            message: msg.into(),
            field: Some(field.to_string()),
        }
    }
    pub fn not_found(msg: impl Into<String>) -> Self {
        ApiError::new(StatusCode::NOT_FOUND, msg)
    }
    pub fn internal(msg: impl std::fmt::Display) -> Self {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, msg.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = match &self.field {
            Some(f) => serde_json::json!({ "error": self.message, "field": f }),
            None => serde_json::json!({ "error": self.message }),
        };
        (self.status, Json(body)).into_response()
    }
}

impl From<super::store::StoreError> for ApiError {
    fn from(e: super::store::StoreError) -> Self {
        ApiError::internal(one_line(&e))
    }
}

/// Runs blocking work (every store call, every computation) off the async threads; a panic
/// there becomes a 500.
pub async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .unwrap_or_else(|e| Err(ApiError::internal(format!("internal error: {e}"))))
}

/// A text for messages: at most 40 characters, control characters replaced.
pub fn clip(s: &str) -> String {
    s.chars()
        .take(40)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// The router with every route of the API and the web page.
pub fn router(state: Shared) -> Router {
    let limit = usize::try_from(state.budget.max_upload).unwrap_or(usize::MAX);
    Router::new()
        .route("/", get(web::index))
        .route("/fits", post(web::post_fit_form))
        .route("/fits/{id}", get(web::fit_page))
        .route("/study", get(web::study_page))
        .route("/login", get(auth::login_page).post(auth::login))
        .route("/logout", post(auth::logout))
        .route("/healthz", get(ops::healthz))
        .route("/api/fits", get(fits::list_fits).post(upload::post_fit))
        .route(
            "/api/fits/{id}",
            get(fits::get_fit).delete(fits::delete_fit),
        )
        .route("/api/fits/{id}/{file}", get(files::get_fit_file))
        .route("/api/study.csv", get(study::get_study))
        .route("/api/model", get(study::get_model))
        .route("/api/table", get(study::get_table).post(study::post_table))
        .fallback(|| async { ApiError::not_found("no such page") })
        .layer(DefaultBodyLimit::max(limit))
        .layer(middleware::from_fn_with_state(state.clone(), auth::guard))
        .layer(middleware::from_fn(log_request))
        .with_state(state)
}

/// One line per request on standard error: `METHOD PATH STATUS TIME`.
async fn log_request(req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().clone();
    let path = clip_path(req.uri().path());
    let r = next.run(req).await;
    eprintln!(
        "warpfit serve: {method} {path} {} {:.1} ms",
        r.status().as_u16(),
        start.elapsed().as_secs_f64() * 1e3
    );
    r
}

fn clip_path(p: &str) -> String {
    p.chars()
        .take(200)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}
