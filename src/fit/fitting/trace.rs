//! Timing of the fit's stages (wall and CPU seconds since the fit began), as debug events
//! of this module's target (`warpfit::fit::fitting::trace`).

use std::time::Instant;

/// Logs the time at the end of each stage.
pub(super) struct Trace {
    t0: Instant,
}

impl Trace {
    pub(super) fn start() -> Trace {
        Trace { t0: Instant::now() }
    }

    pub(super) fn stage(&self, name: &str) {
        // the fields (and /proc) are read only when the event is shown
        tracing::debug!(
            stage = name,
            wall_s = self.t0.elapsed().as_secs_f64(),
            cpu_s = process_cpu_s(),
            "stage done"
        );
    }
}

/// CPU seconds of this process so far (utime + stime of all threads, Linux
/// `/proc/self/stat`, 100 ticks per second); NaN elsewhere. For the stage timing only.
fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN))
        .collect();
    // fields after the name start at 3: utime is field 14, stime 15
    (f.get(11).copied().unwrap_or(f64::NAN) + f.get(12).copied().unwrap_or(f64::NAN)) / 100.0
}
