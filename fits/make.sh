#!/usr/bin/env bash
# The main job on the sample data: fit every sample scan in scans/ and write the fit files
# and their plots into fits/. Run from the repository root: bash fits/make.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked
W=target/release/warpfit
run() { echo "== $1"; shift; "$W" fit "$@"; }
run bar-curl        --cad scans/bar-curl.stl        --scan scans/bar-curl.ply        --effects curling                 -o fits/bar-curl.json
run bar-curl-shrink --cad scans/bar-curl-shrink.stl --scan scans/bar-curl-shrink.ply --effects curling,shrinkage       -o fits/bar-curl-shrink.json
run box-trapezoid   --cad scans/box-trapezoid.stl   --scan scans/box-trapezoid.ply   --effects trapezoid               -o fits/box-trapezoid.json
run frame-blocked   --cad scans/frame-blocked.stl   --scan scans/frame-blocked.ply   --effects blocked_shrinkage       -o fits/frame-blocked.json
run cube-pincushion --cad scans/cube-pincushion.stl --scan scans/cube-pincushion.ply --effects pincushion --rest -z    -o fits/cube-pincushion.json
run slab-curl-trap  --cad scans/slab-curl-trap.stl  --scan scans/slab-curl-trap.top.ply --scan scans/slab-curl-trap.bottom.ply \
                    --effects curling,trapezoid -o fits/slab-curl-trap.json
