#!/usr/bin/env bash
# A dataset larger than this machine's memory (issue 14), end to end:
#   1. `blobs` at EDGE³ u8 (default 3251³ = 32.0 GiB; this machine has 24 GiB) is made by the
#      serve bench's streamed import (generator → store, sharded, nothing held but slabs) once,
#      into $OUT/huge-store, and reused by later runs;
#   2. the page cache is dropped (where the kernel lets us), so the first reads are cold on disk;
#   3. the serve bench's roam section runs on it with the server's memory at BUDGET_MIB (default
#      2048: one pool lent between the chunk cache, render volumes and requests, each cache
#      keeping an eighth; `Limits::with_memory`): a 256³ lens at level 0 moved by
#      key presses, key → first / settled / refined frame, and the peak resident memory over
#      the roam (goals: refined ≤ 200 ms, peak ≤ budget + 256 MiB);
#   4. the level-0 2D histogram of the whole volume, streamed in z-slabs within a 1 GiB memory
#      limit (`voltile histogram --2d --level 0`), its time and peak RSS, against reading the
#      level-0 objects' bytes from disk with `cat` (cold) — the floor any reader of this store
#      pays. (There is no raw copy: it would need another 32 GiB of disk.)
#
#   bench/scale/larger-than-ram.sh
#   EDGE=2048 BUDGET_MIB=1024 bench/scale/larger-than-ram.sh     # 8 GiB, quicker
# Results: stdout and $OUT/larger-than-ram.md (default target/bench-scale).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
edge=${EDGE:-3251}
budget=${BUDGET_MIB:-2048}
out=${OUT:-$root/target/bench-scale}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
store=$out/huge-store
mkdir -p "$out" "$store"
report=$out/larger-than-ram.md
name=blobs$edge
echo "== building (release)" >&2
cargo build -q --release --locked -p voltile --bin voltile
bin=$CARGO_TARGET_DIR/release/voltile
drop_caches() {
  sync
  if echo 3 > /proc/sys/vm/drop_caches 2> /dev/null; then echo "page cache dropped"; else echo "page cache NOT dropped (not permitted): reads may be warm"; fi
}
{
  echo "# A dataset larger than memory — $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo
  echo "- CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1) ($(nproc) threads); memory: $(awk '/MemTotal/ {printf "%.1f GiB", $2/1048576}' /proc/meminfo); load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "- dataset: $name ($edge³ u8, $(awk -v e="$edge" 'BEGIN {printf "%.1f GiB", e*e*e/1073741824}')), server memory $budget MiB"
  echo
  echo '```'
  if ! "$bin" info "$name" --store "$store" > /dev/null 2>&1; then
    echo "generating $name into $store (streamed import)"
    /usr/bin/time -f "generation: %e s, peak RSS %M KiB" "$bin" -q generate blobs --dims "${edge}x${edge}x${edge}" --name "$name" --store "$store"
  fi
  "$bin" info "$name" --store "$store" | head -n 12
  drop_caches
  VOLTILE_BENCH_STORE=$store VOLTILE_BENCH_ROAM_SIZE=$edge VOLTILE_BENCH_ONLY=roam \
    VOLTILE_BENCH_BUDGET_MIB=$budget cargo bench -q --locked -p voltile-server --bench serve 2>&1 \
    | grep -v '^\s*$'
  drop_caches
  /usr/bin/time -f "level-0 2D histogram: %e s, peak RSS %M KiB" "$bin" -q histogram "$name" --2d --level 0 \
    --memory-limit 1073741824 --store "$store" -o "$out/$name-hist2d.json"
  drop_caches
  /usr/bin/time -f "cat of level 0's objects (cold): %e s" sh -c "find '$store/$name.ome.zarr/0' -type f -print0 | xargs -0 cat > /dev/null"
  echo "level 0 on disk: $(du -sb "$store/$name.ome.zarr/0" | cut -f1) bytes"
  echo '```'
  echo "- load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
} 2>&1 | tee "$report"
