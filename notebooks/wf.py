"""Helpers shared by the validation notebooks: run the `warpfit` binary, move points in
and out of files, and compare poses. Nothing here computes what warpfit computes; the
notebooks compare warpfit's outputs with Open3D, SciPy and numpy.

Units mm. A registration maps scan into CAD coordinates: p_cad = R @ p_scan + t.
"""

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCANS = ROOT / "scans"


def binary():
    """The release binary: $WARPFIT_BIN, else $CARGO_TARGET_DIR/release/warpfit, else
    target/release/warpfit (notebooks/run builds it)."""
    if os.environ.get("WARPFIT_BIN"):
        path = Path(os.environ["WARPFIT_BIN"])
    else:
        target = Path(os.environ.get("CARGO_TARGET_DIR") or ROOT / "target")
        if not target.is_absolute():
            target = ROOT / target
        path = target / "release" / "warpfit"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no warpfit binary; run notebooks/run or cargo build --release")
    return path


def scratch(name):
    """A fresh folder for a notebook's files ($WARPFIT_NB_SCRATCH, or a temporary one)."""
    base = Path(os.environ.get("WARPFIT_NB_SCRATCH") or tempfile.mkdtemp(prefix="warpfit-nb-"))
    d = base / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def warpfit(*args, quiet=False):
    """Runs `warpfit ARGS`; raises with its one-line error on failure. Returns (stdout, wall s)."""
    cmd = [str(binary())] + [str(a) for a in args]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[1:3])}: exit {r.returncode}: {r.stderr.strip()}")
    if not quiet and r.stdout.strip():
        print(r.stdout.strip())
    return r.stdout, wall


def write_points(path, points):
    """Binary little-endian PLY, double x y z (read exactly by warpfit)."""
    pts = np.ascontiguousarray(points, dtype="<f8")
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pts)}\n"
        "property double x\nproperty double y\nproperty double z\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(pts.tobytes())
    return path


def read_points(path):
    """x y z of a binary little-endian PLY (float or double, as warpfit writes them), float64."""
    with open(path, "rb") as f:
        head = b""
        while not head.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                raise ValueError(f"{path}: no end_header")
            head += line
        lines = head.decode("ascii").splitlines()
        if "format binary_little_endian 1.0" not in lines:
            raise ValueError(f"{path}: not binary little-endian PLY")
        n = next(int(l.split()[2]) for l in lines if l.startswith("element vertex"))
        props = [l.split() for l in lines if l.startswith("property")]
        kinds = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
        dtype = np.dtype([(p[2], kinds[p[1]]) for p in props])
        data = np.frombuffer(f.read(n * dtype.itemsize), dtype=dtype, count=n)
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)


def read_csv(path):
    return np.atleast_2d(np.loadtxt(path, delimiter=",", skiprows=1))


def load_json(path):
    with open(path) as f:
        return json.load(f)


def write_json(path, value):
    with open(path, "w") as f:
        json.dump(value, f, indent=1)
    return path


def registration(fit, view=None):
    """(R, t) of a fit, truth or registration file (view index, or the first)."""
    reg = fit["views"][view]["registration"] if view is not None else fit["registration"]
    return np.array(reg["rotation"], dtype=float), np.array(reg["translation"], dtype=float)


def to_cad(points, R, t):
    return points @ R.T + t


def as_matrix(R, t):
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = t
    return m


def box_corners(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                     for k in (0, 1) for j in (0, 1) for i in (0, 1)])


def corner_error(T_est, T_true, lo, hi, symmetric=True):
    """Largest distance (mm) at the CAD box's corners between where the estimated and the true
    registration put the part: |T_true ∘ T_est⁻¹ (c) − c|. With `symmetric`, the box's own
    symmetries (180° turns about its axes through the centre) are allowed, since a rigid
    registration of a box cannot tell them apart. Returns (error, turn) with turn the axes
    flipped."""
    c = box_corners(lo, hi)
    M = T_true @ np.linalg.inv(T_est)
    q = c @ M[:3, :3].T + M[:3, 3]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    turns = [(0, 0, 0), (1, 1, 0), (0, 1, 1), (1, 0, 1)] if symmetric else [(0, 0, 0)]
    best = None
    for flip in turns:
        f = np.array(flip, bool)
        qq = np.where(f, lo + hi - q, q)
        e = float(np.max(np.linalg.norm(qq - c, axis=1)))
        if best is None or e < best[0]:
            best = (e, flip)
    return best


def fit_params(fit):
    """{'effect.param': (value, std_error)} of a fit or truth file."""
    out = {}
    for e in fit["effects"]:
        for k, v in e["params"].items():
            se = e.get("std_error", {}).get(k)
            out[f"{e['effect']}.{k}"] = (v, se)
    return out


def recipe(effects, schema="warpfit.fit/1"):
    """A recipe file's content from [(effect, region_min, region_max, {param: value}, frame)]."""
    out = []
    for e in effects:
        name, lo, hi, params = e[:4]
        rec = {"effect": name, "region": {"min": list(map(float, lo)), "max": list(map(float, hi))},
               "params": {k: float(v) for k, v in params.items()}}
        if len(e) > 4 and e[4] not in (None, "cad"):
            rec["frame"] = e[4]
        out.append(rec)
    return {"schema": schema, "effects": out}
