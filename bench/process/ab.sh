#!/usr/bin/env bash
# Alternating A/B comparison of two builds of the processing benchmark's Voltile half
# (crates/process/benches/peers.rs): OLD and NEW run in turn, REPS times each, on the same
# generated volumes; prints each op's CPU seconds (all threads) per run, the medians and
# new / old. CPU time, not wall time, because the machine is shared.
# Usage: bench/process/ab.sh OLD_PEERS NEW_PEERS [REPS] [quick]
# Build each with `cargo bench -p voltile-process --bench peers --no-run --locked` and pass the
# executable it names (target/release/deps/peers-*), copied aside.
set -euo pipefail
old=$1
new=$2
reps=${3:-3}
mode=${4:-quick}
[ "$mode" = full ] && mode=""
data=${BENCH_DATA:-$(mktemp -d)}
out=$data/ab.jsonl
: >"$out"
echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq 1 "$reps"); do
  for which in old new; do
    bin=$old
    [ "$which" = new ] && bin=$new
    # shellcheck disable=SC2086
    "$bin" "$data" $mode 2>/dev/null >/dev/null
    sed "s/^{/{\"build\":\"$which\",\"rep\":$r,/" "$data/voltile.jsonl" >>"$out"
  done
done
echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$out" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
keys = list(dict.fromkeys((r["op"], r["size"]) for r in rows))
print("| op | size | old CPU s (runs) | median | new CPU s (runs) | median | new / old |")
print("|---|---|---|---|---|---|---|")
for op, size in keys:
    o = [r["cpu_s"] for r in rows if (r["op"], r["size"], r["build"]) == (op, size, "old")]
    n = [r["cpu_s"] for r in rows if (r["op"], r["size"], r["build"]) == (op, size, "new")]
    mo, mn = statistics.median(o), statistics.median(n)
    f = lambda v: ", ".join(f"{x:.4f}" for x in v)
    ratio = f"{mn / mo:.3f}" if mo > 0 else "–"
    print(f"| {op} | {size} | {f(o)} | {mo:.4f} | {f(n)} | {mn:.4f} | {ratio} |")
PY
echo "raw rows: $out"
