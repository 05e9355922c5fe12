#!/usr/bin/env bash
# Fuzzes every file reader and wire decoder with libFuzzer: the cargo-fuzz targets in fuzz/
# (see docs/formats.md, "Fuzzing").
#
#   scripts/fuzz.sh [seconds-per-target] [target ...]   fuzz each target (default 60 s, all of them);
#                                                        new inputs are kept in fuzz/corpus-work/
#   scripts/fuzz.sh --smoke                              replay every seed corpus and fuzz each
#                                                        target a few seconds (the test command)
#   scripts/fuzz.sh --seeds                              regenerate fuzz/corpus/ with fuzz/seed
#   VOLTILE_FUZZ_RUNS=N scripts/fuzz.sh SECS ...         stop each target after N executions
#                                                        (or SECS, whichever comes first)
#   VOLTILE_FUZZ_JOBS=2 scripts/fuzz.sh ...              run up to 2 targets at once (default 1)
#   VOLTILE_FUZZ_RESULTS=fuzz/RESULTS.md scripts/fuzz.sh ...
#                                                        also append each target's table row there
#
# The smoke run uses an unoptimised build (fuzz/target/<host>/debug), a real run an optimised one
# (…/release). Prints one Markdown table row per target (executions, seconds, executions/s,
# crashes, peak RSS, -max_len, start, load average, CPU) and the table at the end. A crash, hang
# (-timeout), memory blow-up (-rss_limit_mb, or an allocation over the harness's 256 MiB limit) is
# saved under fuzz/artifacts/<target>/ and makes the script exit 1. Builds with the default
# toolchain (no sanitizer, so stable works); set VOLTILE_FUZZ_TOOLCHAIN=nightly to use another.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

all=(raw gzip rle nrrd nifti tiff segy dicom dicom_zip zarr_meta tf_json scene_events wall_toml frame_region)
mode=run
secs=60
case "${1:-}" in
  --smoke) mode=smoke; secs=${VOLTILE_FUZZ_SMOKE_SECONDS:-3}; shift ;;
  --seeds) mode=seeds; shift ;;
  -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
  '') ;;
  *[!0-9]*) echo "usage: scripts/fuzz.sh [seconds-per-target] [target ...] | --smoke | --seeds" >&2; exit 2 ;;
  *) secs=$1; shift ;;
esac
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=("${all[@]}")

tc=()
[ -n "${VOLTILE_FUZZ_TOOLCHAIN:-}" ] && tc=("+$VOLTILE_FUZZ_TOOLCHAIN")

if [ "$mode" = seeds ]; then
  rm -rf fuzz/corpus
  cargo "${tc[@]}" run --locked --manifest-path fuzz/Cargo.toml -p voltile-fuzz-seed -- fuzz/corpus
  du -sh fuzz/corpus
  exit 0
fi

if ! cargo "${tc[@]}" fuzz --version >/dev/null 2>&1; then
  echo "== installing cargo-fuzz (cargo install --locked cargo-fuzz)"
  cargo install --locked cargo-fuzz
fi
# The smoke run builds unoptimised (it runs seconds; a release build of zarrs & co. takes
# minutes on 2 cores), a real run optimised. Both keep coverage and debug assertions.
if [ "$mode" = smoke ]; then
  build=(--dev) profile=debug
else
  build=() profile=release
fi
echo "== building the fuzz targets (cargo fuzz build -s none -a ${build[*]})"
cargo "${tc[@]}" fuzz build -s none -a "${build[@]}"
triple=$(rustc "${tc[@]}" -vV | sed -n 's/^host: //p')
bin=fuzz/target/$triple/$profile

if [ "$mode" = smoke ]; then
  work_root=$(mktemp -d)
  trap 'rm -rf "$work_root"' EXIT
else
  work_root=fuzz/corpus-work
fi

# -max_len per target: the longest input worth trying. 16 KiB for the file readers (a SEG-Y file
# needs its 3600-byte header and whole traces, a DICOM input is up to 8 files of a series, a
# headerless input of 16³ voxels of 4 bytes is 16 KiB); 4 KiB (libFuzzer's own default) for the
# text and wire decoders, whose messages are far shorter (the longest seed is 1.7 KB). libFuzzer
# grows inputs towards it slowly (-len_control), so most inputs stay much shorter.
max_len_of() {
  case $1 in
    tf_json|scene_events|wall_toml|frame_region) echo 4096 ;;
    *) echo 16384 ;;
  esac
}

cpu=$(sed -n 's/^model name[[:space:]]*: *//p' /proc/cpuinfo | head -n 1)
cpu="${cpu:-unknown CPU}, $(nproc) cores"
jobs_max=${VOLTILE_FUZZ_JOBS:-1}
rows=$(mktemp -d)
header='| target | executions | seconds | exec/s | crashes | peak RSS MB | max_len | started (UTC) | load avg 1/5/15 min at start | CPU |'
rule='|---|---:|---:|---:|---|---:|---:|---|---|---|'

# Fuzzes one target; writes its table row to $rows/<target>.row and, on a crash, the log lines
# to $rows/<target>.crash.
run_target() {
  local t=$1 work=$work_root/$1 art=fuzz/artifacts/$1 len log start started load pid rc elapsed
  len=$(max_len_of "$t")
  mkdir -p "$work" "$art"
  log=$(mktemp)
  start=$(date +%s)
  started=$(date -u '+%Y-%m-%d %H:%M')
  load=$(cut -d' ' -f1-3 /proc/loadavg)
  set +e
  "$bin/$t" "$work" "fuzz/corpus/$t" ${VOLTILE_FUZZ_RUNS:+-runs=$VOLTILE_FUZZ_RUNS} \
    -max_total_time="$secs" -timeout=20 -rss_limit_mb=2048 -max_len="$len" \
    -print_final_stats=1 -artifact_prefix="$art/" </dev/null >"$log" 2>&1 &
  pid=$!
  wait $pid
  rc=$?
  set -e
  rm -rf "/dev/shm/voltile-fuzz-$pid" "${TMPDIR:-/tmp}/voltile-fuzz-$pid"
  elapsed=$(( $(date +%s) - start ))
  local execs rate rss crashes
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  [ -n "$execs" ] || execs=$(grep -o '^#[0-9]*' "$log" | tail -n 1 | tr -d '#')
  [ -n "$execs" ] || execs=0
  rate=$(( execs / (elapsed > 0 ? elapsed : 1) ))
  rss=$(sed -n 's/^stat::peak_rss_mb: *//p' "$log" | tail -n 1)
  if [ $rc -eq 0 ]; then
    crashes=0
  else
    crashes="1 (exit $rc)"
    grep -E 'ERROR|panicked|Test unit written|allocation of' "$log" | head -n 8 | sed 's/^/    /' \
      >"$rows/$t.crash"
    cp "$log" "$art/last-run.log"
  fi
  printf '| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |\n' "$t" "$execs" "$elapsed" "$rate" \
    "$crashes" "${rss:--}" "$len" "$started" "$load" "$cpu" >"$rows/$t.row"
  rm -f "$log"
}

echo "== fuzzing ${#targets[@]} targets, ${secs} s each, ${jobs_max} at a time"
for t in "${targets[@]}"; do
  if [ ! -x "$bin/$t" ]; then
    echo "unknown target $t (targets: ${all[*]})" >&2
    exit 2
  fi
done
[ "$mode" = smoke ] && export VOLTILE_FUZZ_CHECK_SCRATCH=1
report_row() {
  cat "$rows/$1.row"
  [ ! -f "$rows/$1.crash" ] || cat "$rows/$1.crash"
  if [ -n "${VOLTILE_FUZZ_RESULTS:-}" ]; then
    # The table header once (the file may start with notes of its own).
    grep -qxF "$header" "$VOLTILE_FUZZ_RESULTS" 2>/dev/null ||
      printf '\n%s\n%s\n' "$header" "$rule" >>"$VOLTILE_FUZZ_RESULTS"
    cat "$rows/$1.row" >>"$VOLTILE_FUZZ_RESULTS"
  fi
}
echo "$header"
echo "$rule"
running=()
for t in "${targets[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$jobs_max" ]; do wait -n || true; done
  run_target "$t" &
  running+=("$t")
  # Print each finished target's row as soon as it (and all before it) finished.
  while [ ${#running[@]} -gt 0 ] && [ -f "$rows/${running[0]}.row" ]; do
    report_row "${running[0]}"
    running=("${running[@]:1}")
  done
done
wait
for t in "${running[@]}"; do report_row "$t"; done

failed=()
total_execs=0
for t in "${targets[@]}"; do
  total_execs=$(( total_execs + $(cut -d'|' -f3 "$rows/$t.row") ))
  [ ! -f "$rows/$t.crash" ] || failed+=("$t")
done
rm -rf "$rows"
echo "== $total_execs executions in all; ${#failed[@]} of ${#targets[@]} targets crashed${failed:+: ${failed[*]}}"
[ ${#failed[@]} -eq 0 ]
