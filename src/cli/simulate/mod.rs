//! `warpfit simulate --cad CAD.stl --recipe R.json -o SCAN.ply [--noise MM]
//! [--outliers FRACTION] [--seed N] …` (INTERFACE.md): a synthetic laser-line scan of the
//! part warped by the recipe (see `warpfit::scan::simulate`). Points in the CAD frame, or in the
//! scanner's frame when a pose on the table is given.

mod part;
mod scene;
mod truth;

use std::path::PathBuf;

use warpfit::geometry::Vector3;
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    pub(super) cad: PathBuf,
    /// Recipe or fit file whose effects warp the part (a truth file of the sample scans works).
    #[arg(long)]
    pub(super) recipe: PathBuf,
    /// Output scan (binary little-endian PLY, float x y z; a scanned mesh with `--mesh`).
    #[arg(short, long)]
    pub(super) output: PathBuf,
    /// Write the scan as a scanned mesh: the range image triangulated, triangles across depth
    /// jumps dropped (STL when the output ends in .stl, else PLY with faces).
    #[arg(long)]
    pub(super) mesh: bool,
    /// σ of the Gaussian noise along the laser ray, mm.
    #[arg(long, default_value_t = 0.015, allow_negative_numbers = true)]
    pub(super) noise: f64,
    /// Fraction of the output points that are outliers.
    #[arg(long, default_value_t = 0.005, allow_negative_numbers = true)]
    pub(super) outliers: f64,
    /// Seed of the noise and outliers: the same seed gives the same file.
    #[arg(long, default_value_t = 0)]
    pub(super) seed: u64,
    /// Profile spacing along the scanner's axis of motion (X), mm.
    #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
    pub(super) spacing: f64,
    /// Longest edge of the refined mesh that carries the warp, mm.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub(super) max_edge: f64,
    /// Fail rather than refine the CAD to more triangles than this (memory: ~0.3 kB each).
    #[arg(long, default_value_t = warpfit::scan::simulate::DEFAULT_MAX_TRIANGLES)]
    pub(super) max_triangles: usize,
    /// Pitch of the sensor about Y for the two sweeps, degrees (0: one vertical sweep, which
    /// leaves the end faces unseen).
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
    pub(super) pitch_deg: f64,
    /// Pose: turn of the part about the scanner's Z axis, degrees.
    #[arg(long, allow_negative_numbers = true)]
    pub(super) turn_deg: Option<f64>,
    /// Pose: tilt about the scanner's X axis, or X,Y, degrees.
    #[arg(long, value_delimiter = ',', num_args = 1, allow_hyphen_values = true)]
    pub(super) tilt_deg: Option<Vec<f64>>,
    /// Pose: shift X,Y,Z in the scanner frame after laying the part down, mm.
    #[arg(long, value_delimiter = ',', num_args = 1, allow_hyphen_values = true)]
    pub(super) offset: Option<Vec<f64>>,
    /// Pose: the part turned over 180° about X (the view of the down skin).
    #[arg(long)]
    pub(super) upside_down: bool,
    /// Also write the truth: the recipe and the true registration (`p_cad = R·p_scan + t`).
    #[arg(long)]
    pub(super) truth: Option<PathBuf>,
    /// Scene: the part lies on a table plate (30 mm beyond the objects), scanned with it.
    #[arg(long)]
    pub(super) table: bool,
    /// Scene: a 30×30×20 mm clamp block beside the part.
    #[arg(long)]
    pub(super) clamp: bool,
    /// Scene: a 30×30×20 mm clamp block against a side of the part as it lies (-x, +x, -y,
    /// +y, before --turn-deg): SIDE, or SIDE:GAP with the gap in mm (default 0, touching);
    /// repeatable, one object a side.
    #[arg(long, value_name = "SIDE[:GAP]", allow_hyphen_values = true)]
    pub(super) clamp_at: Vec<String>,
    /// Scene: a second copy of the part, warped and lying alike, against a side of it
    /// (SIDE or SIDE:GAP, as --clamp-at); the truth lists its pose among the parts.
    #[arg(long, value_name = "SIDE[:GAP]", allow_hyphen_values = true)]
    pub(super) copy_at: Vec<String>,
    /// Scene: another object beside the part (a reference-part name or an STL); repeatable.
    #[arg(long)]
    pub(super) other_part: Vec<String>,
    /// Scene: the face the part lies on: flat, upside-down, side (90° about X), end (90°
    /// about Y).
    #[arg(long)]
    pub(super) rest: Option<String>,
    /// Scene: every body of the CAD is a part of a build job, each laid loose on the table
    /// (turned by a further 25° each); the truth lists each body's pose.
    #[arg(long)]
    pub(super) bodies: bool,
    /// A handheld scan, no table: the part turned by these X,Y,Z Euler angles (degrees),
    /// seen from one side and, cropped to half, from the opposite side.
    #[arg(long, value_delimiter = ',', num_args = 1, allow_hyphen_values = true)]
    pub(super) handheld: Option<Vec<f64>>,
}

impl Args {
    /// Writes the scan to `-o`: points, or with `--mesh` the scanned mesh (an STL path
    /// without `--mesh` is refused: an STL holds no point cloud).
    pub(super) fn write_scan(
        &self,
        points: &[warpfit::geometry::Point3],
        ray_dirs: &[Vector3],
        image: &[[u32; 3]],
    ) -> anyhow::Result<()> {
        let stl = self
            .output
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("stl"));
        if stl && !self.mesh {
            anyhow::bail!(
                "{}: an STL holds a mesh, not points: add --mesh to write the scanned mesh",
                self.output.display()
            );
        }
        let opts = warpfit::scan::scan_mesh::MeshOptions::for_spacing(self.spacing);
        let written = warpfit::scan::scan_mesh::write_scan(
            &self.output,
            points,
            ray_dirs,
            image,
            self.mesh.then_some(&opts),
        )?;
        if let Some(n) = written {
            outln!("{}: scanned mesh of {n} triangles", self.output.display());
        }
        Ok(())
    }

    /// A simulation error, with the CAD named where the CAD is what cannot be simulated (its
    /// refinement is over the triangle limit).
    pub(super) fn name_the_cad(&self, e: warpfit::scan::simulate::SimError) -> anyhow::Error {
        match e {
            e @ warpfit::scan::simulate::SimError::TooFine { .. } => {
                anyhow::anyhow!("{}: {e}", self.cad.display())
            }
            other => other.into(),
        }
    }

    fn scene_given(&self) -> bool {
        self.table
            || self.clamp
            || !self.clamp_at.is_empty()
            || !self.copy_at.is_empty()
            || !self.other_part.is_empty()
            || self.rest.is_some()
            || self.bodies
            || self.handheld.is_some()
    }
}

/// A scene (table, fixtures, other objects, a handheld pass, a build job's bodies) when any
/// of its options is given, else the part alone on the scanner's table.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let fit = FitFile::read(&args.recipe)?;
    // where regions meet, the fields fade out as `fit` and `compensate` model them
    let recipe =
        warpfit::model::regions::blend_recipe(&cad, &Recipe::from_fit(&fit, &args.recipe)?);
    if args.scene_given() {
        return scene::run(&args, &cad, &recipe);
    }
    part::run(&args, &cad, &recipe)
}
