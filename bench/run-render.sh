#!/usr/bin/env bash
# Side-by-side render benchmark: Voltile's CPU ray caster vs VTK's vtkFixedPointVolumeRayCastMapper
# (CPU, 2 threads) and vtkGPUVolumeRayCastMapper (offscreen, Mesa EGL) on the same generated
# volumes, transfer functions, cameras and image size (1024×768), at sample distance 1.0
# (1 sample per voxel). Cases: blobs 256³ u8 whole, zoomed in from outside and from inside;
# blobs 512³ u8 and f32 whole; the CT head phantom 256² × 108 i16 zoomed in from outside and
# inside. Prints what it ran on (CPU, ISA path, threads, load average) and a table with fps and
# ratios; raw JSON lines and the first frame of every renderer land in $OUT (default
# target/bench-render).
#
#   bench/run-render.sh                 # every case, 5 timed frames each (about 10 minutes)
#   SIZES=256 FRAMES=3 bench/run-render.sh
#   ONLY=zoom bench/run-render.sh       # the cases whose key contains a word (comma-separated)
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
only=()
if [ -n "${ONLY:-}" ]; then only=(--only "$ONLY"); fi
rm -f "$out"/case-*.json "$out"/voltile.jsonl "$out"/vtk.jsonl
cargo bench -q -p voltile-render --bench peers -- --sizes "$sizes" --frames "$frames" --out "$out" "${only[@]}" | tee "$out/voltile.jsonl" >&2
echo "== running the VTK half ($("$py" -c 'import vtk; print(vtk.vtkVersion.GetVTKVersion())'))" >&2
"$py" bench/render/peers.py "$out" 2> "$out/vtk.stderr" | tee "$out/vtk.jsonl" >&2
"$py" bench/render/table.py "$out"
