//! `warpfit simulate … --table | --clamp | --clamp-at SIDE[:GAP] | --copy-at SIDE[:GAP] |
//! --other-part P | --rest FACE | --bodies | --handheld RX,RY,RZ`: a scene rather than the part alone (see `warpfit::scan::scene`). Writes
//! the scan (scene frame, table top at z = 0) and, with `--truth`, each part's true
//! registration (`parts`, the first also as `registration`) and the scene's objects.

use anyhow::Context;
use indicatif::ProgressBar;
use serde_json::json;
use warpfit::geometry::mesh::TriMesh;
use warpfit::model::fitfile::Registration;
use warpfit::model::recipe::Recipe;
use warpfit::scan::scene::{
    bodies, simulate_handheld, simulate_scene, Against, Rest, SceneLabel, SceneOptions, ScenePart,
    SceneScan, Side, Toucher,
};
use warpfit::scan::simulate::{ScanOptions, SensorModel};

use super::Args;

fn other_object(name: &str) -> anyhow::Result<TriMesh> {
    if name.to_ascii_lowercase().ends_with(".stl") {
        Ok(warpfit::io::read_mesh(std::path::Path::new(name))?.mesh)
    } else {
        warpfit::model::parts::reference_part(name)
            .with_context(|| format!("--other-part {name}: not an STL file nor a reference part"))
    }
}

pub fn run(args: &Args, cad: &TriMesh, recipe: &Recipe) -> anyhow::Result<()> {
    let (parts, scan) = scene_parts(args, cad, recipe)?;
    let bar = ProgressBar::new_spinner();
    bar.set_message("simulating the scene");
    let scene = simulate(args, &parts, scan)?;
    bar.finish_and_clear();
    args.write_scan(&scene.points, &scene.ray_dirs, &scene.image)?;
    if let Some(path) = &args.truth {
        write_truth(args, recipe, &scene, path)?;
    }
    let count = |l: SceneLabel| scene.label.iter().filter(|x| **x == l).count();
    outln!(
        "{}: {} points ({} on the part(s), {} on the table, {} outliers), scene frame (table top z = 0)",
        args.output.display(),
        scene.points.len(),
        (0..scene.scan_to_cad.len())
            .map(|i| count(SceneLabel::Part(i as u16)))
            .sum::<usize>(),
        count(SceneLabel::Table),
        count(SceneLabel::Outlier),
    );
    Ok(())
}

/// The scene's parts (the CAD or its bodies, each at the rest pose, turned 25° further than
/// the one before) and the scanner's options, from the arguments.
fn scene_parts(
    args: &Args,
    cad: &TriMesh,
    recipe: &Recipe,
) -> anyhow::Result<(Vec<ScenePart>, ScanOptions)> {
    if args.tilt_deg.is_some() || args.offset.is_some() || args.upside_down {
        anyhow::bail!(
            "--tilt-deg, --offset and --upside-down are for a part alone; in a scene use --rest (flat, upside-down, side, end) and --turn-deg"
        );
    }
    let rest = match &args.rest {
        Some(r) => Rest::parse(r)
            .with_context(|| format!("--rest {r}: not one of flat, upside-down, side, end"))?,
        None => Rest::Flat,
    };
    let scan = ScanOptions {
        noise_sigma: args.noise,
        outlier_fraction: args.outliers,
        seed: args.seed,
        spacing: args.spacing,
        max_edge: args.max_edge,
        max_triangles: args.max_triangles,
        sensor: SensorModel {
            pitch_deg: args.pitch_deg,
            ..SensorModel::default()
        },
        ..ScanOptions::default()
    };
    let turn = args.turn_deg.unwrap_or(0.0);
    let bodies_of_cad = if args.bodies {
        bodies(cad)
    } else {
        vec![cad.clone()]
    };
    let parts: Vec<ScenePart> = bodies_of_cad
        .into_iter()
        .enumerate()
        .map(|(i, b)| ScenePart {
            cad: b,
            recipe: recipe.clone(),
            rotation: rest.rotation(),
            turn_deg: turn + 25.0 * i as f64,
        })
        .collect();
    Ok((parts, scan))
}

/// The scan of the scene: handheld (no table, the first part at the given Euler angles) or on
/// the table with the optional clamp and other objects.
fn simulate(args: &Args, parts: &[ScenePart], scan: ScanOptions) -> anyhow::Result<SceneScan> {
    Ok(match &args.handheld {
        Some(angles) => {
            let touching = !args.clamp_at.is_empty() || !args.copy_at.is_empty();
            if angles.len() != 3
                || args.table
                || args.clamp
                || touching
                || !args.other_part.is_empty()
            {
                anyhow::bail!(
                    "--handheld takes X,Y,Z Euler angles in degrees (3 values) and has no table, clamp or other parts"
                );
            }
            let r = |k: usize| angles[k].to_radians();
            let part = ScenePart {
                rotation: nalgebra::UnitQuaternion::from_euler_angles(r(0), r(1), r(2)),
                ..parts[0].clone()
            };
            simulate_handheld(&part, &scan).map_err(|e| args.name_the_cad(e))?
        }
        None => {
            let others = args
                .other_part
                .iter()
                .map(|n| other_object(n))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let opts = SceneOptions {
                scan,
                table_margin_mm: args.table.then_some(30.0),
                clamp_mm: args.clamp.then_some([30.0, 30.0, 20.0]),
                others,
                against: against(args)?,
                ..SceneOptions::default()
            };
            simulate_scene(parts, &opts).map_err(|e| args.name_the_cad(e))?
        }
    })
}

/// The objects of `--clamp-at` (30×30×20 mm blocks) and `--copy-at`, in that order.
fn against(args: &Args) -> anyhow::Result<Vec<Against>> {
    let blocks = args
        .clamp_at
        .iter()
        .map(|s| ("--clamp-at", Toucher::Block([30.0, 30.0, 20.0]), s));
    let copies = args.copy_at.iter().map(|s| ("--copy-at", Toucher::Copy, s));
    blocks
        .chain(copies)
        .map(|(option, object, spec)| {
            let (side, gap) = parse_side_gap(spec)
                .with_context(|| format!("{option} {spec}: give SIDE or SIDE:GAP, SIDE one of -x, +x, -y, +y and GAP a length in mm (0 or more)"))?;
            Ok(Against {
                object,
                side,
                gap_mm: gap,
            })
        })
        .collect()
}

/// `SIDE` or `SIDE:GAP` (gap in mm, default 0).
fn parse_side_gap(spec: &str) -> Option<(Side, f64)> {
    let (side, gap) = match spec.split_once(':') {
        Some((s, g)) => (s, g.trim().parse::<f64>().ok()?),
        None => (spec, 0.0),
    };
    let side = Side::parse(&side.trim().to_ascii_lowercase())?;
    (gap.is_finite() && gap >= 0.0).then_some((side, gap))
}

/// The truth file of a scene: the recipe, each part's true registration (`parts`, the first
/// also as `registration`), the scene's objects and the simulator's settings.
fn write_truth(
    args: &Args,
    recipe: &Recipe,
    scene: &SceneScan,
    path: &std::path::Path,
) -> anyhow::Result<()> {
    let registration = Registration::from_isometry(&scene.scan_to_cad[0]);
    let (mut truth, scan_name) =
        super::truth::truth_file(recipe, registration, &args.output, scene.points.len());
    let count = |l: SceneLabel| scene.label.iter().filter(|x| **x == l).count();
    let parts_json: Vec<_> = scene
        .scan_to_cad
        .iter()
        .enumerate()
        .map(|(i, iso)| {
            json!({
                "body": i,
                "registration": Registration::from_isometry(iso),
                "points": count(SceneLabel::Part(i as u16)),
            })
        })
        .collect();
    let objects: Vec<_> = scene
        .objects
        .iter()
        .map(|(l, b)| json!({"object": format!("{l:?}"), "bounds": b, "points": count(*l)}))
        .collect();
    let extra = [
        ("cad", json!(args.cad.display().to_string())),
        ("scan", json!(scan_name)),
        ("points", json!(scene.points.len())),
        ("table_points", json!(count(SceneLabel::Table))),
        ("outliers", json!(count(SceneLabel::Outlier))),
        (
            "rest",
            json!(args.rest.clone().unwrap_or_else(|| "flat".into())),
        ),
        ("handheld_euler_deg", json!(args.handheld)),
        ("noise_sigma", json!(args.noise)),
        ("outlier_fraction", json!(args.outliers)),
        ("seed", json!(args.seed)),
        ("spacing", json!(args.spacing)),
        ("parts", json!(parts_json)),
        ("scene", json!(objects)),
    ];
    for (k, v) in extra {
        truth.extra.insert(k.to_string(), v);
    }
    for (k, v) in [("clamp_at", &args.clamp_at), ("copy_at", &args.copy_at)] {
        if !v.is_empty() {
            truth.extra.insert(k.to_string(), json!(v));
        }
    }
    truth.write(path)?;
    Ok(())
}
