//! `warpfit serve`: the fitting service of INTERFACE.md ("The service") for the shop floor.
//!
//! One process: an axum HTTP server ([`http`], [`web`]) in front of a bounded pool of fit
//! workers ([`jobs`]) and an embedded store ([`store`]: SQLite index + files). A posted scan
//! is fitted by exactly the library calls behind `warpfit fit` (and `compensate`,
//! `regress`, `table` for the other routes), so the service's fit file is the CLI's to the
//! last digit; only the file names in it differ (the uploaded names instead of paths).
//! Units mm; registrations `p_cad = R · p_scan + t` as in every fit file.

pub mod http;
pub mod jobs;
pub mod store;
pub mod web;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// Defaults of `warpfit serve`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
pub const DEFAULT_MAX_UPLOAD_MB: u64 = 512;
pub const DEFAULT_MAX_QUEUE: usize = 1000;

/// How to run the service.
#[derive(Clone, Debug)]
pub struct Config {
    pub addr: SocketAddr,
    /// The data folder (database and files).
    pub data: PathBuf,
    /// With a token, requests that write need `Authorization: Bearer TOKEN`.
    pub token: Option<String>,
    /// Fits run at once (at least 1).
    pub workers: usize,
    pub max_upload_bytes: u64,
    pub max_queue: usize,
}

/// Errors that stop the service from starting.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Store(#[from] store::StoreError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the fit workers: {0}")]
    Workers(#[source] std::io::Error),
    #[error("server: {0}")]
    Serve(#[source] std::io::Error),
}

/// Runs the service until Ctrl-C or SIGTERM. Prints `listening on http://ADDR` (the bound
/// address, so `--addr 127.0.0.1:0` tells the port) on standard output once it accepts.
pub async fn run(config: Config) -> Result<(), ServeError> {
    std::fs::create_dir_all(&config.data).map_err(|source| store::StoreError::Io {
        path: config.data.clone(),
        source,
    })?;
    let (store, recovery) = store::Store::open(&config.data)?;
    let store = Arc::new(store);
    if !recovery.failed_running.is_empty() {
        eprintln!(
            "warpfit serve: {} fits were running when the server stopped; marked failed: {}",
            recovery.failed_running.len(),
            recovery.failed_running.join(", ")
        );
    }
    if !recovery.lost_fits.is_empty() {
        eprintln!(
            "warpfit serve: {} done fits had lost their fit file; marked failed: {}",
            recovery.lost_fits.len(),
            recovery.lost_fits.join(", ")
        );
    }
    if recovery.removed_orphans > 0 {
        eprintln!(
            "warpfit serve: removed {} files that no record pointed to",
            recovery.removed_orphans
        );
    }
    let jobs = jobs::Jobs::start(store.clone(), config.workers, config.max_queue)
        .map_err(ServeError::Workers)?;
    if !recovery.queued.is_empty() {
        eprintln!(
            "warpfit serve: {} queued fits resume",
            recovery.queued.len()
        );
        jobs.resume(recovery.queued);
    }
    let state = Arc::new(http::AppState {
        store,
        jobs: jobs.clone(),
        token: config.token.clone(),
        max_upload: config.max_upload_bytes,
    });
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.addr,
            source,
        })?;
    let local = listener.local_addr().map_err(ServeError::Serve)?;
    println!("listening on http://{local}");
    eprintln!(
        "warpfit serve: data {}, {} fit workers, uploads up to {} MB{}",
        config.data.display(),
        config.workers.max(1),
        config.max_upload_bytes / (1024 * 1024),
        if config.token.is_some() {
            ", writes need the token"
        } else {
            ""
        }
    );
    use std::io::Write;
    let _ = std::io::stdout().flush();
    axum::serve(listener, http::router(state))
        .with_graceful_shutdown(shutdown())
        .await
        .map_err(ServeError::Serve)?;
    jobs.stop();
    Ok(())
}

async fn shutdown() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
