"""Joins the Voltile and VTK JSON lines of bench/run-render.sh into Markdown tables with ratios,
under a header that says what the run ran on (machine.json from the Rust half, peers-machine.json
from peers.py). Goals are those of issue 16: full quality >= 5x VTK's fixed-point mapper (fps),
zoomed-in full quality <= 150 ms per frame, interactive quality >= 60 fps at 512^3."""

import json
import os
import sys

GOAL_RATIO = 5.0
GOAL_ZOOM_MS = 150.0
GOAL_INTERACTIVE_FPS = 60.0


def load(path):
    rows = {}
    if os.path.exists(path):
        for line in open(path):
            line = line.strip()
            if line.startswith("{"):
                r = json.loads(line)
                if "case" in r:
                    rows[r["case"]] = r
    return rows


def read_json(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def load_text(l):
    return "?" if not l else " ".join(f"{v:.2f}" for v in l)


def header(out):
    m = read_json(os.path.join(out, "machine.json"))
    p = read_json(os.path.join(out, "peers-machine.json"))
    with open("/proc/loadavg") as f:
        now = [float(v) for v in f.read().split()[:3]]
    loads = "table loads" if m.get("table_loads") else "table gathers"
    print(f"CPU: {m.get('cpu', '?')} ({m.get('vendor', '?')}); ISA path chosen by voltile_core::cpu: "
          f"{m.get('isa', '?')}, {loads}; threads: Voltile {m.get('threads', '?')} (rayon), "
          f"VTK {p.get('threads', '?')} (VTK {p.get('vtk', '?')})  ")
    print(f"Load average (1, 5, 15 min): before {load_text(m.get('load_average'))}, after Voltile "
          f"{load_text(m.get('load_after'))}, after VTK {load_text(p.get('load_after'))}, at the table {load_text(now)}")
    print()


def main():
    out = sys.argv[1]
    vo = load(os.path.join(out, "voltile.jsonl"))
    vt = load(os.path.join(out, "vtk.jsonl"))
    header(out)
    f = lambda x: "—" if x is None else f"{x:.2f}"  # noqa: E731
    c = lambda x: "—" if x is None else f"{x:.0f}"  # noqa: E731
    ratio = lambda a, b: None if (a is None or not b) else a / b  # noqa: E731
    rx = lambda x: "—" if x is None else f"{x:.2f}×"  # noqa: E731
    print("| case | mode | Voltile fps | ms/frame | VTK fixed-point fps | fps ratio | Voltile CPU ms/frame | VTK CPU ms/frame | CPU ratio | VTK GPU (Mesa) fps | goal | met |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for key, a in vo.items():
        b = vt.get(key, {})
        zoomed = "zoom" in key
        for mode, m in a["modes"].items():
            p = b.get("modes", {}).get(mode, {})
            fr = ratio(m["fps"], p.get("fps"))
            cr = ratio(p.get("cpu_ms"), m.get("cpu_ms"))
            ms = 1e3 / m["fps"]
            gpu = f(b.get("gpu", {}).get("fps")) if (mode == "full" and "gpu" in b) else ""
            if mode == "interactive":
                goal, met = (f"≥{GOAL_INTERACTIVE_FPS:.0f} fps", "yes" if m["fps"] >= GOAL_INTERACTIVE_FPS else "no") if "512" in key else ("", "")
            else:
                goal = f"≥{GOAL_RATIO:.0f}× VTK" + (f", ≤{GOAL_ZOOM_MS:.0f} ms" if zoomed and "blobs256" in key else "")
                ok = fr is not None and fr >= GOAL_RATIO and (not (zoomed and "blobs256" in key) or ms <= GOAL_ZOOM_MS)
                met = "—" if fr is None else ("yes" if ok else "no")
            label = mode if mode != "interactive" else (
                f"interactive (scale {a.get('interactive_quality', {}).get('image_scale', 0):.2f}, "
                f"{a.get('interactive_quality', {}).get('samples_per_voxel', 0):.2f} spv)")
            print(f"| {a['title']} | {label} | {f(m['fps'])} | {ms:.0f} | {f(p.get('fps'))} | {rx(fr)} | {c(m.get('cpu_ms'))} | "
                  f"{c(p.get('cpu_ms'))} | {rx(cr)} | {gpu} | {goal} | {met} |")
    # Image agreement between Voltile and VTK (same data, TF, camera), first frame of each mode.
    try:
        import numpy as np
        from skimage import io

        print()
        print("| case | mode | Voltile vs VTK fixed-point, mean abs diff (0-255) | PSNR |")
        print("|---|---|---|---|")
        for key, a in vo.items():
            for mode in ("full", "shaded"):
                pa = os.path.join(out, f"voltile_{mode}_{key}.png")
                pb = os.path.join(out, f"vtk_{mode}_{key}.png")
                if os.path.exists(pa) and os.path.exists(pb):
                    x = io.imread(pa)[..., :3].astype(float)
                    y = io.imread(pb)[..., :3].astype(float)
                    mse = ((x - y) ** 2).mean()
                    psnr = "∞" if mse == 0 else f"{10 * np.log10(255**2 / mse):.1f} dB"
                    print(f"| {a['title']} | {mode} | {np.abs(x - y).mean():.2f} | {psnr} |")
    except ImportError:
        pass
    print()
    print("PSNR against a reference rendered at 8 samples per voxel (whole frame / volume footprint only):")
    print()
    print("| case | full quality | shaded | interactive | renderer bytes / volume bytes | peak working set / volume bytes |")
    print("|---|---|---|---|---|---|")
    for key, a in vo.items():
        q = a.get("psnr")
        if not q:
            continue
        g = lambda k: f"{q[k]:.1f}" if k in q else "—"  # noqa: E731
        print(
            f"| {a['title']} | {g('full')} / {g('fg_full')} dB | {g('shaded')} / {g('fg_shaded')} dB"
            f" | {g('interactive')} / {g('fg_interactive')} dB | {a['working_set_ratio']:.3f} | {a['peak_working_set_ratio']:.3f} |"
        )


if __name__ == "__main__":
    main()
