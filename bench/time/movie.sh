#!/usr/bin/env bash
# Movie throughput (issue 13): `voltile movie` at full quality in frames per minute, next to
# `voltile render --turntable` drawing the same frames — same dataset (blobs, generated), same
# size, same count, the same camera path (an orbit at 20° elevation, 2.2 extents away: the
# turntable's frame i at azimuth 360·i/N; the movie's keyframes every 90° over 4 s at N/4 fps,
# whose slerp passes through exactly those azimuths). Both write PNGs (the movie's MP4
# encoding is timed apart). Each tool runs $REPS times, alternating; medians of the whole
# process's wall time, and the movie path's overhead (goal: at most 5 %).
#
#   bench/time/movie.sh                      # 256³ u8, 1920x1080, 24 frames, 3 runs each
#   FRAMES=8 REPS=3 bench/time/movie.sh      # a few minutes on 2 cores
#   DIM=128 SIZE=1280x720 bench/time/movie.sh
# Results: the table on stdout and in $OUT/table.md (default target/bench-movie).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
dim=${DIM:-256}
size=${SIZE:-1920x1080}
frames=${FRAMES:-24}
reps=${REPS:-3}
out=${OUT:-$root/target/bench-movie}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
mkdir -p "$out"
echo "== building (release)" >&2
cargo build -q --release --locked -p voltile --bin voltile
bin=$CARGO_TARGET_DIR/release/voltile
store=$out/store
name=b$dim
if ! "$bin" info "$name" --store "$store" > /dev/null 2>&1; then
  echo "== generating and importing blobs ${dim}³ u8" >&2
  "$bin" -q generate blobs --dims "${dim}x${dim}x${dim}" -o "$out/$name.raw"
  "$bin" -q import "$out/$name.raw" --dims "${dim}x${dim}x${dim}" --dtype u8 --name "$name" --store "$store"
  rm -f "$out/$name.raw"
fi

keys=$out/keys.toml
{
  echo "dataset = \"$name\""
  for i in 0 1 2 3 4; do
    printf '[[key]]\ntime = %s\norbit = { azimuth_degrees = %s, elevation_degrees = 20, distance = 2.2 }\n' "$i" $((90 * i))
  done
} > "$keys"
fps=$(awk -v n="$frames" 'BEGIN { printf "%.6g", n / 4 }')

cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
threads=$(nproc)
load_before=$(cut -d' ' -f1-3 /proc/loadavg)
echo "== $cpu, $threads threads, load average $load_before" >&2
echo "== $frames frames of $size, blobs ${dim}³ u8, $reps runs each" >&2

now() { date +%s.%N; }
render_s=()
movie_s=()
for r in $(seq "$reps"); do
  rm -rf "$out/turntable" "$out/movie"
  t0=$(now)
  "$bin" -q render "$name" --camera az=0,el=20,dist=2.2 --turntable "$frames" --size "$size" \
    -o "$out/turntable" --store "$store"
  t1=$(now)
  "$bin" -q movie "$keys" -o "$out/movie/" --size "$size" --fps "$fps" --store "$store"
  t2=$(now)
  render_s+=("$(echo "$t1 - $t0" | bc -l)")
  movie_s+=("$(echo "$t2 - $t1" | bc -l)")
  echo "run $r: render --turntable ${render_s[-1]} s, movie ${movie_s[-1]} s" >&2
done
load_after=$(cut -d' ' -f1-3 /proc/loadavg)

# The same frames? (byte-identical PNGs, else the mean absolute difference is small)
same=0
for i in $(seq 0 $((frames - 1))); do
  a=$(printf '%s/turntable/frame_%04d.png' "$out" "$i")
  b=$(printf '%s/movie/frame_%05d.png' "$out" "$i")
  cmp -s "$a" "$b" && same=$((same + 1))
done

# The MP4 of the movie's frames, timed apart (ffmpeg, when installed).
encode="(ffmpeg not installed)"
if command -v ffmpeg > /dev/null; then
  rm -rf "$out/m.mp4" "$out/m.frames" "$out/m.mp4.keys.toml"
  mkdir -p "$out/m.frames"
  cp "$out"/movie/frame_*.png "$out/m.frames/"
  cp "$out/movie/keys.toml" "$out/m.mp4.keys.toml"
  t0=$(now)
  "$bin" -q movie "$keys" -o "$out/m.mp4" --size "$size" --fps "$fps" --store "$store" --resume
  t1=$(now)
  encode="$(echo "$t1 - $t0" | bc -l | xargs printf '%.2f') s for $frames frames (render skipped: all kept)"
fi

median() { printf '%s\n' "$@" | sort -g | awk '{ a[NR] = $1 } END { print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2 }'; }
mr=$(median "${render_s[@]}")
mm=$(median "${movie_s[@]}")
table=$(awk -v n="$frames" -v r="$mr" -v m="$mm" -v size="$size" -v dim="$dim" 'BEGIN {
  printf "| path | median wall time | frames per minute |\n|---|---|---|\n"
  printf "| `voltile render --turntable %d` | %.2f s | %.1f |\n", n, r, n / r * 60
  printf "| `voltile movie` (%d frames, PNG) | %.2f s | %.1f |\n", n, m, n / m * 60
  printf "\nmovie / turntable wall time: %.3f (overhead %+.1f %%; goal ≤ 5 %%), %s, blobs %d³ u8\n", m / r, (m / r - 1) * 100, size, dim
}')
{
  echo "CPU: $cpu, $threads threads; load average before $load_before, after $load_after"
  echo
  echo "$table"
  echo "byte-identical frames: $same of $frames; MP4 encoding: $encode"
} | tee "$out/table.md"
