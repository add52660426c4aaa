//! The inputs the fuzz targets (tests/fuzz, issue 23) crashed on, kept in `tests/data/fuzz/`
//! as `TARGET-what.ext`: each goes through the same reader as its target and must come out
//! as an error of one line, never a panic nor an allocation its size does not justify.

use std::path::{Path, PathBuf};

use warpfit::produce::{calibrate, compensation, production, regression};

fn folder() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz")
}

/// Every message of the target's readers for `path` (one per reader), or why not.
fn messages(target: &str, path: &Path) -> Result<Vec<String>, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&bytes);
    let err = |r: Result<(), String>| r.err().unwrap_or_else(|| "read without an error".into());
    let io = |r: Result<(), warpfit::error::IoError>| err(r.map_err(|e| e.to_string()));
    Ok(match target {
        "ply" => vec![
            io(warpfit::io::ply::read_ply(path).map(drop)),
            io(warpfit::io::ply::read_ply_mesh(path).map(drop)),
        ],
        "stl" => vec![io(warpfit::io::stl::read_stl(path).map(drop))],
        "pcd" => vec![err(warpfit::io::pcd::parse_pcd(&bytes).map(drop))],
        "e57" => vec![io(warpfit::io::e57::read_e57(path).map(drop))],
        "xyz" => vec![io(warpfit::io::xyz::read_xyz(path).map(drop))],
        "grid" => {
            let spec = warpfit::io::GridSpec::new(0.05, 0.1, 0.001)?;
            vec![err(warpfit::io::grid::parse_grid(&text, &spec).map(drop))]
        }
        "obj" => vec![err(warpfit::io::obj::parse_obj(&bytes).map(drop))],
        "fitfile" => vec![match warpfit::FitFile::read(path) {
            Err(e) => e.to_string(),
            Ok(fit) => io(warpfit::Recipe::from_fit(&fit, path).map(drop)),
        }],
        "regions" => vec![io(
            warpfit::model::regions::Regions::parse(path, &text).map(drop)
        )],
        "study" => vec![
            io(regression::Study::parse_csv(path, &bytes).map(drop)),
            io(calibrate::parse_reprints(path, &bytes).map(drop)),
            io(regression::table::parse_grid(path, &bytes).map(drop)),
        ],
        "factors" => vec![
            io(calibrate::Calibration::read(path).map(drop)),
            err(compensation::parse_factor_list(&text)
                .map(drop)
                .map_err(|e| e.to_string())),
            err(production::Settings::parse(&text)
                .map(drop)
                .map_err(|e| e.to_string())),
        ],
        "model" => vec![io(regression::ModelFile::read(path).map(drop))],
        _ => return Err(format!("no fuzz target '{target}'")),
    })
}

#[test]
fn every_input_the_fuzzers_crashed_on_is_a_one_line_error() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().is_some_and(|n| n != "README.md"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no inputs in {}", folder().display());
    let mut bad = Vec::new();
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let target = name.split('-').next().unwrap_or_default().to_string();
        let run = std::panic::catch_unwind(|| messages(&target, path));
        match run {
            Err(_) => bad.push(format!("{name}: panicked")),
            Ok(Err(why)) => bad.push(format!("{name}: {why}")),
            Ok(Ok(list)) => {
                for m in list {
                    if m == "read without an error" || m.contains('\n') || m.is_empty() {
                        bad.push(format!("{name}: not a one-line error: {m:?}"));
                    } else {
                        println!("{name}: {m}");
                    }
                }
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
