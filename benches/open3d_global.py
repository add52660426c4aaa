"""Open3D's global registration of one scan to a reference surface: the recipe of Open3D's
global registration tutorial (FPFH features + RANSAC, refined by point-to-plane ICP), with its
parameters scaled by the part's size. benches/real.rs runs it beside `warpfit register` on
the same files (`cargo bench --bench real`).

Each run, timed from reading the files to the refined pose (the interpreter's start and
`import open3d` are not timed):

- the reference: the STL (mm) read with `read_triangle_mesh`, its duplicated vertices merged
  (an STL repeats them per triangle) and its vertices taken as the target cloud with the
  mesh's vertex normals;
- the scan: the PLY (mm) read with `read_point_cloud`;
- voxel = the reference's bounding-box diagonal / 40 (the tutorial's scale, 1/40–1/50);
  both clouds downsampled to it, normals in a radius of 2 voxels (30 neighbours at most),
  FPFH in a radius of 5 voxels (100 neighbours at most);
- `registration_ransac_based_on_feature_matching`: mutual filter, max. correspondence
  1.5 voxels, point-to-point estimation, ransac_n 3, edge-length (0.9) and distance checkers,
  `RANSACConvergenceCriteria(100000, 0.999)`;
- `registration_icp` point-to-plane on every scan point against the target, max.
  correspondence 0.4 voxel, from the RANSAC pose (default convergence criteria).

Writes JSON: Open3D's version, the voxel, and per run the seconds (total and per stage), the
4×4 scan-to-reference transformation, the ICP's fitness and inlier RMSE. Open3D's random
generator is seeded with --seed + the run's index, so a run can be repeated.
"""

import argparse
import json
import time

import numpy as np
import open3d as o3d

REG = o3d.pipelines.registration
ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--cad", required=True, help="reference surface, STL (mm)")
ap.add_argument("--scan", required=True, help="scan, PLY (mm)")
ap.add_argument("--runs", type=int, default=1)
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--diagonal-fraction", type=float, default=40.0,
                help="voxel = reference diagonal / this (default 40)")
ap.add_argument("-o", "--output", required=True, help="output JSON")
args = ap.parse_args()


def features(cloud, voxel):
    down = cloud.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = REG.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return down, fpfh


def register(seed):
    o3d.utility.random.seed(seed)
    t0 = time.perf_counter()
    mesh = o3d.io.read_triangle_mesh(args.cad)
    mesh.remove_duplicated_vertices()
    mesh.compute_vertex_normals()
    target = o3d.geometry.PointCloud(mesh.vertices)
    target.normals = mesh.vertex_normals
    source = o3d.io.read_point_cloud(args.scan)
    t_read = time.perf_counter()
    voxel = float(np.linalg.norm(target.get_max_bound() - target.get_min_bound())) / args.diagonal_fraction
    source_down, source_fpfh = features(source, voxel)
    target_down, target_fpfh = features(target, voxel)
    t_features = time.perf_counter()
    d = 1.5 * voxel
    ransac = REG.registration_ransac_based_on_feature_matching(
        source_down, target_down, source_fpfh, target_fpfh, True, d,
        REG.TransformationEstimationPointToPoint(False), 3,
        [REG.CorrespondenceCheckerBasedOnEdgeLength(0.9), REG.CorrespondenceCheckerBasedOnDistance(d)],
        REG.RANSACConvergenceCriteria(100000, 0.999))
    t_ransac = time.perf_counter()
    icp = REG.registration_icp(source, target, 0.4 * voxel, ransac.transformation,
                               REG.TransformationEstimationPointToPlane())
    t_icp = time.perf_counter()
    return {
        "seconds": t_icp - t0,
        "stages": {"read": t_read - t0, "features": t_features - t_read,
                   "ransac": t_ransac - t_features, "icp": t_icp - t_ransac},
        "transformation": np.asarray(icp.transformation).tolist(),
        "fitness": icp.fitness,
        "inlier_rmse": icp.inlier_rmse,
        "ransac_fitness": ransac.fitness,
        "points": len(source.points),
        "target_points": len(target.points),
        "voxel": voxel,
    }


runs = [register(args.seed + k) for k in range(args.runs)]
with open(args.output, "w") as f:
    json.dump({"open3d": o3d.__version__, "runs": runs}, f)
