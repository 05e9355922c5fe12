#!/usr/bin/env bash
# Wall benchmark (issue 11, seed Figure 31), one command, release build with MPI:
#  1. frame rate per tile configuration: 1×1, 2×1, 2×2 and 4×2 tiles of 1600×1200, one rank
#     per tile (oversubscribed on a small machine), 256³ and 512³ u8 blobs, full quality, a
#     turntable of $FRAMES revisions (`voltile wall --turntable`); the median frame time from
#     the master's wall-timings.jsonl (each frame: broadcast → render → barrier → present);
#  2. sync overhead per frame, rendering excluded, at 2, 4 and 8 ranks
#     (crates/cluster/examples/wall_sync.rs: broadcast + swap barrier + present gather);
#  3. event → present over the slowest tile's frame time: a live wall (2×2) on a served scene,
#     $EVENTS orbit events POSTed one at a time, each once the last was presented.
# OUTPUT=window presents the tiles in windows on an Xvfb screen (one per run, started here)
# instead of writing PNG frames (the timings go to --timings); PARTS picks the parts.
# Results (JSON lines, the table) in $OUT (default target/bench-wall); the table on stdout.
#
#   bench/run-wall.sh
#   SIZES=256 FRAMES=4 bench/run-wall.sh
#   OUTPUT=window PARTS=event SIZES=256 bench/run-wall.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
sizes=${SIZES:-256 512}
frames=${FRAMES:-6}
events=${EVENTS:-20}
configs=${CONFIGS:-1x1 2x1 2x2 4x2}
output=${OUTPUT:-png}
parts=${PARTS:-frame sync event}
part() { case " $parts " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
out=${OUT:-$root/target/bench-wall}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
export OMPI_MCA_btl_vader_single_copy_mechanism=none
mkdir -p "$out"
echo "== building (release, --features voltile/mpi)" >&2
cargo build -q --release --workspace --locked --features voltile/mpi --bin voltile --example wall_sync
bin=$CARGO_TARGET_DIR/release/voltile
sync_bin=$CARGO_TARGET_DIR/release/examples/wall_sync
store=$out/store
results=$out/results.jsonl
: > "$results"

for n in $sizes; do
  if ! "$bin" info "b$n" --store "$store" > /dev/null 2>&1; then
    echo "== generating and importing blobs ${n}³ u8" >&2
    "$bin" -q generate blobs --dims "${n}x${n}x${n}" -o "$out/b$n.raw"
    "$bin" -q import "$out/b$n.raw" --dims "${n}x${n}x${n}" --dtype u8 --name "b$n" --store "$store"
    rm -f "$out/b$n.raw"
  fi
done

# A served scene per dataset, saved as a file (the viewer's default view of it).
"$bin" -q serve --bind 127.0.0.1:0 --no-demo --store "$store" > "$out/serve.out" 2> /dev/null &
server=$!
xvfb=
trap 'kill $server $xvfb 2> /dev/null || true' EXIT
if [ "$output" = window ]; then
  command -v Xvfb > /dev/null || { echo "OUTPUT=window needs Xvfb (apt-get install xvfb)" >&2; exit 1; }
  for d in $(seq 90 190); do [ -e /tmp/.X11-unix/X$d ] || [ -e /tmp/.X$d-lock ] || break; done
  Xvfb ":$d" -screen 0 1600x1200x24 -nolisten tcp > /dev/null 2>&1 &
  xvfb=$!
  export DISPLAY=":$d"
  for _ in $(seq 100); do [ -e "/tmp/.X11-unix/X$d" ] && break; sleep 0.1; done
fi
for _ in $(seq 600); do grep -q '^Open http' "$out/serve.out" && break; sleep 0.1; done
base=$(sed -n 's|^Open \(http://[^/]*\)/.*|\1|p' "$out/serve.out" | head -1)
post() { curl -sf -H 'content-type: application/json' -d "$2" "$base$1"; }
for n in $sizes; do
  id=$(post /api/scenes "{\"dataset\": \"b$n\", \"events\": [{\"type\": \"orbit\", \"dx_degrees\": 30, \"dy_degrees\": -20}]}" | jq -r .id)
  curl -sf "$base/api/scenes/$id" | jq '.state.quality.adaptive = false' > "$out/scene-b$n.json"
  echo "$id" > "$out/scene-b$n.id"
done

grid() { # columns rows
  printf '[grid]\ncolumns = %s\nrows = %s\ntile_width = 1600\ntile_height = 1200\nmullion_x = 48\nmullion_y = 48\n' "$1" "$2"
  if [ "$output" = window ]; then printf '[output]\nkind = "window"\nfullscreen = false\n'; fi
}
present_to() { # frames folder: the output's arguments
  mkdir -p "$1"
  if [ "$output" = window ]; then echo --timings "$1/wall-timings.jsonl"; else echo --frames "$1"; fi
}

part frame && echo "== frame rate per tile configuration ($frames frames each, $output)" >&2
part frame && for n in $sizes; do
  for c in $configs; do
    cols=${c%x*}; rows=${c#*x}; ranks=$((cols * rows))
    grid "$cols" "$rows" > "$out/wall-$c.toml"
    dir=$out/frames-$c-$n
    rm -rf "$dir"
    mpirun -np "$ranks" "$bin" -q wall "$out/wall-$c.toml" --scene-file "$out/scene-b$n.json" \
      --turntable "$frames" $(present_to "$dir") --store "$store" --rank-timeout 120
    # Frame 0 loads the volumes: the median is over the turntable's frames.
    jq -s --arg c "$c" --argjson n "$n" --argjson tiles "$ranks" '
      def median: sort | if length == 0 then null else .[(length - 1) / 2 | floor] end;
      [.[1:][] | .frame_ms] as $f
      | [.[1:][] | .slowest_frame_ms] as $r
      | {bench: "frame", config: $c, size: $n, tiles: $tiles, frames: ($f | length),
         frame_ms: ($f | median), render_ms: ($r | median),
         wall_fps: (1000 / ($f | median)), tile_fps: ($tiles * 1000 / ($f | median))}' \
      "$dir/wall-timings.jsonl" | tee -a "$results" >&2
    rm -rf "$dir"/tile-*
  done
done

part sync && echo "== sync overhead per frame, rendering excluded" >&2
part sync && for ranks in 2 4 8; do
  mpirun -np "$ranks" "$sync_bin" 500 4096 | jq -c '. + {bench: "sync"}' | tee -a "$results" >&2
done

if part event; then
echo "== event → present (2×2 live wall, $events events, $output)" >&2
n=${sizes%% *}
id=$(cat "$out/scene-b$n.id")
post "/api/scenes/$id/events" '{"type": "set-quality", "quality": {"adaptive": false, "target_ms": 60, "image_scale": 1, "samples_per_voxel": 1}}' > /dev/null || true
rev0=$(curl -sf "$base/api/scenes/$id" | jq .rev)
dir=$out/frames-live
rm -rf "$dir"
grid 2 2 > "$out/wall-live.toml"
mpirun -np 4 "$bin" -q wall "$out/wall-live.toml" --scene "$base/?scene=$id" $(present_to "$dir") \
  --store "$store" --exit-after-revision $((rev0 + events)) --rank-timeout 120 &
wall=$!
presented() { [ -s "$dir/wall-timings.jsonl" ] && wc -l < "$dir/wall-timings.jsonl" || echo 0; }
for _ in $(seq 1200); do [ "$(presented)" -ge 1 ] && break; sleep 0.1; done
for i in $(seq "$events"); do
  post "/api/scenes/$id/events" '{"type": "orbit", "dx_degrees": 3, "dy_degrees": 0}' > /dev/null
  # The next event once this one is presented (and the wall is quiet again).
  for _ in $(seq 1200); do [ "$(presented)" -ge $((i + 1)) ] && break; sleep 0.05; done
  sleep 0.2
done
wait $wall
jq -s --argjson n "$n" '
  def median: sort | if length == 0 then null else .[(length - 1) / 2 | floor] end;
  [.[1:][] | select(.event_to_present_ms != null)] as $e
  | {bench: "event", size: $n, tiles: 4, events: ($e | length),
     event_to_present_ms: ([$e[] | .event_to_present_ms] | median),
     slowest_frame_ms: ([$e[] | .slowest_frame_ms] | median),
     over_ms: ([$e[] | .event_to_present_ms - .slowest_frame_ms] | median),
     over_without_present_ms: ([$e[] | .event_to_present_ms - .slowest_frame_ms - (.ranks | map(.present_ms) | max)] | median)}' \
  "$dir/wall-timings.jsonl" | jq -c --arg o "$output" '. + {output: $o}' | tee -a "$results" >&2
fi

echo "CPU: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores"
jq -r 'select(.bench == "frame") | "frame  \(.config) \(.size)³: wall \(.wall_fps | .*100|round/100) fps, \(.tile_fps | .*100|round/100) tile-frames/s (frame \(.frame_ms | round) ms, slowest render \(.render_ms | round) ms)"' "$results"
jq -r 'select(.bench == "sync") | "sync   \(.ranks) ranks: median \(.median_ms) ms, p90 \(.p90_ms) ms"' "$results"
jq -r 'select(.bench == "event") | "event  2x2 \(.size)³: event → present \(.event_to_present_ms | round) ms, slowest tile frame \(.slowest_frame_ms | round) ms, over \(.over_ms | .*10|round/10) ms (\(.over_without_present_ms | .*10|round/10) ms without the slowest present; tiles to \(.output))"' "$results"
