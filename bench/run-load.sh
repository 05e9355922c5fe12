#!/usr/bin/env bash
# Load benchmark of `voltile serve` (bench/README.md, "Load"): builds in release, generates a
# store once (bench/out/load-store: a 256³ u8 dataset), starts a real `voltile serve` child on
# a free port and runs the load client (crates/server/examples/load.rs) against it:
#
#   bash bench/run-load.sh            # 100 clients for 60 s
#   SOAK=1 bash bench/run-load.sh     # 20 clients for 10 minutes (RSS growth after warm-up)
#
# CLIENTS, DURATION (seconds), WARMUP (seconds) and THINK_MS override the mode's defaults. The Markdown
# report (with the CPU, the date and the command) goes to stdout and to bench/load/RESULTS.md
# (the soak's to bench/load/SOAK.md); the server's log to bench/out/load-server.log.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

if [ "${SOAK:-0}" = 1 ]; then
  mode=soak clients=${CLIENTS:-20} seconds=${DURATION:-600} warmup=${WARMUP:-60}
  report=bench/load/SOAK.md
else
  mode=load clients=${CLIENTS:-100} seconds=${DURATION:-60} warmup=${WARMUP:-10}
  report=bench/load/RESULTS.md
fi
think=${THINK_MS:-100}

echo "== building (release): voltile and the load client" >&2
cargo build --release --workspace --bins --example load >&2
bin=target/release/voltile
client=target/release/examples/load

out=bench/out
store=$out/load-store
mkdir -p "$out" bench/load
if [ ! -d "$store/vol.ome.zarr" ]; then
  echo "== generating the store ($store)" >&2
  "$bin" generate blobs --dims 256x256x256 --dtype u8 -o "$out/vol.raw" -q
  "$bin" import "$out/vol.raw" --dims 256x256x256 --dtype u8 --name vol --store "$store" -q
  rm -f "$out/vol.raw"
fi

echo "== starting voltile serve" >&2
"$bin" serve --bind 127.0.0.1:0 --no-demo --store "$store" >"$out/load-serve.out" 2>"$out/load-server.log" &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT
addr=
for _ in $(seq 1 300); do
  addr=$(sed -n 's|^Open http://\([^/]*\)/.*|\1|p' "$out/load-serve.out" | head -n 1)
  [ -n "$addr" ] && break
  kill -0 "$server" 2>/dev/null || { cat "$out/load-server.log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$addr" ] || { echo "the server never said where it listens" >&2; exit 1; }
echo "== $mode: $clients clients for $seconds s against $addr (server pid $server)" >&2

tmp=$(mktemp)
load_before=$(cut -d' ' -f1-3 /proc/loadavg)
VOLTILE_LOAD_ADDR=$addr VOLTILE_LOAD_PID=$server VOLTILE_LOAD_DATASET=vol \
  VOLTILE_LOAD_CLIENTS=$clients VOLTILE_LOAD_SECONDS=$seconds VOLTILE_LOAD_WARMUP_SECONDS=$warmup \
  VOLTILE_LOAD_THINK_MS=$think VOLTILE_LOAD_OUT="$tmp" "$client"

load_after=$(cut -d' ' -f1-3 /proc/loadavg)
cpu=$(lscpu | sed -n 's/^Model name: *//p' | head -n 1)
cmd="bash bench/run-load.sh"
[ "$mode" = soak ] && cmd="SOAK=1 bash bench/run-load.sh"
{
  echo "# Load benchmark of voltile serve ($mode)"
  echo
  echo "- Command: \`$cmd\`${CLIENTS:+ (CLIENTS=$CLIENTS)}${THINK_MS:+ (THINK_MS=$THINK_MS)}"
  echo "- Date: $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo "- CPU: $cpu ($(nproc) cores), $(free -g | awk '/^Mem:/ {print $2}') GiB memory"
  echo "- Load average (1, 5, 15 min) before the run: $load_before; after: $load_after (the machine is shared)"
  echo "- Server: release build, \`voltile serve --no-demo\` with default limits, on a 256³ u8 dataset (\`voltile generate blobs\`)"
  echo "- Server errors and warnings logged: $(grep -c -i 'warn\|error' "$out/load-server.log" || true)"
  echo
  cat "$tmp"
} >"$report"
rm -f "$tmp"
echo "== written to $report" >&2
