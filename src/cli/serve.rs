//! `warpfit serve [--addr 127.0.0.1:8080] [--data DIR] [--token TOKEN] [--workers N]`
//! (INTERFACE.md, "The service"): the fitting service; see `warpfit::serve`.

use std::net::SocketAddr;
use std::path::PathBuf;

use warpfit::serve::{Config, DEFAULT_ADDR, DEFAULT_MAX_QUEUE, DEFAULT_MAX_UPLOAD_MB};

#[derive(clap::Args)]
pub struct Args {
    /// Address to listen on (port 0: any free port, printed on standard output).
    #[arg(long, default_value = DEFAULT_ADDR)]
    addr: SocketAddr,
    /// Data folder: the database warpfit.sqlite and the stored files (store/).
    #[arg(long, default_value = "fits")]
    data: PathBuf,
    /// Requests that write (POST) need `Authorization: Bearer TOKEN`.
    #[arg(long)]
    token: Option<String>,
    /// Fits run at once (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Largest upload, MB (larger ones get 413).
    #[arg(long, default_value_t = DEFAULT_MAX_UPLOAD_MB)]
    max_upload_mb: u64,
    /// Most fits waiting in the queue (more get 503).
    #[arg(long, default_value_t = DEFAULT_MAX_QUEUE)]
    max_queue: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
        anyhow::bail!("--token is empty");
    }
    if args.workers == Some(0) {
        anyhow::bail!("--workers must be at least 1");
    }
    let workers = args.workers.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let config = Config {
        addr: args.addr,
        data: args.data,
        token: args.token,
        workers,
        max_upload_bytes: args.max_upload_mb.saturating_mul(1024 * 1024),
        max_queue: args.max_queue.max(1),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(warpfit::serve::run(config))?;
    Ok(())
}
