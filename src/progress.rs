//! Progress of long work (the fit, the scan simulator), reported through a small trait so
//! that the library does not depend on how it is shown: the CLI draws a bar
//! (`src/cli/progress.rs`), the service counts ([`Counter`]), tests pass [`NoProgress`].
//!
//! Work calls [`Progress::set_length`] once with the number of steps it will take, then
//! [`Progress::inc`] as steps finish, possibly from several threads at once.

use std::sync::atomic::{AtomicU64, Ordering};

/// Something that is told how far long work has come.
pub trait Progress: Send + Sync {
    /// The number of steps the work will take (set by the work itself).
    fn set_length(&self, len: u64);
    /// `delta` more steps are done.
    fn inc(&self, delta: u64);
}

/// Progress nobody watches.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn set_length(&self, _len: u64) {}
    fn inc(&self, _delta: u64) {}
}

/// A thread-safe step counter: [`Counter::fraction`] is the share done.
#[derive(Debug, Default)]
pub struct Counter {
    position: AtomicU64,
    length: AtomicU64,
}

impl Counter {
    pub fn new() -> Counter {
        Counter::default()
    }
    /// Steps done so far.
    pub fn position(&self) -> u64 {
        self.position.load(Ordering::Relaxed)
    }
    /// Steps announced (0 before the work has said).
    pub fn length(&self) -> u64 {
        self.length.load(Ordering::Relaxed)
    }
    /// The share done, in [0, 1] (0 before the work has announced its length).
    pub fn fraction(&self) -> f64 {
        let len = self.length();
        if len == 0 {
            0.0
        } else {
            (self.position() as f64 / len as f64).clamp(0.0, 1.0)
        }
    }
    /// Marks the work as done (position = length).
    pub fn finish(&self) {
        self.position.store(self.length(), Ordering::Relaxed);
    }
}

impl Progress for Counter {
    fn set_length(&self, len: u64) {
        self.length.store(len, Ordering::Relaxed);
    }
    fn inc(&self, delta: u64) {
        self.position.fetch_add(delta, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    /// Increments from many threads at once are all counted.
    #[test]
    fn counter_counts_every_step_from_many_threads() {
        let c = Counter::new();
        assert_eq!(c.fraction(), 0.0);
        c.set_length(20_000);
        (0..10_000u64)
            .into_par_iter()
            .for_each(|i| c.inc(1 + i % 2));
        assert_eq!(c.position(), 15_000);
        assert_eq!(c.fraction(), 0.75);
        c.finish();
        assert_eq!(c.position(), 20_000);
        assert_eq!(c.fraction(), 1.0);
        // more steps than announced stay at 1
        c.inc(5);
        assert_eq!(c.fraction(), 1.0);
    }

    /// A trait object works across threads (the simulator and the fit take `&dyn Progress`).
    #[test]
    fn progress_is_usable_as_a_shared_trait_object() {
        let c = Counter::new();
        let p: &dyn Progress = &c;
        p.set_length(8);
        (0..8).into_par_iter().for_each(|_| p.inc(1));
        assert_eq!(c.fraction(), 1.0);
        let none: &dyn Progress = &NoProgress;
        none.set_length(3);
        none.inc(3);
    }
}
