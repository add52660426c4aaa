//! The fit workers: a bounded pool of threads (default one per core) takes jobs from the
//! store's queue ([`crate::serve::store::Index::claim`]: the oldest queued job, or one whose
//! process died) and runs exactly what `warpfit fit` runs (read the CAD and the scans,
//! [`crate::fit::fitting::fit`], [`crate::fit::report::fit_file`], the plots, and the deviation
//! cloud of every point beside the fit file, [`deviations_path`]). A job is held under a
//! lease that a renewer thread extends while the fit runs; the end is recorded only while
//! the lease is held. The fit's progress goes to a [`Counter`], which gives the poll its
//! progress `pos / len`. A panic inside a fit fails that job, never the server.
//!
//! Stopping ([`Jobs::stop`]): no new job is taken, running fits may finish within the grace
//! time, and those still running then go back to the queue (not failed), so that the next
//! start, or another process, runs them.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use super::store::{Claim, FitSummary, JobRecord, NewFit, Store, StoreError};
use crate::error::one_line;
use crate::fit::fitting::{self, FitOptions, View};
use crate::progress::Counter;

/// The kinds of plot a fit has, as `warpfit fit` names them.
pub const PLOT_KINDS: [&str; 4] = ["deviation", "profile", "histogram", "lack_of_fit"];

/// A job taken this many times without ending (its processes died or were stopped each
/// time) fails instead of being taken again.
pub const MAX_ATTEMPTS: u32 = 3;

/// How the workers run.
#[derive(Clone, Debug)]
pub struct JobsConfig {
    /// Fits run at once (at least 1).
    pub workers: usize,
    /// Most jobs waiting before a submission gets 503.
    pub max_queue: usize,
    /// How long a taken job stays this process's without a renewal.
    pub lease: Duration,
    /// How often an idle worker looks for a job another process queued.
    pub poll: Duration,
}

struct Inner {
    store: Arc<Store>,
    owner: String,
    config: JobsConfig,
    stop: AtomicBool,
    /// Counts submissions; idle workers wait on it.
    wake: (Mutex<u64>, Condvar),
    progress: Mutex<HashMap<String, Arc<Counter>>>,
    /// The jobs this process runs; `idle` is told when one ends.
    running: Mutex<HashSet<String>>,
    idle: Condvar,
}

/// The workers of this process.
#[derive(Clone)]
pub struct Jobs {
    inner: Arc<Inner>,
}

/// What [`Jobs::stop`] did.
#[derive(Clone, Debug, Default)]
pub struct Stopped {
    /// Jobs still running at the end of the grace time, given back to the queue.
    pub released: Vec<String>,
}

impl Jobs {
    /// Starts the workers (at least one) and the lease renewer over `store`, as `owner`.
    pub fn start(store: Arc<Store>, owner: String, config: JobsConfig) -> std::io::Result<Jobs> {
        let inner = Arc::new(Inner {
            store,
            owner,
            config,
            stop: AtomicBool::new(false),
            wake: (Mutex::new(0), Condvar::new()),
            progress: Mutex::new(HashMap::new()),
            running: Mutex::new(HashSet::new()),
            idle: Condvar::new(),
        });
        for w in 0..inner.config.workers.max(1) {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name(format!("warpfit-fit-{w}"))
                .spawn(move || worker(&inner))?;
        }
        let renewer = inner.clone();
        std::thread::Builder::new()
            .name("warpfit-lease".into())
            .spawn(move || renew(&renewer))?;
        Ok(Jobs { inner })
    }

    /// This process's name as the owner of the jobs it runs.
    pub fn owner(&self) -> &str {
        &self.inner.owner
    }

    /// The number of workers.
    pub fn workers(&self) -> usize {
        self.inner.config.workers.max(1)
    }

    /// The most jobs that may wait.
    pub fn max_queue(&self) -> usize {
        self.inner.config.max_queue
    }

    /// Tells idle workers that a job was queued.
    pub fn notify(&self) {
        let (count, cv) = &self.inner.wake;
        *lock(count) += 1;
        cv.notify_all();
    }

    /// The fraction done of a job this process runs (0 before its first step).
    pub fn progress(&self, id: &str) -> Option<f64> {
        let p = lock(&self.inner.progress);
        Some(p.get(id)?.fraction())
    }

    /// Whether the workers were told to stop.
    pub fn stopping(&self) -> bool {
        self.inner.stop.load(Ordering::SeqCst)
    }

    /// Stops taking jobs (the running fits go on).
    pub fn halt(&self) {
        self.inner.stop.store(true, Ordering::SeqCst);
        self.notify();
    }

    /// Stops taking jobs, waits up to `grace` for the running fits to end, and gives those
    /// still running back to the queue.
    pub fn stop(&self, grace: Duration) -> Stopped {
        self.halt();
        let deadline = Instant::now() + grace;
        let mut running = lock(&self.inner.running);
        while !running.is_empty() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            running = self
                .inner
                .idle
                .wait_timeout(running, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        let mut left: Vec<String> = running.iter().cloned().collect();
        left.sort();
        drop(running);
        let mut released = Vec::new();
        for id in left {
            match self.inner.store.index().release(&id, &self.inner.owner) {
                Ok(true) => released.push(id),
                Ok(false) => {}
                Err(e) => tracing::error!(job = %id, "job {id}: {}", one_line(&e)),
            }
        }
        Stopped { released }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn worker(inner: &Inner) {
    let mut seen = *lock(&inner.wake.0);
    loop {
        // the claim and its entry among the running fits under one lock, the stop checked
        // under it too: else a SIGTERM between the two would find no running fit, give
        // nothing back to the queue and leave a claimed job behind
        let mut running = lock(&inner.running);
        if inner.stop.load(Ordering::SeqCst) {
            break;
        }
        let claimed = inner
            .store
            .index()
            .claim(&inner.owner, inner.config.lease.as_millis() as i64);
        if let Ok(Some(claim)) = &claimed {
            running.insert(claim.id.clone());
        }
        drop(running);
        match claimed {
            Ok(Some(claim)) => {
                run_one(inner, &claim);
                lock(&inner.running).remove(&claim.id);
                inner.idle.notify_all();
            }
            Ok(None) => {
                let (count, cv) = &inner.wake;
                let mut c = lock(count);
                if *c == seen && !inner.stop.load(Ordering::SeqCst) {
                    c = cv
                        .wait_timeout(c, inner.config.poll)
                        .unwrap_or_else(|p| p.into_inner())
                        .0;
                }
                seen = *c;
            }
            Err(e) => {
                tracing::error!("taking a job: {}", one_line(&e));
                std::thread::sleep(inner.config.poll);
            }
        }
    }
}

/// Extends the leases of the running jobs every third of the lease.
fn renew(inner: &Inner) {
    let every = inner.config.lease / 3;
    loop {
        std::thread::sleep(every);
        if lock(&inner.running).is_empty() {
            if inner.stop.load(Ordering::SeqCst) {
                return;
            }
            continue;
        }
        if let Err(e) = inner
            .store
            .index()
            .renew(&inner.owner, inner.config.lease.as_millis() as i64)
        {
            tracing::error!("renewing the leases: {}", one_line(&e));
        }
    }
}

fn run_one(inner: &Inner, claim: &Claim) {
    let store = &inner.store;
    let id = claim.id.as_str();
    let owner = inner.owner.as_str();
    if claim.attempts > MAX_ATTEMPTS {
        let message = format!(
            "the fit was interrupted {} times (its server stopped or died during the fit); post the scan again",
            claim.attempts - 1
        );
        if let Err(e) = store.index().finish_failed(id, Some(owner), &message) {
            tracing::error!(job = %id, "job {id}: {}", one_line(&e));
        }
        return;
    }
    let started = Instant::now();
    let bar = Arc::new(Counter::new());
    lock(&inner.progress).insert(id.to_string(), bar.clone());
    let outcome = match store.get(id) {
        Ok(Some(job)) => {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| execute(store, &job, &bar)))
                .unwrap_or_else(|panic| {
                    let what = panic
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_default();
                    Err(format!(
                        "internal error in the fit (a bug, please report): {what}"
                    ))
                })
        }
        Ok(None) => Err("the job vanished from the store".to_string()),
        Err(e) => Err(one_line(&e)),
    };
    let (recorded, what): (Result<bool, StoreError>, &str) = match outcome {
        Ok(fit) => (store.index().finish_done(id, owner, &fit), "done"),
        Err(message) => (
            store.index().finish_failed(id, Some(owner), &message),
            "failed",
        ),
    };
    match recorded {
        Ok(true) => {
            let seconds = started.elapsed().as_secs_f64();
            tracing::info!(
                job = %id,
                outcome = what,
                seconds,
                attempt = claim.attempts,
                "fit {id} {what} in {seconds:.1} s (attempt {})",
                claim.attempts
            )
        }
        Ok(false) => tracing::warn!(
            job = %id,
            "fit {id}: this process lost its lease (another took the job); its result is dropped"
        ),
        Err(e) => tracing::error!(job = %id, "job {id}: {}", one_line(&e)),
    }
    lock(&inner.progress).remove(id);
}

/// Replaces the store's own file paths in a message by the names the client gave.
pub fn client_message(message: &str, names: &[(String, String)]) -> String {
    let mut m = message.to_string();
    for (stored, given) in names {
        m = m.replace(stored.as_str(), given);
    }
    m
}

/// What `warpfit fit --cad CAD --scan SCAN… --effects LIST --factors F [--rest R] -o ID.json` does,
/// on the stored files.
fn execute(store: &Store, job: &JobRecord, bar: &Counter) -> Result<NewFit, String> {
    let mut names: Vec<(String, String)> = Vec::new();
    let cad_path = store.path(&job.cad_file);
    names.push((cad_path.display().to_string(), job.cad_name.clone()));
    let fail = |e: &(dyn std::error::Error + 'static), names: &[(String, String)]| {
        client_message(&one_line(e), names)
    };
    let cad = crate::io::read_mesh(&cad_path)
        .map_err(|e| fail(&e, &names))?
        .mesh;
    let mut views = Vec::new();
    for s in &job.scans {
        let path = store.path(&s.file);
        names.push((path.display().to_string(), s.name.clone()));
        // a scanned mesh keeps its area weights (E57 scans are merged, as `read_scan` does)
        let read = crate::io::read_scan_with(&path, &Default::default())
            .map_err(|e| fail(&e, &names))?
            .merged_view();
        views.push(View {
            name: s.name.clone(),
            points: read.points,
            weights: read.weights,
            initial: None,
        });
    }
    let opts = FitOptions {
        rest: job.rest.iter().map(|f| fitting::Face::parse(f)).collect(),
        cloud: Some(usize::MAX),
        ..FitOptions::default()
    };
    let fit = fitting::fit(&cad, &views, &job.effects, &opts, bar).map_err(|e| fail(&e, &names))?;
    bar.finish();
    let file = crate::fit::report::fit_file(&fit, &job.cad_name, job.factors.clone());
    let fit_rel = format!("store/fits/{}.json", job.id);
    file.write(&store.path(&fit_rel))
        .map_err(|e| fail(&e, &names))?;
    crate::plot::cloud::write_deviation_cloud(
        &deviations_path(store, &job.id),
        &fit.cloud,
        usize::MAX,
    )
    .map_err(|e| fail(&e, &names))?;
    let view = crate::plot::view::ViewFit {
        file: &file,
        views: fit.views.iter().map(|v| v.name.clone()).collect(),
    };
    crate::plot::view::write_view(
        &view_path(store, &job.id),
        &fit.cloud,
        crate::plot::view::MAX_VIEW_POINTS,
        &cad,
        &view,
    )
    .map_err(|e| fail(&e, &names))?;
    let plots_dir = store.folder("plots");
    let written = crate::plot::fit::write_fit_plots(&fit, &cad, &plots_dir, &job.id)
        .map_err(|e| fail(&e, &names))?;
    // in PLOT_KINDS' order; the lack-of-fit plot only where the model check ran
    let plots = PLOT_KINDS
        .iter()
        .take(written.len())
        .map(|k| k.to_string())
        .collect();
    let summary = FitSummary {
        rms: file.residual.as_ref().map(|r| r.rms),
        rms_before: file.residual.as_ref().and_then(|r| r.rms_before),
        n_points: file.residual.as_ref().map(|r| r.n_points),
        n_inliers: file.residual.as_ref().map(|r| r.n_inliers),
        effects: file
            .effects
            .iter()
            .map(|e| {
                serde_json::json!({
                    "effect": e.effect,
                    "params": e.params,
                    "std_error": e.std_error,
                })
            })
            .collect(),
    };
    Ok(NewFit {
        fit_file: fit_rel,
        plots,
        summary,
    })
}

/// Path of the stored deviation cloud of fit `id`, beside its fit file (`id` checked by the
/// caller).
pub fn deviations_path(store: &Store, id: &str) -> std::path::PathBuf {
    store.folder("fits").join(format!("{id}.deviations.ply"))
}

/// Path of the stored scene of fit `id`'s 3D view, beside its fit file (`id` checked by the
/// caller).
pub fn view_path(store: &Store, id: &str) -> std::path::PathBuf {
    store.folder("fits").join(format!("{id}.view.bin"))
}

/// Path of a stored plot of fit `id` (`id` checked by the caller).
pub fn plot_path(store: &Store, id: &str, kind: &str) -> std::path::PathBuf {
    store.folder("plots").join(format!("{id}.{kind}.png"))
}
