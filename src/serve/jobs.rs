//! The job queue: a bounded pool of worker threads (default one per core) takes queued fits
//! in order of submission and runs exactly what `warpfit fit` runs (read the CAD and the
//! scans, [`crate::fitting::fit`], [`crate::report::fit_file`], the plots). The fit's
//! progress goes to a [`Counter`], which gives the poll its progress `pos / len`.
//! A panic inside a fit fails that job, never the server.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};

use super::store::{FitSummary, JobRecord, NewFit, Store};
use crate::fitting::{FitOptions, View};
use crate::progress::Counter;

/// The kinds of plot a fit has, as `warpfit fit` names them.
pub const PLOT_KINDS: [&str; 3] = ["deviation", "profile", "histogram"];

/// The queue was full.
#[derive(Debug, thiserror::Error)]
#[error("the job queue is full ({0} fits waiting): try again later")]
pub struct QueueFull(pub usize);

struct Inner {
    store: Arc<Store>,
    queue: Mutex<VecDeque<String>>,
    wake: Condvar,
    progress: Mutex<HashMap<String, Arc<Counter>>>,
    max_queue: usize,
    stop: AtomicBool,
}

/// The queue and its workers.
#[derive(Clone)]
pub struct Jobs {
    inner: Arc<Inner>,
}

impl Jobs {
    /// Starts `workers` threads (at least one) over `store`; `max_queue` bounds the waiting
    /// jobs.
    pub fn start(store: Arc<Store>, workers: usize, max_queue: usize) -> std::io::Result<Jobs> {
        let inner = Arc::new(Inner {
            store,
            queue: Mutex::new(VecDeque::new()),
            wake: Condvar::new(),
            progress: Mutex::new(HashMap::new()),
            max_queue,
            stop: AtomicBool::new(false),
        });
        for w in 0..workers.max(1) {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name(format!("warpfit-fit-{w}"))
                .spawn(move || worker(&inner))?;
        }
        Ok(Jobs { inner })
    }

    /// Whether another job fits into the queue now.
    pub fn has_room(&self) -> bool {
        lock(&self.inner.queue).len() < self.inner.max_queue
    }

    /// Appends a job (already `queued` in the store).
    pub fn submit(&self, id: String) -> Result<(), QueueFull> {
        let mut q = lock(&self.inner.queue);
        if q.len() >= self.inner.max_queue {
            return Err(QueueFull(q.len()));
        }
        q.push_back(id);
        self.inner.wake.notify_one();
        Ok(())
    }

    /// Appends jobs found queued at start-up (no bound: they were accepted before).
    pub fn resume(&self, ids: Vec<String>) {
        let mut q = lock(&self.inner.queue);
        q.extend(ids);
        self.inner.wake.notify_all();
    }

    /// The fraction done of a running job (0 before its first step).
    pub fn progress(&self, id: &str) -> Option<f64> {
        let p = lock(&self.inner.progress);
        Some(p.get(id)?.fraction())
    }

    /// Jobs waiting.
    pub fn queued(&self) -> usize {
        lock(&self.inner.queue).len()
    }

    /// Lets the workers finish their current fit and stop.
    pub fn stop(&self) {
        self.inner.stop.store(true, Ordering::SeqCst);
        self.inner.wake.notify_all();
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn worker(inner: &Inner) {
    loop {
        let id = {
            let mut q = lock(&inner.queue);
            loop {
                if inner.stop.load(Ordering::SeqCst) {
                    return;
                }
                if let Some(id) = q.pop_front() {
                    break id;
                }
                q = inner.wake.wait(q).unwrap_or_else(|p| p.into_inner());
            }
        };
        run_one(inner, &id);
    }
}

fn run_one(inner: &Inner, id: &str) {
    let store = &inner.store;
    match store.set_running(id) {
        Ok(true) => {}
        Ok(false) => return,
        Err(e) => {
            eprintln!("warpfit serve: job {id}: {e}");
            return;
        }
    }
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
        Err(e) => Err(e.to_string()),
    };
    let recorded = match outcome {
        Ok(fit) => store.finish_done(id, &fit),
        Err(message) => store.finish_failed(id, &message),
    };
    if let Err(e) = recorded {
        eprintln!("warpfit serve: job {id}: {e}");
    }
    lock(&inner.progress).remove(id);
}

/// One line of an error and its sources, as `warpfit` prints it.
pub use crate::error::one_line;

/// Replaces the store's own file paths in a message by the names the client gave.
pub fn client_message(message: &str, names: &[(String, String)]) -> String {
    let mut m = message.to_string();
    for (stored, given) in names {
        m = m.replace(stored.as_str(), given);
    }
    m
}

/// What `warpfit fit --cad CAD --scan SCAN… --effects LIST --factors F -o ID.json` does,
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
        let points = crate::io::read_scan(&path).map_err(|e| fail(&e, &names))?;
        views.push(View {
            name: s.name.clone(),
            points,
            initial: None,
        });
    }
    let full = crate::full_fit::fit_all(&cad, &views, &job.effects, &FitOptions::default(), bar)
        .map_err(|e| fail(&e, &names))?;
    bar.finish();
    let file = full.fit_file(&job.cad_name, job.factors.clone());
    let fit = full.fit;
    let fit_rel = format!("store/fits/{}.json", job.id);
    file.write(&store.path(&fit_rel))
        .map_err(|e| fail(&e, &names))?;
    let plots_dir = store.folder("plots");
    crate::plot::fit::write_fit_plots(&fit, &cad, &plots_dir, &job.id)
        .map_err(|e| fail(&e, &names))?;
    let plots = PLOT_KINDS.iter().map(|k| k.to_string()).collect();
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

/// Path of a stored plot of fit `id` (`id` checked by the caller).
pub fn plot_path(store: &Store, id: &str, kind: &str) -> std::path::PathBuf {
    store.folder("plots").join(format!("{id}.{kind}.png"))
}
