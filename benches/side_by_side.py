"""Side by side, in one process, on one 1,000,000-point scan: warpfit's joint fit, Open3D's
point-to-plane ICP and SciPy's k-d tree (build + nearest-neighbour queries).

The scan is that of benches/fit.rs: a tensile bar 95 × 20 × 8 mm curled (d 27.5, h1 0.419,
h2 0.244 mm) and shrunk (0.34 / 0.38 / 0.52 %), scanned all round (an upright and an
upside-down `warpfit simulate` scan, profile spacing 0.31 mm, merged into the first scan's
frame), σ = 0.015 mm, 0.5 % outliers, turned 30° and tilted.

- warpfit: `warpfit fit --effects curling,shrinkage` as a subprocess (read, register, fit,
  fit file; no plots), wall time;
- Open3D: `registration_icp` point-to-plane on every scan point against the CAD sampled
  with 1,000,000 points with face normals, from warpfit's coarse pose (`warpfit register`),
  max. correspondence 1 mm, plain and with a Huber kernel;
- SciPy: `cKDTree` built on those CAD samples, queried with every scan point (CAD frame,
  true pose), workers=-1.

Corner errors are against the true registration (largest distance at the CAD's corners;
the bar turned 180° about Z is the same warped part, so that twin counts as right).
Run: benches/run (makes the notebooks' environment and the release binary first).
"""

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import scipy
from scipy.spatial import cKDTree

import wf

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--work", default="target/bench", help="folder for the scan and outputs (kept: the scan is made once)")
ap.add_argument("--target-points", type=int, default=1_000_000)
args = ap.parse_args()
work = Path(args.work); work.mkdir(parents=True, exist_ok=True)

LO, HI = [0.0, 0.0, 0.0], [95.0, 20.0, 8.0]
cad = work / "bar.stl"
scan = work / "bar-1M.ply"
truth_path = work / "bar-1M.truth.json"
if not (cad.exists() and scan.exists() and truth_path.exists()):
    wf.warpfit("part", "tensile-bar", "-o", cad)
    recipe = wf.write_json(work / "recipe.json", wf.recipe([
        ("curling", LO, HI, {"d": 27.5019, "h1": 0.41916, "h2": 0.24392}),
        ("shrinkage", LO, HI, {"sx": 0.003351, "sy": 0.003801, "sz": 0.005241})]))
    parts = []
    for name, seed, extra in (("up", 2026, []), ("down", 2027, ["--upside-down"])):
        wf.warpfit("simulate", "--cad", cad, "--recipe", recipe, "-o", work / f"{name}.ply",
                   "--seed", seed, "--spacing", "0.31", "--max-edge", "1", "--turn-deg", "30",
                   "--tilt-deg", "0.8,-1.2", "--offset", "-150,40,2", "--truth", work / f"{name}.truth.json",
                   *extra)
        parts.append((wf.read_points(work / f"{name}.ply"), wf.load_json(work / f"{name}.truth.json")))
    T1 = wf.as_matrix(*wf.registration(parts[0][1]))
    T2 = wf.as_matrix(*wf.registration(parts[1][1]))
    M = np.linalg.inv(T1) @ T2                                # second scan into the first's frame
    merged = np.concatenate([parts[0][0], parts[1][0] @ M[:3, :3].T + M[:3, 3]])
    wf.write_points(scan, merged)
    truth = parts[0][1]
    truth["views"] = truth["views"][:1]
    wf.write_json(truth_path, truth)
truth = wf.load_json(truth_path)
T_true = wf.as_matrix(*wf.registration(truth))
points = wf.read_points(scan)
print(f"scan: {len(points):,} points ({scan})")

rows = []
fit_out = work / "fit.json"
_, t_fit = wf.warpfit("fit", "--cad", cad, "--scan", scan, "--effects", "curling,shrinkage",
                      "-o", fit_out, "--no-plots", "--quiet")
fit = wf.load_json(fit_out)
e_fit = wf.corner_error(wf.as_matrix(*wf.registration(fit)), T_true, LO, HI)[0]
rows.append(("warpfit fit (read, register, joint fit, write)", t_fit, e_fit))

_, t_reg = wf.warpfit("register", "--cad", cad, "--scan", scan, "-o", work / "reg.json", quiet=True)
reg = wf.load_json(work / "reg.json")
cr = reg["coarse_registration"]
T_coarse = wf.as_matrix(np.array(cr["rotation"]), np.array(cr["translation"]))
# the coarse search may land on the box's upside-down twin; start Open3D on the true side
# (the comparison is of the refinement, not of the search)
e_c, flip = wf.corner_error(T_coarse, T_true, LO, HI)
if any(flip):
    F = np.eye(4)
    for a in range(3):
        if flip[a]:
            F[a, a] = -1.0; F[a, 3] = LO[a] + HI[a]
    T_coarse = F @ T_coarse
rows.append(("warpfit register (coarse search + robust ICP)", t_reg,
             wf.corner_error(wf.as_matrix(*wf.registration(reg)), T_true, LO, HI)[0]))

t = time.perf_counter()
mesh = o3d.io.read_triangle_mesh(str(cad)); mesh.compute_triangle_normals()
target = mesh.sample_points_uniformly(number_of_points=args.target_points, use_triangle_normal=True)
t_sample = time.perf_counter() - t
source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
reg_ = o3d.pipelines.registration
crit = reg_.ICPConvergenceCriteria(relative_fitness=1e-10, relative_rmse=1e-10, max_iteration=30)
for label, est in (("Open3D ICP point-to-plane", reg_.TransformationEstimationPointToPlane()),
                   ("Open3D ICP point-to-plane + Huber",
                    reg_.TransformationEstimationPointToPlane(reg_.HuberLoss(k=1.345 * 0.015)))):
    t = time.perf_counter()
    r = reg_.registration_icp(source, target, 1.0, T_coarse, est, crit)
    dt = time.perf_counter() - t
    rows.append((label, dt, wf.corner_error(np.asarray(r.transformation), T_true, LO, HI)[0]))

q = points @ T_true[:3, :3].T + T_true[:3, 3]
samples = np.asarray(target.points)
t = time.perf_counter(); tree = cKDTree(samples); t_build = time.perf_counter() - t
t = time.perf_counter(); tree.query(q, k=1, workers=-1); t_query = time.perf_counter() - t
rows.append(("SciPy cKDTree build (CAD samples)", t_build, None))
rows.append((f"SciPy cKDTree query ({len(q):,} points, workers=-1)", t_query, None))
rows.append(("Open3D: sample the CAD with normals (not in the ICP time)", t_sample, None))

cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
print(f"\nmachine: {os.cpu_count()} CPUs ({len(os.sched_getaffinity(0))} usable), {cpu}; "
      f"load average {os.getloadavg()[0]:.1f}; Open3D {o3d.__version__}, SciPy {scipy.__version__}, numpy {np.__version__}")
print(f"target: {len(samples):,} CAD samples; scan {len(points):,} points\n")
print(f"| step | wall s | step / warpfit fit | corner error vs truth (mm) |")
print(f"|---|---|---|---|")
for label, s, e in rows:
    print(f"| {label} | {s:.2f} | {s / t_fit:.2f} | {'' if e is None else f'{e:.5f}'} |")
