#!/usr/bin/env bash
# Playback and series import (issue 13): generates a wave series, imports it (timed against
# reading the same raw file: the store bench's baseline), starts a release `voltile serve` on
# it and plays it over the scene WebSocket as the viewer does
# (crates/server/examples/playback.rs): complete-frame steps/s at the context level and with a
# lens at level 0, the first frame after jumps to random steps, and the share of fixed-rate
# frames drawn without their lens.
#
#   bench/time/playback.sh                    # 256³ f32 × 169 steps (10.8 GB raw: needs ~25 GB of disk)
#   DIM=256 STEPS=32 bench/time/playback.sh   # what fits beside other work on a 2-core machine
#   DIM=128 STEPS=64 VIEW=1024x768 LENS=64 bench/time/playback.sh
#   BROWSER=1 …                               # then the viewer in headless Chromium too
# Results: the report on stdout and in $OUT/playback.md (default target/bench-time).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
dim=${DIM:-256}
steps=${STEPS:-169}
view=${VIEW:-1024x768}
lens=${LENS:-128}
out=${OUT:-$root/target/bench-time}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
mkdir -p "$out"
echo "== building (release)" >&2
cargo build -q --release --locked -p voltile --bin voltile -p voltile-server --example playback
bin=$CARGO_TARGET_DIR/release/voltile
client=$CARGO_TARGET_DIR/release/examples/playback
store=$out/store
name=wave${dim}x$steps
report=$out/playback.md
cpu=$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1)
{
  echo "# Playback and series import — $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo
  echo "- CPU: $cpu ($(nproc) threads); load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "- Series: wave ${dim}³ f32 × $steps steps (voltile generate), view $view, lens ${lens}³"
  echo
} > "$report"
if ! "$bin" info "$name" --store "$store" > /dev/null 2>&1; then
  raw=$out/$name.raw
  echo "== generating the series ($raw)" >&2
  "$bin" -q generate wave --dims "${dim}x${dim}x${dim}" --dtype f32 --steps "$steps" -o "$raw"
  bytes=$(stat -c %s "$raw")
  sync
  t0=$(date +%s.%N); cat "$raw" > /dev/null; t1=$(date +%s.%N)
  echo "== importing" >&2
  t2=$(date +%s.%N)
  "$bin" -q import "$raw" --name "$name" --store "$store"
  t3=$(date +%s.%N)
  python3 - "$bytes" "$t0" "$t1" "$t2" "$t3" >> "$report" <<'EOF'
import sys
b, t0, t1, t2, t3 = int(sys.argv[1]), *map(float, sys.argv[2:])
read, imp = t1 - t0, t3 - t2
print(f"Import of the series ({b / 1e9:.2f} GB raw): {imp:.1f} s, {b / imp / 1e6:.0f} MB/s; "
      f"reading the raw file (page cache warm after the write): {read:.2f} s, {b / read / 1e6:.0f} MB/s; "
      f"import / read = {imp / read:.1f}×.\n")
EOF
  rm -f "$raw" "$raw.json"
fi

echo "== starting voltile serve" >&2
"$bin" serve --bind 127.0.0.1:0 --no-demo --store "$store" > "$out/serve.out" 2> "$out/serve.log" &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT
addr=
for _ in $(seq 1 300); do
  addr=$(sed -n 's|^Open http://\([^/]*\)/.*|\1|p' "$out/serve.out" | head -n 1)
  [ -n "$addr" ] && break
  kill -0 "$server" 2>/dev/null || { cat "$out/serve.log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$addr" ] || { echo "the server never said where it listens" >&2; exit 1; }
echo "== playing ($addr)" >&2
VOLTILE_PLAY_ADDR=$addr VOLTILE_PLAY_DATASET=$name VOLTILE_PLAY_WIDTH=${view%x*} \
  VOLTILE_PLAY_HEIGHT=${view#*x} VOLTILE_PLAY_LENS=$lens "$client" >> "$report"
echo "- Load average after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$report"
if [ "${BROWSER:-0}" = 1 ]; then
  # The viewer itself in headless Chromium, on its own in-process server over the same store.
  kill "$server" 2>/dev/null || true
  wait "$server" 2>/dev/null || true
  echo "== playing in Chromium" >&2
  {
    echo
    echo "### In Chromium (crates/browser-tests/tests/playback_rate.rs)"
    echo
    VOLTILE_REQUIRE_BROWSER=1 VOLTILE_BENCH_STORE=$store VOLTILE_BENCH_DATASET=$name \
      VOLTILE_BENCH_VIEW=$view cargo test -q --release --locked -p voltile-browser-tests \
      --test playback_rate -- --ignored --nocapture 2>"$out/browser.log" | grep -E '^(\||playback in)'
    echo
    echo "- Load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
  } >> "$report"
fi
cat "$report"
