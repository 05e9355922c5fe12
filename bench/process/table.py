"""Joins voltile.jsonl and peers.jsonl (same data dir) into one table: op, size, Voltile median,
peer median, speed-up (peer time / Voltile time; > 1 means Voltile is faster), for wall time and
for process CPU time (all threads), plus the issue's goal per row. Prints Markdown.

usage: table.py <data dir>
"""
import json
import os
import sys

GOALS = {
    # op: (peer implementation the goal is measured against, goal on speed-up, text)
    "hist2d-fused": ("vtkImageGradientMagnitude + np.bincount", 10.0, "≥10×"),
    "gradient-magnitude": ("vtkImageGradientMagnitude", 1.5, "≥1.5×"),
    "isosurface": ("vtkFlyingEdges3D", 1.0, "≥1× (tris ±5%)"),
    "crop": ("memcpy (same bytes)", 0.7, "≥0.7× memcpy"),
    "crop-into": ("memcpy (same bytes)", 0.7, "≥0.7× memcpy"),
    "resample-trilinear": ("vtkImageReslice linear", 1.0, "≥1×"),
    "stats-minmaxmeanstd": ("numpy min+max+mean+std", 3.0, "≥3×"),
}


def load(path):
    with open(path) as f:
        return [json.loads(l) for l in f if l.strip()]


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
    rows = []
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
        if goal and goal[0] == p["impl"]:
            gtext = goal[2]
            met = "yes" if sw >= goal[1] else f"no ({sw / goal[1]:.2f} of goal)"
        extra = ""
        if "triangles" in p and "triangles" in m:
            diff = (m["triangles"] - p["triangles"]) / p["triangles"] * 100
            extra = f" ({m['triangles']:,} vs {p['triangles']:,} tris, {diff:+.1f}%)"
        print(f"| {p['op']} | {p['size']} | {fmt(m['median_s'])} | {p['impl']}{extra} | {fmt(p['median_s'])} "
              f"| {sw:.2f}× | {sc} | {gtext} | {met} |")
    # Voltile-only rows.
    for (op, size), m in mine.items():
        if not any(p["op"] == op and p["size"] == size for p in peers):
            print(f"| {op} | {size} | {fmt(m['median_s'])} | – | – | – | – | | |")


if __name__ == "__main__":
    main()
