#!/usr/bin/env bash
# Region reads from S3-compatible object storage (issue 14): s3s-fs (the test suite's server,
# built once by scripts/test.sh into ~/.cache/voltile-tools; VOLTILE_S3S_FS names another) on
# loopback, a second process, holds the dataset that `voltile generate --name` streamed into
# s3://bench/data; crates/store/examples/remote_read.rs reads the same boxes from the local store
# and from S3 (`Store::open_url("s3://…")`, the AWS variables), each cold (chunk cache emptied),
# and checks that the bytes agree; then times `voltile list` of a prefix of CATALOG (24) datasets.
#
#   bench/scale/s3-store.sh                  # blobs 384³ u8, 24 boxes of 128³
#   DIM=512 DTYPE=f32 READS=32 EDGE=96 bench/scale/s3-store.sh
# Results: stdout and $OUT/s3-store.md (default target/bench-scale).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
dim=${DIM:-384}
dtype=${DTYPE:-u8}
reads=${READS:-24}
edge=${EDGE:-128}
out=${OUT:-$root/target/bench-scale}
s3s=${VOLTILE_S3S_FS:-${XDG_CACHE_HOME:-$HOME/.cache}/voltile-tools/s3s-fs-0.14.1/bin/s3s-fs}
if [ ! -x "$s3s" ]; then
  echo "no s3s-fs at $s3s: run scripts/test.sh once (it builds it), or set VOLTILE_S3S_FS" >&2
  exit 1
fi
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
mkdir -p "$out"
echo "== building (release)" >&2
cargo build -q --release --locked -p voltile --bin voltile -p voltile-store --example remote_read
bin=$CARGO_TARGET_DIR/release/voltile
store=$out/store
name=blobs${dim}$dtype
gen=(-q generate blobs --dims "${dim}x${dim}x${dim}" --dtype "$dtype" --name "$name")
if ! "$bin" info "$name" --store "$store" > /dev/null 2>&1; then
  "$bin" "${gen[@]}" --store "$store"
fi
objects=$out/s3-objects
rm -rf "$objects"
mkdir -p "$objects/bench"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$s3s" --host 127.0.0.1 --port "$port" --access-key bench --secret-key bench-secret "$objects" > "$out/s3s.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
export AWS_ENDPOINT_URL=http://127.0.0.1:$port AWS_ALLOW_HTTP=true AWS_REGION=us-east-1 \
  AWS_ACCESS_KEY_ID=bench AWS_SECRET_ACCESS_KEY=bench-secret
for _ in $(seq 100); do
  curl -s -o /dev/null "http://127.0.0.1:$port/" && break
  sleep 0.1
done
t0=$(date +%s.%N)
"$bin" "${gen[@]}" --store s3://bench/data
t1=$(date +%s.%N)
report=$out/s3-store.md
{
  echo "# Region reads from S3 — $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo
  echo "- CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1) ($(nproc) threads); load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "- Server: s3s-fs $("$s3s" --version | cut -d' ' -f2) on loopback, a second process, objects on the local disk; client: \`Store::open_url(\"s3://bench/data\")\`"
  echo "- Generated and imported into S3 (upload included): $(awk -v a="$t0" -v b="$t1" 'BEGIN {printf "%.1f", b-a}') s"
  echo
  "$CARGO_TARGET_DIR/release/examples/remote_read" "$store" s3://bench/data "$name" "$reads" "$edge"
  # The catalog of a prefix holding many datasets: `voltile list` sends one LIST, then two
  # requests per dataset (a HEAD of its metadata, then the metadata), several in flight at once.
  for i in $(seq -w 1 "${CATALOG:-24}"); do
    "$bin" -q generate blobs --dims 8x8x8 --name "d$i" --store s3://bench/catalog > /dev/null
  done
  times=()
  for _ in 1 2 3 4 5; do
    a=$(date +%s.%N)
    "$bin" list --store s3://bench/catalog > /dev/null
    b=$(date +%s.%N)
    times+=("$(awk -v a="$a" -v b="$b" 'BEGIN {printf "%.0f", (b-a)*1000}')")
  done
  echo
  echo "- \`voltile list\` of ${CATALOG:-24} datasets (process start included), 5 runs: ${times[*]} ms; median $(printf '%s\n' "${times[@]}" | sort -n | sed -n 3p) ms"
} | tee "$report"
