#!/usr/bin/env bash
# The processing benchmark, side by side, in one command: builds the Rust bench (release),
# which writes the shared volumes as raw files and times Voltile; then times the peers (VTK with
# 2 threads, numpy, scikit-image) on the same files in bench/.venv; prints one table.
#
#   bench/run-process.sh            256³ u8, 512³ u8, 512³ f32 (about 10 minutes on 2 cores)
#   QUICK=1 bench/run-process.sh    256³ u8 only
#   VOLTILE_BENCH_ONLY=iso,hist2d   only the ops whose names contain these words
#
# Data and raw results go to ${BENCH_DATA:-target/bench-process} (about 1 GB for the full run).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
data=${BENCH_DATA:-$root/target/bench-process}
mkdir -p "$data"
quick=()
if [ "${QUICK:-0}" = "1" ]; then quick=(quick); fi
python=$(bench/setup-venv.sh)
echo "== Voltile (cargo bench, release)" >&2
cargo bench -p voltile-process --bench peers -- "$data" "${quick[@]}"
echo "== peers (VTK, numpy, scikit-image)" >&2
"$python" bench/process/peers.py "$data" "${quick[@]}"
echo "== table" >&2
"$python" bench/process/table.py "$data" | tee "$data/table.md"
