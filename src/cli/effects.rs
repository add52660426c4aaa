//! `warpfit effects [--json]`: the effect catalogue (INTERFACE.md).

use warpfit::geometry::Cuboid;
use warpfit::model::effects::{catalogue, Effect, Freeform};

#[derive(clap::Args)]
pub struct Args {
    /// Print JSON (a list, one object per effect) instead of text.
    #[arg(long)]
    json: bool,
}

/// Ranges depend on the cuboid; the catalogue states them symbolically.
fn range_text(e: &dyn Effect, param: &str) -> &'static str {
    match (e.name(), param) {
        ("curling", "d") => "0 < d < L/2",
        ("trapezoid", "b") => "0 < b < h",
        ("trapezoid", "h") => "b < h < H and 2h < L",
        ("blocked_shrinkage", "d1") => "d1 > 0 and d1 + d2 < L/2",
        ("blocked_shrinkage", "d2") => "d2 > 0 and d1 + d2 < L/2",
        ("blocked_shrinkage", "lambda") => "0 < lambda < 1",
        ("pincushion", "b") => "0 < b < min(L, W, H)/2",
        ("shrinkage", _) => "-0.5 < s < 0.5",
        _ => "any finite value",
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let example = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0])?;
    if args.json {
        let mut all: Vec<&dyn Effect> = catalogue().to_vec();
        all.push(&Freeform);
        let list: Vec<serde_json::Value> = all
            .iter()
            .map(|e| {
                serde_json::json!({
                    "name": e.name(),
                    "class": e.class(),
                    "description": e.description(),
                    "control_points": e.control_point_count(),
                    "orders": e.orders(),
                    "breakpoints": e.breakpoint_text(),
                    "params": e.params().iter().map(|p| serde_json::json!({
                        "name": p.name, "unit": p.unit, "meaning": p.meaning, "kind": p.kind,
                        "valid_range": range_text(*e, p.name),
                    })).collect::<Vec<_>>(),
                    "example_on_tensile_bar": e.example(&example),
                })
            })
            .collect();
        outln!("{}", serde_json::to_string_pretty(&list)?);
        return Ok(());
    }
    let mut all: Vec<&dyn Effect> = catalogue().to_vec();
    all.push(&Freeform);
    for e in all {
        let o = e.orders();
        let b = e.breakpoint_text();
        outln!(
            "{} — {} ({} control points)",
            e.name(),
            e.description(),
            e.control_point_count()
        );
        outln!(
            "  orders X/Y/Z: {}/{}/{}; inner break-points X: {}; Y: {}; Z: {}",
            o[0],
            o[1],
            o[2],
            b[0],
            b[1],
            b[2]
        );
        for p in e.params() {
            outln!(
                "  {:<8} [{}]  {}  ({})",
                p.name,
                p.unit,
                p.meaning,
                range_text(e, p.name)
            );
        }
        outln!();
    }
    Ok(())
}
