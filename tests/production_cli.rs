//! CLI tests of the production path (issue 12): `warpfit part` (a composite), `warpfit
//! regions`, `warpfit recipe` and `warpfit compensate` on the recipe; and their bad inputs
//! (one-line errors naming the file and the region, no output left behind).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_warpfit");

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run warpfit")
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "warpfit {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr)
}

fn fails(args: &[&str], needles: &[&str]) {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(1),
        "warpfit {args:?} should fail: {err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: '{n}' not in: {err}");
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn cad_and_settings_to_a_compensated_stl_in_two_commands() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| -> PathBuf { dir.path().join(n) };
    let study = Path::new(env!("CARGO_MANIFEST_DIR")).join("scans/studies/polymer-study.csv");
    ok(&["part", "bar-with-tower", "-o", s(&d("part.stl"))]);
    let out = ok(&[
        "regions",
        "--cad",
        s(&d("part.stl")),
        "-o",
        s(&d("regions.json")),
    ]);
    assert!(out.contains("bar1") && out.contains("block1"), "{out}");
    assert!(d("regions.png").exists());
    let regions = json(&d("regions.json"));
    let bar = &regions["regions"][1];
    assert_eq!(bar["name"], "bar1");
    assert_eq!(bar["max"], serde_json::json!([95.0, 20.0, 8.0]));
    ok(&["regress", "--study", s(&study), "-o", s(&d("model.json"))]);
    // the two commands
    let out = ok(&[
        "recipe",
        "--model",
        s(&d("model.json")),
        "--cad",
        s(&d("part.stl")),
        "--regions",
        "auto",
        "--factors",
        "material=PolyPor,binder_entry_pct=18,orientation_deg=0",
        "-o",
        s(&d("recipe.json")),
    ]);
    assert!(out.contains("warning: extrapolated: scale = 0.25"), "{out}");
    let recipe = json(&d("recipe.json"));
    assert_eq!(recipe["schema"], "warpfit.fit/1");
    assert_eq!(recipe["recipe"]["extrapolated"], true);
    let effects = recipe["effects"].as_array().unwrap();
    assert_eq!(effects.len(), 3, "{recipe}");
    assert!(effects
        .iter()
        .all(|e| e["name"].is_string() && e["interval_90"].is_object()));
    let out = ok(&[
        "compensate",
        "--cad",
        s(&d("part.stl")),
        "--fit",
        s(&d("recipe.json")),
        "-o",
        s(&d("out.stl")),
    ]);
    assert!(
        out.contains("region bar1 (curling)") && out.contains("region block1"),
        "{out}"
    );
    let report = json(&d("out.report.json"));
    assert_eq!(report["closed"]["output"], true);
    let per = report["predicted"]["regions"].as_array().unwrap();
    assert_eq!(per.len(), 2);
    for r in per {
        // the recipe at factor 1: the forward model prints the compensated part true
        let (b, a) = (
            r["before"]["rms"].as_f64().unwrap(),
            r["after"]["rms"].as_f64().unwrap(),
        );
        assert!(b > 0.0 && a <= 0.05 * b, "{r}");
        let (b, a) = (
            r["before"]["max"].as_f64().unwrap(),
            r["after"]["max"].as_f64().unwrap(),
        );
        assert!(b > 0.0 && a <= 0.10 * b, "{r}");
        assert!(
            r["name"].is_string() && r["samples"].as_u64().unwrap() > 100,
            "{r}"
        );
    }
    let mesh = warpfit::io::read_mesh(&d("out.stl")).unwrap().mesh;
    assert!(mesh.is_closed());
}

#[test]
fn bad_regions_and_recipes_are_one_line_errors_naming_the_file_and_the_region() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| -> PathBuf { dir.path().join(n) };
    ok(&["part", "bar-with-tower", "-o", s(&d("part.stl"))]);
    // a fit whose region lies off the CAD
    std::fs::write(
        d("off.json"),
        r#"{"schema": "warpfit.fit/1", "effects": [{"effect": "curling", "name": "ghost",
            "region": {"min": [0, 0, 40], "max": [95, 20, 48]}, "params": {"d": 20, "h1": 0.3, "h2": 0.2}}]}"#,
    )
    .unwrap();
    fails(
        &[
            "compensate",
            "--cad",
            s(&d("part.stl")),
            "--fit",
            s(&d("off.json")),
            "-o",
            s(&d("o.stl")),
        ],
        &["off.json", "region 'ghost'", "lies outside the CAD"],
    );
    assert!(!d("o.stl").exists());
    // a regions file with a region off the CAD, and one that is not JSON
    std::fs::write(
        d("r.json"),
        r#"{"regions": [{"name": "roof", "min": [0, 0, 30], "max": [95, 20, 35], "effects": ["curling"]}]}"#,
    )
    .unwrap();
    std::fs::write(d("bad.json"), "{").unwrap();
    std::fs::write(d("model.json"), "{}").unwrap();
    let args = |regions: &str| {
        vec![
            "recipe".to_string(),
            "--model".into(),
            s(&d("model.json")).into(),
            "--cad".into(),
            s(&d("part.stl")).into(),
            "--regions".into(),
            regions.into(),
            "--factors".into(),
            "material=PolyPor,binder_entry_pct=15,orientation_deg=0".into(),
            "-o".into(),
            s(&d("rec.json")).into(),
        ]
    };
    let a: Vec<String> = args(s(&d("r.json")));
    fails(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["model.json", "not a warpfit model file"],
    );
    let study = Path::new(env!("CARGO_MANIFEST_DIR")).join("scans/studies/polymer-study.csv");
    ok(&["regress", "--study", s(&study), "-o", s(&d("model.json"))]);
    fails(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["r.json", "region 'roof'", "outside the CAD"],
    );
    let a: Vec<String> = args(s(&d("bad.json")));
    fails(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["bad.json", "not a warpfit regions file"],
    );
    let mut a: Vec<String> = args("auto");
    a[8] = "material=PolyPor,binder_entry_pct=15".into();
    fails(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["orientation_deg is missing"],
    );
    assert!(!d("rec.json").exists());
    fails(
        &["regions", "--cad", s(&d("nothing.stl"))],
        &["nothing.stl"],
    );
}
