//! `warpfit serve [--addr 127.0.0.1:8080] [--data DIR] [--store postgres://…] [--token TOKEN |
//! --token-file FILE] [--workers N] …` (INTERFACE.md, "The service"): the fitting service;
//! see `warpfit::serve`. The token may also come from the environment (`WARPFIT_TOKEN`), so
//! that it need not stand on the command line where `ps` shows it.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use warpfit::serve::throttle::MAX_FAILURES;
use warpfit::serve::{
    Config, DEFAULT_ADDR, DEFAULT_COMPENSATED_CACHE_MB, DEFAULT_GRACE_SECS, DEFAULT_LEASE_SECS,
    DEFAULT_MAX_QUEUE, DEFAULT_MAX_TRIANGLES, DEFAULT_MAX_UPLOAD_MB,
};

#[derive(clap::Args)]
pub struct Args {
    /// Address to listen on (port 0: any free port, printed on standard output).
    #[arg(long, default_value = DEFAULT_ADDR)]
    addr: SocketAddr,
    /// Data folder: the stored files (store/) and, without --store, the database
    /// warpfit.sqlite. With --store, one folder shared by every process (a shared file system).
    #[arg(long, default_value = "fits")]
    data: PathBuf,
    /// The index and job queue in PostgreSQL (postgres://USER[:PASSWORD]@HOST:PORT/DATABASE),
    /// for several processes on one or several machines. Default: SQLite in --data.
    #[arg(long, value_name = "URL")]
    store: Option<String>,
    /// Requests that write or compute need `Authorization: Bearer TOKEN` (or the web page's
    /// login). Also from --token-file or the environment variable WARPFIT_TOKEN.
    #[arg(long, conflicts_with = "token_file")]
    token: Option<String>,
    /// Read the token from the first line of this file.
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// Fits run at once by this process (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Largest upload, MB (larger ones get 413).
    #[arg(long, default_value_t = DEFAULT_MAX_UPLOAD_MB)]
    max_upload_mb: u64,
    /// Most fits waiting in the queue (more get 503).
    #[arg(long, default_value_t = DEFAULT_MAX_QUEUE)]
    max_queue: usize,
    /// Seconds running fits may go on after SIGTERM/SIGINT before they go back to the queue.
    #[arg(long, default_value_t = DEFAULT_GRACE_SECS)]
    grace: u64,
    /// Seconds a process holds a job without renewing it; a job whose process died is taken
    /// again after this.
    #[arg(long, default_value_t = DEFAULT_LEASE_SECS)]
    lease: f64,
    /// Delete done and failed fits (rows and files) this many days after they finished.
    #[arg(long, value_name = "DAYS")]
    retention_days: Option<f64>,
    /// Most triangles of a compensated STL (a finer tolerance gets 400).
    #[arg(long, default_value_t = DEFAULT_MAX_TRIANGLES)]
    max_triangles: usize,
    /// Disk kept for compensated STLs by parameter set, MB (the oldest go first).
    #[arg(long, default_value_t = DEFAULT_COMPENSATED_CACHE_MB)]
    compensated_cache_mb: u64,
    /// Wrong tokens from one address within 60 s before that address gets 429 for 60 s
    /// (0: never; behind a reverse proxy every client has the proxy's address).
    #[arg(long, default_value_t = MAX_FAILURES)]
    max_wrong_tokens: u32,
}

/// The token from --token, --token-file or WARPFIT_TOKEN, in that order.
fn token(args: &Args) -> anyhow::Result<Option<String>> {
    let (token, from) = if let Some(t) = &args.token {
        (t.clone(), "--token".to_string())
    } else if let Some(path) = &args.token_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--token-file {}", path.display()))?;
        (
            text.lines().next().unwrap_or("").to_string(),
            format!("--token-file {}", path.display()),
        )
    } else if let Ok(t) = std::env::var("WARPFIT_TOKEN") {
        (t, "WARPFIT_TOKEN".to_string())
    } else {
        return Ok(None);
    };
    let token = token.trim().to_string();
    if token.is_empty() {
        anyhow::bail!("{from}: the token is empty");
    }
    Ok(Some(token))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let token = token(&args)?;
    if args.workers == Some(0) {
        anyhow::bail!("--workers must be at least 1");
    }
    if !(args.lease.is_finite() && args.lease >= 1.0) {
        anyhow::bail!("--lease {}: must be at least 1 second", args.lease);
    }
    let retention = match args.retention_days {
        Some(d) if !(d.is_finite() && d > 0.0) => {
            anyhow::bail!("--retention-days {d}: must be a positive number of days")
        }
        Some(d) => Some(Duration::from_secs_f64(d * 86_400.0)),
        None => None,
    };
    let workers = args.workers.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let config = Config {
        addr: args.addr,
        data: args.data,
        store: args.store,
        token,
        workers,
        max_upload_bytes: args.max_upload_mb.saturating_mul(1024 * 1024),
        max_queue: args.max_queue.max(1),
        grace: Duration::from_secs(args.grace),
        lease: Duration::from_secs_f64(args.lease),
        retention,
        max_triangles: args.max_triangles.max(1),
        compensated_cache_bytes: args.compensated_cache_mb.saturating_mul(1024 * 1024),
        max_wrong_tokens: args.max_wrong_tokens,
    };
    warpfit::serve::run(config)?;
    Ok(())
}
