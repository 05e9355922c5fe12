#!/usr/bin/env bash
# Fuzzes every file reader and wire decoder with libFuzzer: the cargo-fuzz targets in fuzz/
# (see docs/formats.md, "Fuzzing"). One fuzzer process at a time.
#
#   scripts/fuzz.sh [seconds-per-target] [target ...]   fuzz each target (default 60 s, all of them);
#                                                        new inputs are kept in fuzz/corpus-work/
#   scripts/fuzz.sh --smoke                              replay every seed corpus and fuzz each
#                                                        target a few seconds (the test command)
#   scripts/fuzz.sh --seeds                              regenerate fuzz/corpus/ with fuzz/seed
#   VOLTILE_FUZZ_RUNS=N scripts/fuzz.sh SECS ...         stop each target after N executions
#                                                        (or SECS, whichever comes first)
#
# The smoke run uses an unoptimised build (fuzz/target/<host>/debug), a real run an optimised one
# (…/release). Prints one line per target: executions, seconds, crashes. A crash, hang (-timeout), memory
# blow-up (-rss_limit_mb, or an allocation over the harness's 256 MiB limit) is saved under
# fuzz/artifacts/<target>/ and makes the script exit 1. Builds with the default toolchain
# (no sanitizer, so stable works); set VOLTILE_FUZZ_TOOLCHAIN=nightly to use another.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

all=(raw gzip rle nrrd nifti tiff segy dicom zarr_meta tf_json scene_events wall_toml frame_region)
mode=run
secs=60
case "${1:-}" in
  --smoke) mode=smoke; secs=${VOLTILE_FUZZ_SMOKE_SECONDS:-3}; shift ;;
  --seeds) mode=seeds; shift ;;
  -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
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

echo "== fuzzing ${#targets[@]} targets, ${secs} s each"
failed=()
total_execs=0
for t in "${targets[@]}"; do
  if [ ! -x "$bin/$t" ]; then
    echo "unknown target $t (targets: ${all[*]})" >&2
    exit 2
  fi
  work=$work_root/$t
  art=fuzz/artifacts/$t
  mkdir -p "$work" "$art"
  log=$(mktemp)
  start=$(date +%s)
  set +e
  "$bin/$t" "$work" "fuzz/corpus/$t" ${VOLTILE_FUZZ_RUNS:+-runs=$VOLTILE_FUZZ_RUNS} \
    -max_total_time="$secs" -timeout=20 -rss_limit_mb=2048 -max_len=16384 \
    -print_final_stats=1 -artifact_prefix="$art/" </dev/null >"$log" 2>&1 &
  pid=$!
  wait $pid
  rc=$?
  set -e
  rm -rf "/dev/shm/voltile-fuzz-$pid" "${TMPDIR:-/tmp}/voltile-fuzz-$pid"
  elapsed=$(( $(date +%s) - start ))
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  [ -n "$execs" ] || execs=$(grep -o '^#[0-9]*' "$log" | tail -n 1 | tr -d '#')
  [ -n "$execs" ] || execs=0
  total_execs=$((total_execs + execs))
  if [ $rc -eq 0 ]; then
    printf '%-13s %12s execs %6s s  crashes 0\n' "$t" "$execs" "$elapsed"
  else
    printf '%-13s %12s execs %6s s  CRASH (exit %s)\n' "$t" "$execs" "$elapsed" "$rc"
    grep -E 'ERROR|panicked|Test unit written|allocation of' "$log" | head -n 8 | sed 's/^/    /'
    cp "$log" "$art/last-run.log"
    failed+=("$t")
  fi
  rm -f "$log"
done
echo "== $total_execs executions in all; ${#failed[@]} of ${#targets[@]} targets crashed${failed:+: ${failed[*]}}"
[ ${#failed[@]} -eq 0 ]
