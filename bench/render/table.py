"""Joins the Voltile and VTK JSON lines of bench/run-render.sh into a Markdown table with ratios."""

import json
import os
import sys


def load(path):
    rows = {}
    if os.path.exists(path):
        for line in open(path):
            line = line.strip()
            if line.startswith("{"):
                r = json.loads(line)
                rows[r["size"]] = r
    return rows


def main():
    out = sys.argv[1]
    vo = load(os.path.join(out, "voltile.jsonl"))
    vt = load(os.path.join(out, "vtk.jsonl"))
    f = lambda x: "—" if x is None else f"{x:.2f}"  # noqa: E731
    r = lambda a, b: "—" if (a is None or not b) else f"{a / b:.2f}×"  # noqa: E731
    print("| volume | mode | Voltile fps | VTK fixed-point fps | ratio | VTK GPU (Mesa) fps | ratio |")
    print("|---|---|---|---|---|---|---|")
    for n in sorted(vo):
        a, b = vo[n], vt.get(n, {})
        print(f"| {n}³ u8 | full quality, unshaded | {f(a['fps_full'])} | {f(b.get('vtk_fixed_fps'))} | {r(a['fps_full'], b.get('vtk_fixed_fps'))} | {f(b.get('vtk_gpu_fps'))} | {r(a['fps_full'], b.get('vtk_gpu_fps'))} |")
        print(f"| {n}³ u8 | full quality, shaded | {f(a['fps_shaded'])} | {f(b.get('vtk_fixed_shaded_fps'))} | {r(a['fps_shaded'], b.get('vtk_fixed_shaded_fps'))} | | |")
        print(f"| {n}³ u8 | interactive (scale 0.5, 0.5 spv) | {f(a['fps_interactive'])} | | | | |")
    print()
    print("| volume | PSNR full vs 8 spv | PSNR shaded vs 8 spv | PSNR interactive vs 8 spv | renderer bytes / volume bytes | peak working set / volume bytes |")
    print("|---|---|---|---|---|---|")
    for n in sorted(vo):
        a = vo[n]
        print(f"| {n}³ u8 | {a['psnr_full_vs_ref8']:.1f} dB | {a['psnr_shaded_vs_ref8']:.1f} dB | {a['psnr_interactive_vs_ref8']:.1f} dB | {a['working_set_ratio']:.3f} | {a['peak_working_set_ratio']:.3f} |")


if __name__ == "__main__":
    main()
