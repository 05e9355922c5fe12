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
    c = lambda x: "—" if x is None else f"{x:.0f}"  # noqa: E731
    print("| volume | mode | Voltile fps | VTK fixed-point fps | fps ratio | Voltile CPU ms/frame | VTK fixed CPU ms/frame | CPU ratio | VTK GPU (Mesa) fps | fps ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in sorted(vo):
        a, b = vo[n], vt.get(n, {})
        cr = lambda x, y: "—" if (x is None or not y) else f"{y / x:.2f}×"  # noqa: E731
        print(f"| {n}³ u8 | full quality, unshaded | {f(a['fps_full'])} | {f(b.get('vtk_fixed_fps'))} | {r(a['fps_full'], b.get('vtk_fixed_fps'))} | {c(a.get('cpu_ms_full'))} | {c(b.get('vtk_fixed_cpu_ms'))} | {cr(a.get('cpu_ms_full'), b.get('vtk_fixed_cpu_ms'))} | {f(b.get('vtk_gpu_fps'))} | {r(a['fps_full'], b.get('vtk_gpu_fps'))} |")
        print(f"| {n}³ u8 | full quality, shaded | {f(a['fps_shaded'])} | {f(b.get('vtk_fixed_shaded_fps'))} | {r(a['fps_shaded'], b.get('vtk_fixed_shaded_fps'))} | {c(a.get('cpu_ms_shaded'))} | {c(b.get('vtk_fixed_shaded_cpu_ms'))} | {cr(a.get('cpu_ms_shaded'), b.get('vtk_fixed_shaded_cpu_ms'))} | | |")
        q = a.get("interactive_quality", {})
        print(f"| {n}³ u8 | interactive (scale {q.get('image_scale', 0):.2f}, {q.get('samples_per_voxel', 0):.2f} spv) | {f(a['fps_interactive'])} | | | {c(a.get('cpu_ms_interactive'))} | | | | |")
    # Image agreement between Voltile and VTK (same data, TF, camera).
    try:
        import numpy as np
        from skimage import io

        print()
        print("| volume | Voltile vs VTK fixed-point, mean abs diff (0-255) | PSNR |")
        print("|---|---|---|")
        for n in sorted(vo):
            pa, pb = os.path.join(out, f"voltile_full_{n}.png"), os.path.join(out, f"vtk_fixed_{n}.png")
            if os.path.exists(pa) and os.path.exists(pb):
                x = io.imread(pa)[..., :3].astype(float)
                y = io.imread(pb)[..., :3].astype(float)
                mse = ((x - y) ** 2).mean()
                print(f"| {n}³ u8 | {np.abs(x - y).mean():.2f} | {10 * np.log10(255**2 / mse):.1f} dB |")
    except ImportError:
        pass
    print()
    print("PSNR against a reference rendered at 8 samples per voxel (whole frame / volume footprint only):")
    print()
    print("| volume | full quality | shaded | interactive | renderer bytes / volume bytes | peak working set / volume bytes |")
    print("|---|---|---|---|---|---|")
    for n in sorted(vo):
        a = vo[n]
        g = lambda k: f"{a[k]:.1f}" if k in a else "—"  # noqa: E731
        print(
            f"| {n}³ u8 | {g('psnr_full_vs_ref8')} / {g('psnr_fg_full_vs_ref8')} dB | {g('psnr_shaded_vs_ref8')} / {g('psnr_fg_shaded_vs_ref8')} dB"
            f" | {g('psnr_interactive_vs_ref8')} / {g('psnr_fg_interactive_vs_ref8')} dB | {a['working_set_ratio']:.3f} | {a['peak_working_set_ratio']:.3f} |"
        )


if __name__ == "__main__":
    main()
