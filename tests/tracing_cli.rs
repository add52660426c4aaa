//! What the binary writes on stderr from the `tracing` events (src/cli/log.rs): warnings as
//! `warning: …` by default, none with `-q`; warpfit's debug lines (`<target>: <message>
//! key=value…`) with `-v` or a `RUST_LOG` naming their target, and none otherwise;
//! `RUST_LOG` in place of the flags.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// `warpfit args` with `RUST_LOG` set to `rust_log`, or unset.
fn warpfit(rust_log: Option<&str>, args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_warpfit"));
    cmd.args(args);
    match rust_log {
        Some(v) => cmd.env("RUST_LOG", v),
        None => cmd.env_remove("RUST_LOG"),
    };
    cmd.output().expect("the warpfit binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The lines of `err` led by a target under `prefix` (`warpfit::fit` …).
fn lines_of<'a>(err: &'a str, prefix: &str) -> Vec<&'a str> {
    err.lines()
        .filter(|l| {
            l.split_once(": ")
                .is_some_and(|(t, _)| t == prefix || t.starts_with(&format!("{prefix}::")))
        })
        .collect()
}

/// A small simulated scan of the curled bar lying on a table (so that the clutter search
/// has a plane to report), and its CAD.
fn bar_on_a_table(dir: &Path) -> (PathBuf, PathBuf) {
    let cad = scans().join("bar-curl.stl");
    let scan = dir.join("bar.ply");
    let o = warpfit(
        None,
        &[
            "simulate",
            "--cad",
            s(&cad),
            "--recipe",
            s(&scans().join("bar-curl.truth.json")),
            "--spacing",
            "1.5",
            "--max-edge",
            "1.0",
            "--seed",
            "3",
            "--table",
            "-o",
            s(&scan),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    (cad, scan)
}

/// `warpfit <flags> fit … <extra>` (curling, `--no-plots` unless `extra` names a plot
/// folder), which must succeed: its standard output and standard error.
fn fit_with(
    rust_log: Option<&str>,
    flags: &[&str],
    (cad, scan, out): (&Path, &Path, &Path),
    extra: &[&str],
) -> (String, String) {
    let plots = extra.contains(&"--plots");
    let args: Vec<&str> = flags
        .iter()
        .copied()
        .chain([
            "fit",
            "--cad",
            s(cad),
            "--scan",
            s(scan),
            "--effects",
            "curling",
            "-o",
            s(out),
        ])
        .chain((!plots).then_some("--no-plots"))
        .chain(extra.iter().copied())
        .collect();
    let o = warpfit(rust_log, &args);
    let err = stderr(&o);
    assert!(o.status.success(), "{args:?}: {err}");
    (String::from_utf8_lossy(&o.stdout).into_owned(), err)
}

/// [`fit_with`]'s standard error, no plots.
fn fit(rust_log: Option<&str>, flags: &[&str], cad: &Path, scan: &Path, out: &Path) -> String {
    fit_with(rust_log, flags, (cad, scan, out), &[]).1
}

#[test]
fn debug_lines_show_for_their_target_alone_and_only_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = bar_on_a_table(dir.path());
    let out = dir.path().join("fit.json");

    // by default: no diagnostics
    let plain = fit(None, &[], &cad, &scan, &out);
    assert!(lines_of(&plain, "warpfit").is_empty(), "{plain}");
    assert!(out.exists());

    // RUST_LOG naming the fit: its debug lines, with their fields, and no one else's
    let err = fit(Some("warpfit::fit=debug"), &[], &cad, &scan, &out);
    let fit_lines = lines_of(&err, "warpfit::fit");
    assert!(
        fit_lines.iter().any(|l| l.starts_with(
            "warpfit::fit::fitting::trace: stage done stage=\"coarse registration done\" wall_s="
        ) && l.contains(" cpu_s=")),
        "{err}"
    );
    assert!(
        fit_lines
            .iter()
            .any(|l| l.starts_with("warpfit::fit::registration: ")),
        "{err}"
    );
    assert!(
        fit_lines
            .iter()
            .any(|l| l.starts_with("warpfit::fit::fitting::solve: outer iteration ")),
        "{err}"
    );
    assert!(lines_of(&err, "warpfit::scan").is_empty(), "{err}");
    // the cost of each start and candidate is a trace event, not shown at debug
    assert!(
        !err.contains("warpfit::fit::fitting::engine: cost"),
        "{err}"
    );
    assert_eq!(
        err.lines().count(),
        fit_lines.len(),
        "only the fit's lines: {err}"
    );

    // -v: warpfit's debug lines, the clutter search's among them
    let err = fit(None, &["-v"], &cad, &scan, &out);
    assert!(
        !lines_of(&err, "warpfit::scan::segment").is_empty(),
        "{err}"
    );
    assert!(
        err.contains("warpfit::fit::fitting::trace: stage done"),
        "{err}"
    );
    assert!(
        !err.contains("warpfit::fit::fitting::engine: cost"),
        "{err}"
    );
}

#[test]
fn vv_shows_the_trace_events_too() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = bar_on_a_table(dir.path());
    let out = dir.path().join("fit.json");
    let err = fit(None, &["-vv"], &cad, &scan, &out);
    assert!(
        err.contains("warpfit::fit::fitting::trace: stage done"),
        "{err}"
    );
    let costs = lines_of(&err, "warpfit::fit::fitting::engine");
    assert!(costs.len() >= 2, "{err}");
    assert!(
        costs
            .iter()
            .all(|l| l.starts_with("warpfit::fit::fitting::engine: cost n=")
                && l.contains(" sigma=")),
        "{err}"
    );
}

#[test]
fn fit_notes_its_plots_by_default_and_quiet_keeps_everything_but_errors_away() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = bar_on_a_table(dir.path());
    let out = dir.path().join("fit.json");
    let plots = dir.path().join("plots");
    let files = (cad.as_path(), scan.as_path(), out.as_path());
    let (summary, err) = fit_with(None, &[], files, &["--plots", s(&plots)]);
    assert!(summary.contains("curling:"), "{summary}");
    assert!(err.lines().count() >= 4, "{err}");
    assert!(
        err.lines()
            .all(|l| l.starts_with(&format!("plot: {}", plots.display()))),
        "{err}"
    );
    // -q (before the command or as fit's own --quiet): no notes, no summary
    for flags in [&["-q"][..], &[]] {
        let extra: &[&str] = if flags.is_empty() { &["--quiet"] } else { &[] };
        let extra = [extra, &["--plots", s(&plots)]].concat();
        let (summary, err) = fit_with(None, flags, files, &extra);
        assert_eq!((summary.as_str(), err.as_str()), ("", ""), "{flags:?}");
    }
}

/// A binary STL with a byte past its triangles: read, with a warning.
fn odd_stl() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/formats/stl/numpystl_stl_binary_HalfDonut.stl")
}

#[test]
fn warnings_show_as_before_and_quiet_keeps_errors_alone() {
    let stl = odd_stl();
    let o = warpfit(None, &["info", "--json", s(&stl)]);
    assert!(o.status.success());
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with(&format!("warning: {}: ", stl.display()))
            && err.contains("1 trailing bytes"),
        "{err}"
    );
    // -q before or after the command: no warning, the output unchanged
    for args in [
        &["-q", "info", "--json", s(&stl)][..],
        &["info", "--json", s(&stl), "--quiet"][..],
    ] {
        let q = warpfit(None, args);
        assert!(q.status.success());
        assert_eq!(stderr(&q), "", "{args:?}");
        assert_eq!(q.stdout, o.stdout);
    }
    // errors still show, as one line
    let e = warpfit(None, &["-q", "info", "no-such-file.stl"]);
    assert!(!e.status.success());
    let err = stderr(&e);
    assert!(
        err.starts_with("warpfit: error: ") && err.contains("no-such-file.stl"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

#[test]
fn rust_log_takes_the_place_of_the_flags() {
    let stl = odd_stl();
    // -q, but RUST_LOG asks for warnings
    let o = warpfit(Some("warn"), &["-q", "info", "--json", s(&stl)]);
    assert!(stderr(&o).starts_with("warning: "), "{}", stderr(&o));
    // RUST_LOG=error: no warning without -q either
    let o = warpfit(Some("error"), &["info", "--json", s(&stl)]);
    assert_eq!(stderr(&o), "");
    // an empty RUST_LOG counts as unset
    let o = warpfit(Some(""), &["info", "--json", s(&stl)]);
    assert!(stderr(&o).starts_with("warning: "), "{}", stderr(&o));
}

#[test]
fn verbose_and_quiet_do_not_go_together() {
    let o = warpfit(None, &["-v", "-q", "info", s(&odd_stl())]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--quiet"), "{}", stderr(&o));
}
