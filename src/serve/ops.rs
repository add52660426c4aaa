//! Operations: `GET /healthz` for a load balancer (200 while the store answers and the
//! workers run, else 503), and the retention sweep (`--retention-days`: done and failed
//! jobs that finished longer ago are deleted with their files).

use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::state::{blocking, Shared};
use super::store::{now_unix, Store};
use crate::error::one_line;

/// `GET /healthz`: `{"status": "ok", "store", "queued", "running", "workers", "worker"}`.
pub async fn healthz(State(s): State<Shared>) -> Response {
    let store = s.store.clone();
    let counts = blocking(move || Ok(store.index().counts()?)).await;
    let kind = s.store.index().kind();
    match counts {
        Ok(c) if !s.jobs.stopping() => Json(serde_json::json!({
            "status": "ok",
            "store": kind,
            "queued": c.queued,
            "running": c.running,
            "workers": s.jobs.workers(),
            "worker": s.jobs.owner(),
        }))
        .into_response(),
        Ok(_) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(serde_json::json!({ "status": "stopping", "store": kind })),
        )
            .into_response(),
        Err(e) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(serde_json::json!({ "status": "error", "store": kind, "error": e.message })),
        )
            .into_response(),
    }
}

/// How often the retention sweep runs for a retention of `keep`: a quarter of it, from one
/// second to an hour.
pub fn sweep_interval(keep: Duration) -> Duration {
    (keep / 4).clamp(Duration::from_secs(1), Duration::from_secs(3600))
}

/// Starts a thread that deletes, now and then every [`sweep_interval`], the done and failed
/// jobs that finished more than `keep` ago.
pub fn start_retention(store: Arc<Store>, keep: Duration) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("warpfit-retention".into())
        .spawn(move || loop {
            let before = now_unix() - keep.as_secs() as i64;
            match store.remove_finished_before(before) {
                Ok(gone) if !gone.is_empty() => tracing::info!(
                    "retention: deleted {} fits finished before {}",
                    gone.len(),
                    super::store::iso_utc(before)
                ),
                Ok(_) => {}
                Err(e) => tracing::error!("retention: {}", one_line(&e)),
            }
            std::thread::sleep(sweep_interval(keep));
        })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sweep_runs_a_quarter_of_the_retention_within_a_second_and_an_hour() {
        assert_eq!(
            sweep_interval(Duration::from_secs(2)),
            Duration::from_secs(1)
        );
        assert_eq!(
            sweep_interval(Duration::from_secs(400)),
            Duration::from_secs(100)
        );
        assert_eq!(
            sweep_interval(Duration::from_secs(30 * 86_400)),
            Duration::from_secs(3600)
        );
    }
}
