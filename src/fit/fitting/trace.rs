//! `WARPFIT_DEBUG` timing of the fit's stages on stderr (wall and CPU seconds).

use std::time::Instant;

/// Prints the time at the end of each stage when `WARPFIT_DEBUG` is set.
pub(super) struct Trace {
    t0: Instant,
    debug: bool,
}

impl Trace {
    pub(super) fn start() -> Trace {
        Trace {
            t0: Instant::now(),
            debug: std::env::var_os("WARPFIT_DEBUG").is_some(),
        }
    }

    pub(super) fn stage(&self, name: &str) {
        if self.debug {
            eprintln!(
                "stage {name}: {:.2} s wall, {:.2} CPU s",
                self.t0.elapsed().as_secs_f64(),
                process_cpu_s()
            );
        }
    }
}

/// CPU seconds of this process so far (utime + stime of all threads, Linux
/// `/proc/self/stat`, 100 ticks per second); NaN elsewhere. For `WARPFIT_DEBUG` only.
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
