//! CLI tests of `warpfit regress`, `warpfit table` and `warpfit calibrate`: the sample study,
//! a study generated from known trends (predictions judged against the truth), the paper's
//! Table 1, and bad inputs (one-line errors, no output left behind).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use warpfit::produce::regression::synth::{generate, probe_settings, trends, Design, MATERIALS};

const BIN: &str = env!("CARGO_BIN_EXE_warpfit");

/// A file of the repository (the sample studies are in `scans/studies/`).
fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run warpfit")
}

fn ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "warpfit {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs a command that must fail with a one-line message containing every `needle`.
fn fails(args: &[&str], needles: &[&str]) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(1),
        "warpfit {args:?} should fail: {err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    for n in needles {
        assert!(err.contains(n), "'{n}' missing from: {err}");
    }
    err
}

fn read_table(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header = r.headers().unwrap().iter().map(str::to_string).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(str::to_string).collect())
        .collect();
    (header, rows)
}

fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

#[test]
fn sample_study_regresses_and_the_table_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_string_lossy().into_owned();
    let study = repo("scans/studies/polymer-study.csv");
    ok(&[
        "regress",
        "--study",
        study.to_str().unwrap(),
        "-o",
        &d("MODEL.json"),
    ]);
    let model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("MODEL.json")).unwrap()).unwrap();
    assert_eq!(model["schema"], "warpfit.model/1");
    assert!(model["study"]["hash"]
        .as_str()
        .unwrap()
        .starts_with("fnv1a64:"));
    assert_eq!(model["study"]["rows"], 1152);
    assert_eq!(model["base"]["binder_entry_pct"], 15.0);
    let models = model["models"].as_array().unwrap();
    assert_eq!(models.len(), 8);
    for m in models {
        let name = format!("{}.{}", m["effect"], m["param"]);
        let r2 = m["diagnostics"]["r2_weighted"].as_f64().unwrap();
        assert!(r2 > 0.9, "{name}: weighted R² {r2}");
        assert!(
            m["complexity"]["binder_knots"].as_u64().unwrap() >= 2,
            "{name}"
        );
        assert!(
            m["selection"]["candidates_tried"].as_u64().unwrap() > 5,
            "{name}"
        );
        assert!(
            m["diagnostics"]["cv_error_median_relative"]
                .as_f64()
                .unwrap()
                < 0.1,
            "{name}"
        );
    }
    for e in ["curling", "trapezoid", "blocked_shrinkage", "pincushion"] {
        let png = std::fs::read(d(&format!("MODEL.{e}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{e}");
        assert!(png.len() > 20_000, "{e}: {} bytes", png.len());
    }

    let table1 = repo("scans/studies/table1-reprints.csv");
    ok(&[
        "calibrate",
        "--reprints",
        table1.to_str().unwrap(),
        "-o",
        &d("FACTORS.json"),
    ]);
    std::fs::write(
        d("G.csv"),
        "material,binder_entry_pct,orientation_deg,scale\n\
         PolyPor,15,0,1\n\
         PolyDens,20,45,1\n\
         PolyDens,18,10,1.5\n\
         PolyPor,40,0,1\n",
    )
    .unwrap();
    let out = ok(&[
        "table",
        "--model",
        &d("MODEL.json"),
        "--grid",
        &d("G.csv"),
        "-o",
        &d("TABLE.csv"),
        "--factors",
        &d("FACTORS.json"),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("line 5")
            && err.contains("binder_entry_pct = 40 is outside the studied range 10–35"),
        "{err}"
    );
    let (header, rows) = read_table(&dir.path().join("TABLE.csv"));
    assert_eq!(
        header[..4],
        ["material", "binder_entry_pct", "orientation_deg", "scale"]
    );
    assert_eq!(
        header[4..7],
        ["curling.h1", "curling.h1_lo", "curling.h1_hi"]
    );
    assert_eq!(header.last().unwrap(), "extrapolated");
    // 8 parameters × 3 + 4 factor columns + 4 settings + 1 flag
    assert_eq!(header.len(), 4 + 24 + 4 + 1);
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[1][..4], ["PolyDens", "20", "45", "1"]);
    let num = |r: usize, c: &str| rows[r][col(&header, c)].parse::<f64>().unwrap();
    // at the base, PolyPor curling h1: the study's three prints average 0.2889 mm
    let (v, lo, hi) = (
        num(0, "curling.h1"),
        num(0, "curling.h1_lo"),
        num(0, "curling.h1_hi"),
    );
    assert!(
        lo < v && v < hi && lo < 0.2889 && 0.2889 < hi,
        "{lo} {v} {hi}"
    );
    assert!((v - 0.2889).abs() < 0.03, "{v}");
    // the sign change of the pincushion depth is not at 15 %
    assert!(num(0, "pincushion.t_ypos") > 0.0);
    let f = num(0, "curling.factor");
    assert!((f - 2.17).abs() < 0.03 * 2.17, "{f}");
    let f = num(0, "blocked_shrinkage.factor");
    assert!((f - 0.70).abs() < 0.03 * 0.70, "{f}");
    assert!(rows[0][col(&header, "pincushion.factor")].is_empty());
    assert_eq!(rows[3].last().unwrap(), "binder_entry_pct");
    assert_eq!(rows[2].last().unwrap(), "");

    // --strict turns the flag into an error, and no table is written
    fails(
        &[
            "table",
            "--model",
            &d("MODEL.json"),
            "--grid",
            &d("G.csv"),
            "-o",
            &d("T2.csv"),
            "--strict",
        ],
        &["G.csv", "line 5", "outside the studied range"],
    );
    assert!(!dir.path().join("T2.csv").exists());
}

#[test]
fn a_study_from_known_trends_predicts_unstudied_settings_through_the_cli() {
    let seed = 7_311;
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_string_lossy().into_owned();
    let trends = trends();
    let study = generate(&Design::sample(), &trends, seed);
    std::fs::write(d("S.csv"), study.to_csv().unwrap()).unwrap();
    ok(&[
        "regress",
        "--study",
        &d("S.csv"),
        "-o",
        &d("M.json"),
        "--no-plots",
    ]);
    let probes = probe_settings(120, seed + 1);
    let mut grid = String::from("material,binder_entry_pct,orientation_deg,scale\n");
    for p in &probes {
        grid += &format!(
            "{},{},{},{}\n",
            p.material, p.binder_entry_pct, p.orientation_deg, p.scale
        );
    }
    std::fs::write(d("G.csv"), grid).unwrap();
    ok(&[
        "table",
        "--model",
        &d("M.json"),
        "--grid",
        &d("G.csv"),
        "-o",
        &d("T.csv"),
    ]);
    let (header, rows) = read_table(&dir.path().join("T.csv"));
    assert_eq!(rows.len(), probes.len());
    let mut errs = Vec::new();
    let mut covered = 0;
    for t in &trends {
        let name = format!("{}.{}", t.effect, t.param);
        let (cv, cl, ch) = (
            col(&header, &name),
            col(&header, &format!("{name}_lo")),
            col(&header, &format!("{name}_hi")),
        );
        for (p, r) in probes.iter().zip(&rows) {
            let truth = t.value(p).unwrap();
            let m = MATERIALS.iter().position(|x| *x == p.material).unwrap();
            let v: f64 = r[cv].parse().unwrap();
            // relative error, floored at 10 % of the material's base value (values near zero)
            errs.push((v - truth).abs() / truth.abs().max(0.1 * t.base[m].abs()));
            let (lo, hi): (f64, f64) = (r[cl].parse().unwrap(), r[ch].parse().unwrap());
            if lo <= truth && truth <= hi {
                covered += 1;
            }
        }
    }
    let n = errs.len();
    errs.sort_by(f64::total_cmp);
    let med = errs[n / 2];
    let p90 = errs[(n * 9) / 10];
    let coverage = covered as f64 / n as f64;
    eprintln!("seed {seed}: median {med:.4}, p90 {p90:.4}, coverage {coverage:.3} over {n}");
    assert!(med <= 0.06, "seed {seed}: median {med}");
    assert!(p90 <= 0.15, "seed {seed}: p90 {p90}");
    assert!(coverage >= 0.80, "seed {seed}: coverage {coverage}");
}

#[test]
fn study_from_fit_files_gives_the_same_model_as_its_csv() {
    let seed = 5;
    let dir = tempfile::tempdir().unwrap();
    let fits = dir.path().join("fits");
    std::fs::create_dir(&fits).unwrap();
    let trends: Vec<_> = trends()
        .into_iter()
        .filter(|t| t.effect == "curling")
        .collect();
    let study = generate(&Design::sample(), &trends, seed);
    // one fit file per print, its curling parameters with standard errors and its factors
    let mut prints: Vec<String> = study
        .rows
        .iter()
        .filter_map(|r| r.print_id.clone())
        .collect();
    prints.dedup();
    for id in &prints {
        let rows: Vec<_> = study
            .rows
            .iter()
            .filter(|r| r.print_id.as_ref() == Some(id))
            .collect();
        let s = &rows[0].setting;
        let params: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|r| (r.param.clone(), r.value.into()))
            .collect();
        let se: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|r| (r.param.clone(), r.std_error.into()))
            .collect();
        let fit = serde_json::json!({
            "schema": "warpfit.fit/1",
            "effects": [{"effect": "curling", "region": {"min": [0, 0, 0], "max": [95, 20, 8]},
                         "params": params, "std_error": se}],
            "factors": {"material": s.material, "binder_entry_pct": s.binder_entry_pct,
                        "orientation_deg": s.orientation_deg, "scale": s.scale}
        });
        std::fs::write(fits.join(format!("{id}.json")), fit.to_string()).unwrap();
    }
    let csv = dir.path().join("S.csv");
    std::fs::write(&csv, study.to_csv().unwrap()).unwrap();
    let m1 = dir.path().join("M1.json");
    let m2 = dir.path().join("M2.json");
    ok(&[
        "regress",
        "--fits",
        fits.to_str().unwrap(),
        "-o",
        m1.to_str().unwrap(),
        "--no-plots",
    ]);
    ok(&[
        "regress",
        "--study",
        csv.to_str().unwrap(),
        "-o",
        m2.to_str().unwrap(),
        "--no-plots",
    ]);
    let a = warpfit::produce::regression::ModelFile::read(&m1).unwrap();
    let b = warpfit::produce::regression::ModelFile::read(&m2).unwrap();
    assert_eq!(a.models.len(), 3);
    for p in probe_settings(40, seed) {
        for x in &a.models {
            let y = b
                .models
                .iter()
                .find(|y| (&y.effect, &y.param) == (&x.effect, &x.param))
                .unwrap();
            let (px, py) = (x.predict(&p).unwrap(), y.predict(&p).unwrap());
            assert!(
                (px.value - py.value).abs() <= 1e-9 * py.value.abs().max(1e-3),
                "seed {seed}: {p:?}: {} vs {}",
                px.value,
                py.value
            );
        }
    }
}

#[test]
fn bad_studies_and_grids_give_one_line_errors_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_string_lossy().into_owned();
    let header = "print_id,part,material,binder_entry_pct,orientation_deg,scale,effect,param,value,std_error\n";
    std::fs::write(
        d("nocol.csv"),
        "print_id,material,binder_entry_pct,orientation_deg,scale,effect,param,value\nP1,PolyPor,15,0,1,curling,h1,0.3\n",
    )
    .unwrap();
    fails(
        &["regress", "--study", &d("nocol.csv"), "-o", &d("M.json")],
        &["nocol.csv", "missing column 'std_error'"],
    );
    std::fs::write(d("empty.csv"), "").unwrap();
    fails(
        &["regress", "--study", &d("empty.csv"), "-o", &d("M.json")],
        &["empty.csv", "empty file"],
    );
    std::fs::write(
        d("nan.csv"),
        format!("{header}P1,bar,PolyPor,15,0,1,curling,h1,0.3,0.01\nP2,bar,PolyPor,15,0,1,curling,h1,zero.3,0.01\n"),
    )
    .unwrap();
    fails(
        &["regress", "--study", &d("nan.csv"), "-o", &d("M.json")],
        &[
            "nan.csv",
            "line 3, column 'value': 'zero.3' is not a finite number",
        ],
    );
    fails(
        &["regress", "--study", &d("missing.csv"), "-o", &d("M.json")],
        &["missing.csv"],
    );
    assert!(!dir.path().join("M.json").exists());

    // a tiny valid study: one parameter, one factor varied, two materials
    let mut s = String::from(header);
    for (i, (m, b, v)) in [
        ("PolyPor", 10, 0.20),
        ("PolyPor", 15, 0.29),
        ("PolyPor", 20, 0.37),
        ("PolyPor", 15, 0.30),
        ("PolyDens", 10, 1.1),
        ("PolyDens", 15, 1.58),
        ("PolyDens", 20, 2.2),
        ("PolyDens", 15, 1.55),
    ]
    .iter()
    .enumerate()
    {
        s += &format!("P{i},bar,{m},{b},0,1,curling,h1,{v},{}\n", 0.03 * v);
    }
    std::fs::write(d("S.csv"), s).unwrap();
    ok(&[
        "regress",
        "--study",
        &d("S.csv"),
        "-o",
        &d("M.json"),
        "--no-plots",
    ]);
    std::fs::write(
        d("G.csv"),
        "material,binder_entry_pct,orientation_deg,scale\nPolyPor,12,0,1\nPolyFoo,12,0,1\n",
    )
    .unwrap();
    fails(
        &[
            "table",
            "--model",
            &d("M.json"),
            "--grid",
            &d("G.csv"),
            "-o",
            &d("T.csv"),
        ],
        &[
            "G.csv",
            "line 3",
            "unknown material 'PolyFoo'",
            "PolyPor, PolyDens",
        ],
    );
    assert!(!dir.path().join("T.csv").exists());
    // a factor the study never varied is flagged too (orientation was only ever 0°)
    std::fs::write(
        d("G2.csv"),
        "material,binder_entry_pct,orientation_deg,scale\nPolyPor,12,30,2\n",
    )
    .unwrap();
    let out = ok(&[
        "table",
        "--model",
        &d("M.json"),
        "--grid",
        &d("G2.csv"),
        "-o",
        &d("T.csv"),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("orientation_deg = 30 is outside the studied range 0–0"));
    let (_, rows) = read_table(&dir.path().join("T.csv"));
    assert_eq!(rows[0].last().unwrap(), "orientation_deg;scale");
    std::fs::write(
        d("G3.csv"),
        "material,binder_entry_pct,scale\nPolyPor,12,1\n",
    )
    .unwrap();
    fails(
        &[
            "table",
            "--model",
            &d("M.json"),
            "--grid",
            &d("G3.csv"),
            "-o",
            &d("T3.csv"),
        ],
        &["G3.csv", "missing column 'orientation_deg'"],
    );
    std::fs::write(d("bad.json"), "{\"schema\": \"warpfit.model/1\"}").unwrap();
    fails(
        &[
            "table",
            "--model",
            &d("bad.json"),
            "--grid",
            &d("G2.csv"),
            "-o",
            &d("T3.csv"),
        ],
        &["bad.json", "not a warpfit model file"],
    );
    assert!(!dir.path().join("T3.csv").exists());
}

#[test]
fn calibrate_reproduces_table1_and_learns_a_planted_gain_from_fits() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_string_lossy().into_owned();
    let table1 = repo("scans/studies/table1-reprints.csv");
    ok(&[
        "calibrate",
        "--reprints",
        table1.to_str().unwrap(),
        "-o",
        &d("F.json"),
    ]);
    let f: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("F.json")).unwrap()).unwrap();
    for (e, want, rows) in [
        ("curling", 2.17, 2),
        ("blocked_shrinkage", 0.70, 2),
        ("trapezoid", 1.11, 1),
    ] {
        let got = f["factors"][e]["factor"].as_f64().unwrap();
        assert!((got - want).abs() <= 0.03 * want, "{e}: {got} vs {want}");
        assert_eq!(f["factors"][e]["rows"], rows);
        let g = f["factors"][e]["gain"].as_f64().unwrap();
        assert!((g * got - 1.0).abs() < 1e-12);
    }
    assert!(f["factors"]["trapezoid"]["std_error"].is_null());
    assert!(f["factors"]["curling"]["std_error"].as_f64().unwrap() > 0.0);

    // from scans alone: the recipe pre-deformed curling by 2 × (h1, h2) = (0.8, 0.4) mm and
    // the part took 60 % of it: after = before − 0.6 · pre-deformation ⇒ F = 1/0.6
    let region = serde_json::json!({"min": [0, 0, 0], "max": [95, 20, 8]});
    let fit = |h1: f64, h2: f64, b: f64, factor: Option<f64>| {
        let mut curl = serde_json::json!({"effect": "curling", "region": region,
                                          "params": {"d": 27.5, "h1": h1, "h2": h2}});
        let mut trap = serde_json::json!({"effect": "trapezoid", "region": region,
                                          "params": {"b": b, "h": 4.0}});
        if let Some(f) = factor {
            curl["factor"] = f.into();
            trap["factor"] = 1.0.into();
        }
        serde_json::json!({"schema": "warpfit.fit/1", "effects": [curl, trap]}).to_string()
    };
    std::fs::write(d("before.json"), fit(0.4, 0.2, 0.3, None)).unwrap();
    std::fs::write(d("recipe.json"), fit(0.4, 0.2, 0.3, Some(2.0))).unwrap();
    std::fs::write(
        d("after.json"),
        fit(0.4 - 0.6 * 0.8, 0.2 - 0.6 * 0.4, 0.3 - 0.9 * 0.3, None),
    )
    .unwrap();
    ok(&[
        "calibrate",
        "--before",
        &d("before.json"),
        "--after",
        &d("after.json"),
        "--recipe",
        &d("recipe.json"),
        "-o",
        &d("F2.json"),
    ]);
    let f: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("F2.json")).unwrap()).unwrap();
    let c = &f["factors"]["curling"];
    assert!(
        (c["factor"].as_f64().unwrap() - 1.0 / 0.6).abs() < 1e-9,
        "{c}"
    );
    assert_eq!(c["rows"], 2);
    assert!(c["std_error"].as_f64().unwrap() < 1e-9);
    let t = &f["factors"]["trapezoid"];
    assert!(
        (t["factor"].as_f64().unwrap() - 1.0 / 0.9).abs() < 1e-9,
        "{t}"
    );
    assert!(t["std_error"].is_null());

    // bad inputs
    std::fs::write(
        d("R.csv"),
        "effect,precompensation_mm,uncompensated_mm,compensated_mm\ncurling,0,0.3,0.2\n",
    )
    .unwrap();
    fails(
        &["calibrate", "--reprints", &d("R.csv"), "-o", &d("F3.json")],
        &["curling", "zero pre-compensation"],
    );
    // an incomplete fit triple is refused by the argument parser
    let out = run(&[
        "calibrate",
        "--before",
        &d("before.json"),
        "-o",
        &d("F3.json"),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--after"));
    assert!(!dir.path().join("F3.json").exists());
}
