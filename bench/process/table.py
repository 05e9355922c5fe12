"""Joins voltile.jsonl and peers.jsonl (same data dir) into one table: op, size, Voltile median,
peer median, speed-up (peer time / Voltile time; > 1 means Voltile is faster), for wall time and
for process CPU time (all threads), plus the issue's goal per row. Prints Markdown, under a header
naming the CPU, the ISA path, the thread counts and the load average before and after.

usage: table.py <data dir>
"""
import json
import os
import sys

GOALS = {
    # op: (peer implementation the goal is measured against, goal on speed-up, text)
    "hist2d-fused": ("vtkImageGradientMagnitude + np.bincount", 10.0, "≥10×"),
    "gradient-magnitude": ("vtkImageGradientMagnitude", 1.5, "≥1.5×"),
    "isosurface": ("vtkFlyingEdges3D", 1.5, "≥1.5× (tris ±0.1%)"),
    "crop": ("memcpy (same bytes)", 0.7, "≥0.7× memcpy"),
    "crop-into": ("memcpy (same bytes)", 0.7, "≥0.7× memcpy"),
    "resample-trilinear": ("vtkImageReslice linear", 1.0, "≥1×"),
    "stats-minmaxmeanstd": ("numpy min+max+mean+std", 3.0, "≥3×"),
}


def load(path):
    with open(path) as f:
        return [json.loads(l) for l in f if l.strip()]


# Triangle counts must agree within this many percent for an isosurface goal to be met.
TRIS_PERCENT = 0.1


def machine(d):
    """The header: what the run ran on (written by the Rust half and by peers.py)."""
    def read(name):
        try:
            with open(os.path.join(d, name)) as f:
                return json.load(f)
        except (OSError, ValueError):
            return {}
    m, p = read("machine.json"), read("peers-machine.json")
    with open("/proc/loadavg") as f:
        now = " ".join(f.read().split()[:3])
    print(f"CPU: {m.get('cpu', '?')} ({m.get('vendor', '?')}); ISA path chosen by voltile_core::cpu: "
          f"{m.get('isa', '?')}; threads: Voltile {m.get('threads', '?')} (rayon), VTK {p.get('threads', '?')} "
          f"(VTK {p.get('vtk', '?')}, numpy {p.get('numpy', '?')})  ")
    print(f"Load average (1, 5, 15 min): before {m.get('load_before', '?')}, after Voltile "
          f"{m.get('load_after', '?')}, after the peers {p.get('load_after', '?')}, at the table {now}")
    print()


def fmt(s):
    return f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.2f} s"


def main():
    d = sys.argv[1]
    mine = {(r["op"], r["size"]): r for r in load(os.path.join(d, "voltile.jsonl"))}
    peers = load(os.path.join(d, "peers.jsonl"))
    # memcpy is measured on the Rust side; present it as the peer of its crop (fresh result:
    # "crop" vs "crop-memcpy"; reused buffer: "crop-into" vs "crop-into-memcpy").
    for (op, size), r in list(mine.items()):
        if op.endswith("-memcpy"):
            peers.append({**r, "op": op[: -len("-memcpy")], "impl": "memcpy (same bytes)"})
            del mine[(op, size)]
    machine(d)
    print("| op | size | Voltile (wall) | peer | peer (wall) | speed-up wall | speed-up CPU | goal | met |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p in peers:
        m = mine.get((p["op"], p["size"]))
        if not m:
            continue
        sw = p["median_s"] / m["median_s"] if m["median_s"] > 0 else float("nan")
        mc, pc = m.get("cpu_s", 0), p.get("cpu_s", 0)
        sc = f"{pc / mc:.2f}×" if mc > 0 and pc > 0 else "–"
        goal = GOALS.get(p["op"])
        gtext, met = "", ""
        extra = ""
        tris_ok = True
        if "triangles" in p and "triangles" in m:
            diff = (m["triangles"] - p["triangles"]) / p["triangles"] * 100
            extra = f" ({m['triangles']:,} vs {p['triangles']:,} tris, {diff:+.4f}%)"
            tris_ok = abs(diff) <= TRIS_PERCENT
        if goal and goal[0] == p["impl"]:
            gtext = goal[2]
            met = "yes" if sw >= goal[1] else f"no ({sw / goal[1]:.2f} of goal)"
            if not tris_ok:
                met = f"no (triangle counts differ by more than {TRIS_PERCENT}%)"
        print(f"| {p['op']} | {p['size']} | {fmt(m['median_s'])} | {p['impl']}{extra} | {fmt(p['median_s'])} "
              f"| {sw:.2f}× | {sc} | {gtext} | {met} |")
    # Voltile-only rows.
    for (op, size), m in mine.items():
        if not any(p["op"] == op and p["size"] == size for p in peers):
            print(f"| {op} | {size} | {fmt(m['median_s'])} | – | – | – | – | | |")


if __name__ == "__main__":
    main()
