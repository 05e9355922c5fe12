#!/usr/bin/env bash
# Side-by-side render benchmark: Voltile's CPU ray caster vs VTK's vtkFixedPointVolumeRayCastMapper
# (CPU, 2 threads) and vtkGPUVolumeRayCastMapper (offscreen, Mesa EGL) on the same generated
# volume, transfer function, camera path and image size (1024×768), at sample distance 1.0
# (1 sample per voxel). Prints a table with fps and ratios; raw JSON lines and the first frame of
# every renderer land in $OUT (default target/bench-render).
#
#   bench/run-render.sh                 # 256³ and 512³, 5 timed frames each
#   SIZES=256 FRAMES=3 bench/run-render.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=$("$root/bench/setup-venv.sh")
sizes=${SIZES:-256,512}
frames=${FRAMES:-5}
out=${OUT:-$root/target/bench-render}
mkdir -p "$out"
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
echo "== building and running the Voltile half (release)" >&2
cargo bench -q -p voltile-render --bench peers -- --sizes "$sizes" --frames "$frames" --out "$out" | tee "$out/voltile.jsonl" >&2
echo "== running the VTK half ($("$py" -c 'import vtk; print(vtk.vtkVersion.GetVTKVersion())'))" >&2
"$py" bench/render/peers.py "$out" ${sizes//,/ } --frames "$frames" 2> "$out/vtk.stderr" | tee "$out/vtk.jsonl" >&2
"$py" bench/render/table.py "$out"
