//! `warpfit regions --cad CAD.stl [-o REGIONS.json]` (INTERFACE.md): proposes a regions file
//! from the CAD alone, prints it as a table and draws it on the part (`REGIONS.png`).

use std::path::PathBuf;

use warpfit::model::regions::propose;
use warpfit::plot::regions::plot_regions;

#[derive(clap::Args)]
pub struct Args {
    /// The nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// The proposed regions file (default: CAD.regions.json beside the CAD).
    #[arg(short, long, value_name = "REGIONS.json")]
    output: Option<PathBuf>,
    /// The drawing of the regions on the part (default: the output with `.png`).
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
    /// Skip the drawing.
    #[arg(long)]
    no_plot: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let proposal = propose(&cad);
    let output = args
        .output
        .clone()
        .unwrap_or_else(|| args.cad.with_extension("regions.json"));
    let plot = args
        .plot
        .clone()
        .unwrap_or_else(|| output.with_extension("png"));
    proposal.regions.write(&output)?;
    if !args.no_plot {
        let drawn: Vec<_> = proposal
            .regions
            .regions
            .iter()
            .zip(proposal.cuboids())
            .map(|(r, c)| (r.name.clone(), c))
            .collect();
        let title = format!(
            "{} — proposed regions",
            args.cad
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        );
        if let Err(e) = plot_regions(&plot, &cad, &drawn, &title) {
            let _ = std::fs::remove_file(&output);
            return Err(e.into());
        }
    }
    let n = proposal.bodies.len();
    outln!(
        "{}: {} {}, {} regions",
        args.cad.display(),
        n,
        if n == 1 { "body" } else { "bodies" },
        proposal.regions.regions.len()
    );
    outln!(
        "{:<18} {:>4} {:<7} {:<26} {:<26} {:<7} effects",
        "region",
        "body",
        "feature",
        "min (mm)",
        "max (mm)",
        "frame"
    );
    let f3 = |v: [f64; 3]| format!("{:.2}, {:.2}, {:.2}", v[0], v[1], v[2]);
    for ((r, c), kind) in proposal
        .regions
        .regions
        .iter()
        .zip(proposal.cuboids())
        .zip(&proposal.kinds)
    {
        outln!(
            "{:<18} {:>4} {:<7} {:<26} {:<26} {:<7} {}",
            r.name,
            r.body.unwrap_or(0),
            kind.name(),
            f3(c.min),
            f3(c.max),
            match r.frame {
                warpfit::model::regions::RegionFrame::Cad => "cad",
                warpfit::model::regions::RegionFrame::Turned => "turned",
            },
            r.effects.join(", ")
        );
    }
    for note in &proposal.notes {
        outln!("note: {note}");
    }
    outln!(
        "wrote {}{} (edit it: the rules are in GUIDE.md, 'The regions file')",
        output.display(),
        if args.no_plot {
            String::new()
        } else {
            format!(" and {}", plot.display())
        }
    );
    Ok(())
}
