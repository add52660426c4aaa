//! What every handler of the service shares: the state (store, job queue, token, the
//! throttling of wrong tokens, budget),
//! the error answer (`{"error": MESSAGE, "field"?}`; a failure of the server's own is
//! logged and answered with a line naming none of its paths, `507` for a full disk), blocking work off the async threads,
//! and the clipping of texts for messages. Below the handlers; the router
//! ([`super::http`]) is above them.

use std::sync::Arc;

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::jobs::Jobs;
use super::store::Store;
use super::throttle::Throttle;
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
    /// Wrong tokens per client address.
    pub throttle: Throttle,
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
    /// A failure on the server's side: the detail goes to the log (standard error), the
    /// client gets one line that names no path of the server and no OS error text — `507`
    /// when the detail is a full disk or quota, else `500`.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        let detail = detail.to_string();
        tracing::error!("{detail}");
        if storage_full_text(&detail) {
            ApiError::new(StatusCode::INSUFFICIENT_STORAGE, STORAGE_FULL)
        } else {
            ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, INTERNAL)
        }
    }
    /// An I/O failure while doing `what` (logged with the detail), as [`ApiError::internal`].
    pub fn io(what: &str, e: &std::io::Error) -> Self {
        if storage_full(e) {
            tracing::error!("{what}: {e}");
            return ApiError::new(StatusCode::INSUFFICIENT_STORAGE, STORAGE_FULL);
        }
        ApiError::internal(format!("{what}: {e}"))
    }
}

/// The answer's line for a full data disk.
pub const STORAGE_FULL: &str =
    "no space left on the server's data disk: nothing was stored; try again when there is room";
/// The answer's line for any other failure on the server's side.
pub const INTERNAL: &str = "internal error on the server (the detail is in the server's log)";

/// `ENOSPC` or `EDQUOT`.
fn storage_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull
        || e.kind() == std::io::ErrorKind::QuotaExceeded
        || (cfg!(target_os = "linux") && matches!(e.raw_os_error(), Some(28 | 122)))
}

/// The same in an error's text, when the I/O error came wrapped (the store's, SQLite's).
fn storage_full_text(detail: &str) -> bool {
    [
        "(os error 28)",
        "(os error 122)",
        "database or disk is full",
    ]
    .iter()
    .any(|t| detail.contains(t))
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
