//! `warpfit serve`: the fitting service of INTERFACE.md ("The service"), for a plant and
//! beyond one machine.
//!
//! One process: an axum HTTP server ([`listen`]: the connections, [`http`] and the resources [`fits`], [`upload`],
//! [`files`], [`study`], [`auth`], [`ops`], the pages [`web`]) in front of a pool of fit
//! workers ([`jobs`]) over a store ([`store`]: an index, SQLite by default or PostgreSQL for
//! several processes, and the files under `--data`). A posted scan is fitted by exactly the
//! library calls behind `warpfit fit` (and `compensate`, `regress`, `table` for the other
//! routes), so the service's fit file is the CLI's to the last digit; only the file names in
//! it differ (the uploaded names instead of paths). Units mm; registrations
//! `p_cad = R · p_scan + t` as in every fit file.
//!
//! On SIGTERM or SIGINT the process stops taking jobs and requests, lets running fits and
//! requests finish for up to `--grace` seconds, gives the fits still running back to the
//! queue, and exits.

pub mod auth;
pub mod files;
pub mod fits;
pub mod html;
pub mod http;
pub mod jobs;
pub mod listen;
pub mod openapi;
pub mod ops;
pub mod query;
pub mod recipes;
pub mod secure;
pub mod state;
pub mod store;
pub mod study;
pub mod throttle;
pub mod upload;
pub mod viewer;
pub mod web;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Defaults of `warpfit serve`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
pub const DEFAULT_MAX_UPLOAD_MB: u64 = 512;
pub const DEFAULT_MAX_QUEUE: usize = 1000;
pub const DEFAULT_GRACE_SECS: u64 = 120;
pub const DEFAULT_LEASE_SECS: f64 = 30.0;
pub const DEFAULT_MAX_TRIANGLES: usize = 2_000_000;
pub const DEFAULT_COMPENSATED_CACHE_MB: u64 = 1024;

/// How to run the service.
#[derive(Clone, Debug)]
pub struct Config {
    pub addr: SocketAddr,
    /// The data folder (SQLite database and files; with PostgreSQL, the shared files).
    pub data: PathBuf,
    /// `postgres://…` for a PostgreSQL index; `None`: SQLite in `data`.
    pub store: Option<String>,
    /// With a token, requests that write or compute need it.
    pub token: Option<String>,
    /// Fits run at once (at least 1).
    pub workers: usize,
    pub max_upload_bytes: u64,
    pub max_queue: usize,
    /// How long running fits may go on after SIGTERM/SIGINT.
    pub grace: Duration,
    /// How long a taken job stays this process's without a renewal.
    pub lease: Duration,
    /// Done and failed jobs older than this are deleted (`None`: kept).
    pub retention: Option<Duration>,
    /// Most triangles of a compensated mesh.
    pub max_triangles: usize,
    /// Most bytes of cached compensated STLs.
    pub compensated_cache_bytes: u64,
    /// Wrong tokens from one address within a minute before it is locked out (0: never).
    pub max_wrong_tokens: u32,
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

/// Runs the service until SIGTERM or SIGINT, then stops gracefully. Prints `listening on
/// http://ADDR` (the bound address, so `--addr 127.0.0.1:0` tells the port) on standard
/// output once it accepts.
pub fn run(config: Config) -> Result<(), ServeError> {
    std::fs::create_dir_all(&config.data).map_err(|source| store::StoreError::Io {
        path: config.data.clone(),
        source,
    })?;
    let me = store::owner_name();
    let (store, recovery) = store::Store::open(&config.data, config.store.as_deref(), &me)?;
    let store = Arc::new(store);
    report_recovery(&recovery);
    let jobs = jobs::Jobs::start(
        store.clone(),
        me,
        jobs::JobsConfig {
            workers: config.workers,
            max_queue: config.max_queue,
            lease: config.lease,
            poll: (config.lease / 10).clamp(Duration::from_millis(100), Duration::from_secs(1)),
        },
    )
    .map_err(ServeError::Workers)?;
    if let Some(keep) = config.retention {
        ops::start_retention(store.clone(), keep).map_err(ServeError::Workers)?;
    }
    let state = Arc::new(state::AppState {
        store: store.clone(),
        jobs: jobs.clone(),
        token: config.token.clone(),
        throttle: throttle::Throttle::new(config.max_wrong_tokens),
        budget: state::Budget {
            max_upload: config.max_upload_bytes,
            max_triangles: config.max_triangles,
            compensated_cache_bytes: config.compensated_cache_bytes,
        },
    });
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Serve)?;
    let signalled: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let served = runtime.block_on(serve(
        &config,
        &store,
        state,
        jobs.clone(),
        signalled.clone(),
    ));
    runtime.shutdown_background();
    served?;
    let since = signalled
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .map_or(Duration::ZERO, |t| t.elapsed());
    let stopped = jobs.stop(config.grace.saturating_sub(since));
    if stopped.released.is_empty() {
        tracing::info!("stopped");
    } else {
        tracing::warn!(
            "stopped after the grace time; {} running fits go back to the queue: {}",
            stopped.released.len(),
            stopped.released.join(", ")
        );
    }
    Ok(())
}

fn report_recovery(recovery: &store::Recovery) {
    if !recovery.freed.is_empty() {
        tracing::info!(
            "{} fits were running when their server died; they run again: {}",
            recovery.freed.len(),
            recovery.freed.join(", ")
        );
    }
    if recovery.queued > 0 {
        tracing::info!("{} queued fits resume", recovery.queued);
    }
    if recovery.removed_orphans > 0 {
        tracing::info!(
            "removed {} files that no record pointed to",
            recovery.removed_orphans
        );
    }
}

/// Serves until a signal, then lets requests in flight finish within the grace time.
async fn serve(
    config: &Config,
    store: &store::Store,
    state: state::Shared,
    jobs: jobs::Jobs,
    signalled: Arc<Mutex<Option<Instant>>>,
) -> Result<(), ServeError> {
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.addr,
            source,
        })?;
    let local = listener.local_addr().map_err(ServeError::Serve)?;
    println!("listening on http://{local}");
    tracing::info!(
        "data {}, index {} ({}), {} fit workers as {}, uploads up to {} MB{}",
        config.data.display(),
        store.index().place(),
        store.index().kind(),
        config.workers.max(1),
        jobs.owner(),
        config.max_upload_bytes / (1024 * 1024),
        if config.token.is_some() {
            ", writes and computations need the token"
        } else {
            ""
        }
    );
    use std::io::Write;
    let _ = std::io::stdout().flush();
    let (tx, mut rx) = tokio::sync::watch::channel(false);
    let stop_jobs = jobs.clone();
    let on_signal = async move {
        shutdown_signal().await;
        *signalled.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
        tracing::info!("stopping: no new jobs; running fits may finish");
        stop_jobs.halt();
        let _ = tx.send(true);
    };
    let server = listen::serve(listener, http::router(state), on_signal);
    let grace = config.grace;
    let deadline = async move {
        let _ = rx.wait_for(|s| *s).await;
        tokio::time::sleep(grace).await;
    };
    tokio::select! {
        _ = server => {},
        _ = deadline => tracing::warn!("requests still in flight at the end of the grace time"),
    }
    Ok(())
}

async fn shutdown_signal() {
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
