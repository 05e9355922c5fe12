#!/usr/bin/env bash
# Region reads over HTTP (issue 14): a second process, a release `voltile serve`, exports the
# store under /zarr/, and crates/store/examples/remote_read.rs reads the same boxes from the
# local store and over loopback HTTP (`Store::open_url`), each cold (chunk cache emptied), and
# checks that the bytes agree. Goal: HTTP ≥ 50 % of the local store's throughput.
#
#   bench/scale/remote-store.sh                  # blobs 384³ u8, 24 boxes of 128³
#   DIM=512 DTYPE=f32 READS=32 EDGE=96 bench/scale/remote-store.sh
# Results: stdout and $OUT/remote-store.md (default target/bench-scale).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
dim=${DIM:-384}
dtype=${DTYPE:-u8}
reads=${READS:-24}
edge=${EDGE:-128}
out=${OUT:-$root/target/bench-scale}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
mkdir -p "$out"
echo "== building (release)" >&2
cargo build -q --release --locked -p voltile --bin voltile -p voltile-store --example remote_read
bin=$CARGO_TARGET_DIR/release/voltile
store=$out/store
name=blobs${dim}$dtype
if ! "$bin" info "$name" --store "$store" > /dev/null 2>&1; then
  raw=$out/$name.raw
  "$bin" -q generate blobs --dims "${dim}x${dim}x${dim}" --dtype "$dtype" -o "$raw"
  "$bin" -q import "$raw" --dims "${dim}x${dim}x${dim}" --dtype "$dtype" --name "$name" --store "$store"
  rm -f "$raw"
fi
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$bin" -q serve --store "$store" --bind "127.0.0.1:$port" --no-demo > "$out/serve.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  curl -sf "http://127.0.0.1:$port/api/status" > /dev/null 2>&1 && break
  sleep 0.1
done
report=$out/remote-store.md
{
  echo "# Region reads over HTTP — $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo
  echo "- CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1) ($(nproc) threads); load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "- Server: release \`voltile serve\` on loopback, a second process; client: \`Store::open_url\`"
  echo
  "$CARGO_TARGET_DIR/release/examples/remote_read" "$store" "http://127.0.0.1:$port/zarr/" "$name" "$reads" "$edge"
} | tee "$report"
