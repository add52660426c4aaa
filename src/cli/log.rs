//! The binary's subscriber of `tracing` events (the library's and the commands'), on
//! standard error, installed once in `main`.
//!
//! What shows ([`directives`]): by default warnings and errors of every crate and warpfit's
//! info events (the commands' notes, `warpfit serve`'s log); `-v` adds warpfit's debug events
//! (the fit's stage timing, the registration's and segmentation's diagnostics), `-vv` its
//! trace events (the robust cost of every start and candidate), `-q` shows errors only.
//! `RUST_LOG`, when set, is the whole filter instead of the flags (env-filter syntax:
//! `RUST_LOG=warpfit::fit=debug`, `RUST_LOG=info,warpfit::scan::segment=debug`; the fit's
//! spans `fit`, `registration` (field `view`) and `freeform_round` (field `round`) select the
//! events within them: `RUST_LOG='[registration]=debug'`).
//!
//! The lines are plain text, without time, colour or level columns, as the messages always
//! were ([`Plain`]): a warning is `warning: <message>`, an info event is its message, a line
//! of the service (target `warpfit::serve…`) is `warpfit serve: <message>` at any level, and
//! debug and trace events name their target and show their fields:
//! `warpfit::fit::fitting::trace: stage done stage="subsample fitted" wall_s=0.41 cpu_s=0.77`.

use std::fmt::{self, Write as _};

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::EnvFilter;

/// The filter's directives from `-v` (`verbose` times) and `-q`.
fn directives(verbose: u8, quiet: bool) -> &'static str {
    match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn,warpfit=info",
        (false, 1) => "warn,warpfit=debug",
        (false, _) => "warn,warpfit=trace",
    }
}

/// The filter: `RUST_LOG` when set and not empty, else the flags' [`directives`].
fn filter(rust_log: Option<&str>, verbose: u8, quiet: bool) -> EnvFilter {
    let spec = match rust_log.map(str::trim) {
        Some(env) if !env.is_empty() => env,
        _ => directives(verbose, quiet),
    };
    // invalid directives are skipped, each with a line on stderr
    EnvFilter::builder().with_regex(false).parse_lossy(spec)
}

/// Installs the subscriber for the whole process (once, first thing in `main`).
pub fn install(verbose: u8, quiet: bool) {
    let rust_log = std::env::var(EnvFilter::DEFAULT_ENV).ok();
    // a second install (none here) would leave the first in place
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter(rust_log.as_deref(), verbose, quiet))
        .with_writer(std::io::stderr)
        .event_format(Plain)
        .try_init();
}

/// Whether warpfit's debug events are shown (the fit's progress bar then stays hidden, so
/// that it does not draw over their lines).
pub fn debugging() -> bool {
    tracing::enabled!(target: "warpfit::fit", Level::DEBUG)
}

/// The plain line of an event (see the module doc).
struct Plain;

impl<S, N> FormatEvent<S, N> for Plain
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let meta = event.metadata();
        let mut fields = Fields::default();
        event.record(&mut fields);
        w.write_str(&line(*meta.level(), meta.target(), &fields))?;
        writeln!(w)
    }
}

/// The text of an event's line, without its newline.
fn line(level: Level, target: &str, fields: &Fields) -> String {
    let mut s = String::new();
    if matches!(level, Level::DEBUG | Level::TRACE) {
        s.push_str(target);
        s.push(':');
        if !fields.message.is_empty() {
            s.push(' ');
            s.push_str(&fields.message);
        }
        s.push_str(&fields.rest);
        return s;
    }
    if target == "warpfit::serve" || target.starts_with("warpfit::serve::") {
        s.push_str("warpfit serve: ");
    } else if level == Level::WARN {
        s.push_str("warning: ");
    } else if level == Level::ERROR {
        s.push_str("error: ");
    }
    s.push_str(&fields.message);
    s
}

/// An event's message, and its other fields as ` name=value` (shown at debug and trace).
#[derive(Default)]
struct Fields {
    message: String,
    rest: String,
}

impl Fields {
    fn field(&mut self, field: &Field, value: fmt::Arguments<'_>) {
        if field.name() == "message" {
            let _ = self.message.write_fmt(value);
        } else {
            let _ = write!(self.rest, " {}={value}", field.name());
        }
    }
}

impl Visit for Fields {
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.field(field, format_args!("{}", short(value)));
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.field(field, format_args!("{value}"));
        } else {
            self.field(field, format_args!("{value:?}"));
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        self.field(field, format_args!("{value:?}"));
    }
}

/// `x` to six significant digits, in its shortest decimal form (0.41, 0.0000123457).
fn short(x: f64) -> f64 {
    if !x.is_finite() || x == 0.0 {
        return x;
    }
    format!("{x:.5e}").parse().unwrap_or(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(message: &str, rest: &str) -> Fields {
        Fields {
            message: message.into(),
            rest: rest.into(),
        }
    }

    #[test]
    fn numbers_keep_six_significant_digits() {
        assert_eq!(short(0.123456789).to_string(), "0.123457");
        assert_eq!(short(1234567.0).to_string(), "1234570");
        assert_eq!(short(0.5).to_string(), "0.5");
        assert!(short(f64::NAN).is_nan());
    }

    #[test]
    fn the_flags_choose_the_levels() {
        assert_eq!(directives(0, false), "warn,warpfit=info");
        assert_eq!(directives(1, false), "warn,warpfit=debug");
        assert_eq!(directives(2, false), "warn,warpfit=trace");
        assert_eq!(directives(3, true), "error");
    }

    #[test]
    fn rust_log_replaces_the_flags() {
        let f = filter(Some("warpfit::fit=debug"), 0, true).to_string();
        assert_eq!(f, "warpfit::fit=debug");
        let f = filter(Some("  "), 0, true).to_string();
        assert_eq!(f, "error");
        assert_eq!(filter(None, 1, false).to_string(), "warpfit=debug,warn");
    }

    #[test]
    fn lines_keep_the_old_prefixes() {
        let w = fields("a.stl: 1 trailing bytes", " file=\"a.stl\"");
        assert_eq!(
            line(Level::WARN, "warpfit::cli::input", &w),
            "warning: a.stl: 1 trailing bytes"
        );
        let n = fields("plot: fit.png", "");
        assert_eq!(line(Level::INFO, "warpfit::cli::fit", &n), "plot: fit.png");
        let r = fields("GET /healthz 200 0.3 ms", " status=200");
        assert_eq!(
            line(Level::INFO, "warpfit::serve::http", &r),
            "warpfit serve: GET /healthz 200 0.3 ms"
        );
        assert_eq!(
            line(
                Level::WARN,
                "warpfit::serve::jobs",
                &fields("job 7: gone", "")
            ),
            "warpfit serve: job 7: gone"
        );
        let d = fields("stage done", " stage=\"coarse\" wall_s=0.41");
        assert_eq!(
            line(Level::DEBUG, "warpfit::fit::fitting::trace", &d),
            "warpfit::fit::fitting::trace: stage done stage=\"coarse\" wall_s=0.41"
        );
        assert_eq!(line(Level::TRACE, "t", &fields("", " n=3")), "t: n=3");
    }
}
