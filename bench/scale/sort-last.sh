#!/usr/bin/env bash
# Sort-last benchmark (issue 14, deliverable 5), one command, release build with MPI:
# `mpirun -np N voltile render --distributed` at N = 1, 2, 4, 8 ranks (oversubscribed on a
# small machine) on a blobs volume, a turntable of $FRAMES frames of $IMAGE pixels, and in the
# same run the single-process `voltile render --no-early-termination` (the image sort-last
# equals) and `voltile render` (early termination on) of the same frames as the baseline.
# Medians over the frames of: the slowest rank's render time, the compositing time at rank 0
# (radix-k rounds + every rank finishing its piece + the gather of RGBA8 at rank 0, after the
# ranks met), and the single-process render time; radix-k in groups of 2 (binary swap) and of
# 8 (IceT's default: direct send up to 8 ranks) in the same run ($RADIXES). The CPU and the load average are printed
# with the table; the raw lines are kept in $OUT.
#
#   bench/scale/sort-last.sh
#   SIZE=128 FRAMES=3 RANKS="2 4" RADIXES=8 bench/scale/sort-last.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
n=${SIZE:-256}
frames=${FRAMES:-7}
ranks=${RANKS:-1 2 4 8}
image=${IMAGE:-1024x768}
camera=${CAMERA:-az=35,el=25,dist=1.6}
radixes=${RADIXES:-2 8}
out=${OUT:-$root/target/bench-sort-last}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
load_before=$(cut -d' ' -f1-3 /proc/loadavg)
mkdir -p "$out"
echo "== building (release, --features voltile/mpi)" >&2
cargo build -q --release -p voltile --locked --features voltile/mpi
bin=$CARGO_TARGET_DIR/release/voltile
store=$out/store
if ! "$bin" info "b$n" --store "$store" > /dev/null 2>&1; then
  echo "== generating and importing blobs ${n}³ u8" >&2
  "$bin" -q generate blobs --dims "${n}x${n}x${n}" -o "$out/b$n.raw"
  "$bin" -q import "$out/b$n.raw" --dims "${n}x${n}x${n}" --dtype u8 --name "b$n" --store "$store"
  rm -f "$out/b$n.raw"
fi
# Shared-memory MPI moves a large message in one copy by cross-memory attach (CMA) where the
# machine allows it (containers often do not: then copy-in / copy-out, `none`), and the ranks
# are not bound to cores (mpirun binds up to 2 ranks to one core each by default).
mech=${SINGLE_COPY:-cma}
export OMPI_MCA_btl_vader_single_copy_mechanism=$mech
if ! mpirun --bind-to none -np 2 "$bin" -q render "b$n" --store "$store" --size 16x12 --level 0 \
  --distributed -o "$out/probe.png" > /dev/null 2>&1; then
  mech=none
  export OMPI_MCA_btl_vader_single_copy_mechanism=none
fi
common=(render "b$n" --store "$store" --size "$image" --camera "$camera" --turntable "$frames" --level 0)

median() { sort -g | awk '{v[NR] = $1} END {if (NR == 0) print "nan"; else if (NR % 2) print v[(NR + 1) / 2]; else print (v[NR / 2] + v[NR / 2 + 1]) / 2}'; }

echo "== single process (--no-early-termination, then early termination on)" >&2
"$bin" "${common[@]}" --no-early-termination -o "$out/single" 2> "$out/single.log"
"$bin" "${common[@]}" -o "$out/single-et" 2> "$out/single-et.log"
# "<path> (N ms)" per frame.
single=$(sed -n 's/.*frame_[0-9]*\.png (\([0-9.]*\) ms)$/\1/p' "$out/single.log" | median)
single_et=$(sed -n 's/.*frame_[0-9]*\.png (\([0-9.]*\) ms)$/\1/p' "$out/single-et.log" | median)

rows=()
for radix in $radixes; do
  for np in $ranks; do
    echo "== sort-last, $np rank(s), radix $radix" >&2
    log=$out/sort-last-$np-k$radix.log
    mpirun --bind-to none -np "$np" "$bin" "${common[@]}" --distributed --radix "$radix" \
      -o "$out/sort-last-$np" 2> "$log"
    render=$(sed -n 's/.*, render \([0-9.]*\) ms (slowest.*/\1/p' "$log" | median)
    composite=$(sed -n 's/.*, composite \([0-9.]*\) ms .*/\1/p' "$log" | median)
    held=$(sed -n 's/.*at most \([0-9]*\) bytes of volume.*/\1/p' "$log" | head -1)
    rows+=("$np $radix $render $composite $held")
  done
done

echo
echo "CPU: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores; load average before: $load_before"
echo "blobs ${n}³ u8, level 0, $image, camera $camera, median of $frames turntable frames; MPI single copy: $mech"
echo "single process: render $single ms without early termination ($single_et ms with it)"
echo
printf '| ranks | radix-k groups | render, slowest rank (ms) | composite (ms) | render + composite (ms) | × single-process render | volume per rank (MiB) |\n'
printf '|---|---|---|---|---|---|---|\n'
for row in "${rows[@]}"; do
  read -r np radix render composite held <<< "$row"
  awk -v np="$np" -v k="$radix" -v r="$render" -v c="$composite" -v s="$single" -v h="$held" 'BEGIN {
    printf "| %d | %d | %.1f | %.2f | %.1f | %.2f | %.1f |\n", np, k, r, c, r + c, (r + c) / s, h / 1048576 }'
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
