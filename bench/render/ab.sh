#!/usr/bin/env bash
# Alternating A/B comparison of two builds of the renderer's CPU-time profiler
# (crates/render/examples/prof.rs): for each scene, OLD and NEW run in turn, REPS times each,
# one rayon thread, 256³ u8 blobs volume, 1024×768, 8 frames; prints each run's CPU ms per frame
# (process user + system time, meaningful on a loaded machine), the medians and the ratio of
# the minima (the least disturbed runs: on a machine whose neighbours move a run by ±30 %, use
# 10 reps and read that column), and checks that both builds draw byte-identical last frames.
# Usage: bench/render/ab.sh OLD_PROF NEW_PROF [REPS] [SIZE]
# AB_ONLY=unshaded,AVX2-MIP limits the run to those scenes (AVX2-* force the AVX2 build on a CPU
# with AVX-512).
# Build each with `cargo build --release -p voltile-render --example prof --locked` and pass
# target/release/examples/prof (copied aside, since both builds write the same path).
set -euo pipefail
old=$1
new=$2
reps=${3:-3}
size=${4:-256}
# name | environment | extra arguments
scenes=(
  "unshaded||"
  "shaded||shaded"
  "MIP=1|MIP=1|"
  "TF_2D=1|TF_2D=1|"
  "LENS=1|LENS=1|"
  "AVX2-unshaded|VOLTILE_NO_AVX512=1|"
  "AVX2-MIP|VOLTILE_NO_AVX512=1 MIP=1|"
  "VOLTILE_NO_AVX2=1|VOLTILE_NO_AVX2=1|"
  "interactive||x 0.5 0.35"
  "ZOOM=out|ZOOM=out|"
  "ZOOM=in|ZOOM=in|"
  "shaded-ZOOM=out|ZOOM=out|shaded"
)
out=$(mktemp)
echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
for s in "${scenes[@]}"; do
  IFS='|' read -r name envs args <<<"$s"
  if [ -n "${AB_ONLY:-}" ] && ! grep -qw -- "$name" <<<"${AB_ONLY//,/ }"; then continue; fi
  for r in $(seq 1 "$reps"); do
    for which in old new; do
      bin=$old
      [ "$which" = new ] && bin=$new
      # shellcheck disable=SC2086
      line=$(env RAYON_NUM_THREADS=1 PROF_SAVE="$out.$which" $envs "$bin" "$size" 8 $args)
      ms=$(sed -n 's/.*cpu \([0-9.]*\) ms\/frame.*/\1/p' <<<"$line")
      samples=$(sed -n 's/.* \([0-9]*\) samples.*/\1/p' <<<"$line")
      echo "$name $which $r $ms $samples" | tee -a "$out"
    done
    cmp -s "$out.old" "$out.new" || echo "$name: the last frames of the two builds DIFFER"
  done
done
echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$out" "$size" <<'PY'
import sys, statistics
rows = [l.split() for l in open(sys.argv[1])]
names = list(dict.fromkeys(r[0] for r in rows))
print(f"| scene ({sys.argv[2]}³ u8, 1 thread) | old CPU ms/frame (runs) | median | new CPU ms/frame (runs) | median | new / old | new / old by minimum | samples equal |")
print("|---|---|---|---|---|---|---|---|")
for n in names:
    o = [float(r[3]) for r in rows if r[0] == n and r[1] == "old"]
    w = [float(r[3]) for r in rows if r[0] == n and r[1] == "new"]
    so = {r[4] for r in rows if r[0] == n and r[1] == "old"}
    sw = {r[4] for r in rows if r[0] == n and r[1] == "new"}
    mo, mw = statistics.median(o), statistics.median(w)
    print(f"| {n} | {', '.join(map(str, o))} | {mo:.1f} | {', '.join(map(str, w))} | {mw:.1f} | {mw / mo:.3f} | {min(w) / min(o):.3f} | {'yes' if so == sw else 'no'} |")
PY
rm -f "$out" "$out.old" "$out.new"
