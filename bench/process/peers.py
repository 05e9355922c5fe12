"""Side-by-side benchmark, peer half: the same operations on the same raw volumes (written by the
Rust bench, loaded with numpy.fromfile) in VTK, numpy and scikit-image. Prints one JSON line per
measurement (median of several runs) and writes them to <data dir>/peers.jsonl.

usage: peers.py <data dir> [quick]
"""
import json
import os
import sys
import time

import numpy as np
import vtk
from vtk.util import numpy_support

THREADS = 2
vtk.vtkMultiThreader.SetGlobalMaximumNumberOfThreads(THREADS)
vtk.vtkMultiThreader.SetGlobalDefaultNumberOfThreads(THREADS)
smp = vtk.vtkSMPTools()
smp.SetBackend("STDThread")
smp.Initialize(THREADS)

OUT = []
ONLY = [w for w in os.environ.get("VOLTILE_BENCH_ONLY", "").split(",") if w]


def want(op):
    return not ONLY or any(w in op for w in ONLY)


def emit(op, size, impl, t, **extra):
    if not want(op):
        return
    t, cpu = t() if callable(t) else t
    rec = {"impl": impl, "op": op, "size": size, "median_s": round(t, 6), "cpu_s": round(cpu, 6), **extra}
    print(json.dumps(rec), file=sys.stderr, flush=True)
    OUT.append(rec)


def median_time(reps, f):
    """Median wall and process-CPU seconds (all threads) over reps runs after a warm-up."""
    f()
    ts, cs = [], []
    for _ in range(reps):
        c = time.process_time()
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    ts.sort()
    cs.sort()
    return ts[len(ts) // 2], cs[len(cs) // 2]


def to_vtk(a):
    n = a.shape[0]
    img = vtk.vtkImageData()
    img.SetDimensions(a.shape[2], a.shape[1], a.shape[0])
    img.SetSpacing(1, 1, 1)
    arr = numpy_support.numpy_to_vtk(a.ravel(), deep=False)
    arr.SetName("v")
    img.GetPointData().SetScalars(arr)
    img._keep = a  # keep the buffer alive
    return img


def run(data_dir, n, tag, level, reps, results):
    dtype = np.uint8 if tag == "u8" else np.float32
    size = f"{n}^3 {tag}"
    a = np.fromfile(os.path.join(data_dir, f"vol_{n}_{tag}.raw"), dtype=dtype).reshape(n, n, n)
    img = to_vtk(a)
    mine = {r["op"]: r for r in results if r["size"] == size}

    # Crop: same region as the Rust side.
    h = n // 2
    x0, y0, z0 = n // 4 + 1, n // 4 + 3, n // 4 - 1
    emit("crop", size, "numpy slicing .copy()", lambda: median_time(reps * 3, lambda: a[z0:z0 + h, y0:y0 + h, x0:x0 + h].copy()))

    def voi():
        e = vtk.vtkExtractVOI()
        e.SetInputData(img)
        e.SetVOI(x0, x0 + h - 1, y0, y0 + h - 1, z0, z0 + h - 1)
        e.Update()
        return e.GetOutput()
    emit("crop", size, "vtkExtractVOI", lambda: median_time(reps * 3, voi))

    # Resample, trilinear, cell-centred to 0.7x per axis (vtkImageReslice with matching spacing/origin).
    m = n * 7 // 10
    s = n / m

    def reslice():
        r = vtk.vtkImageReslice()
        r.SetInputData(img)
        r.SetInterpolationModeToLinear()
        r.SetOutputSpacing(s, s, s)
        r.SetOutputOrigin(0.5 * s - 0.5, 0.5 * s - 0.5, 0.5 * s - 0.5)
        r.SetOutputExtent(0, m - 1, 0, m - 1, 0, m - 1)
        r.SetNumberOfThreads(THREADS)
        r.Update()
        return r.GetOutput()
    emit("resample-trilinear", size, "vtkImageReslice linear", lambda: median_time(reps, reslice))

    def resample_box():
        r = vtk.vtkImageResample()
        r.SetInputData(img)
        r.SetInterpolationModeToLinear()
        r.SetAxisMagnificationFactor(0, 0.5)
        r.SetAxisMagnificationFactor(1, 0.5)
        r.SetAxisMagnificationFactor(2, 0.5)
        r.SetNumberOfThreads(THREADS)
        r.Update()
        return r.GetOutput()
    emit("resample-box2", size, "vtkImageResample 0.5 linear", lambda: median_time(reps, resample_box))
    emit("resample-box2", size, "numpy reshape-mean", lambda: median_time(reps, lambda: a.reshape(n // 2, 2, n // 2, 2, n // 2, 2).mean(axis=(1, 3, 5), dtype=np.float32)))

    # Gradient magnitude.
    def grad():
        g = vtk.vtkImageGradientMagnitude()
        g.SetInputData(img)
        g.SetDimensionality(3)
        g.HandleBoundariesOn()
        g.SetNumberOfThreads(THREADS)
        g.Update()
        return g.GetOutput()
    emit("gradient-magnitude", size, "vtkImageGradientMagnitude", lambda: median_time(reps, grad))

    # 2D histogram pipeline: VTK gradient, then numpy's fastest histogram of (value, |grad|).
    hr = mine.get("hist2d-fused", {})
    vmin, vmax, gmax = hr.get("vmin", float(a.min())), hr.get("vmax", float(a.max())), hr.get("gmax", 1.0)
    nb = 256

    def gmag_numpy():
        g = grad()
        return numpy_support.vtk_to_numpy(g.GetPointData().GetScalars()).astype(np.float32, copy=False)

    def hist_bincount():
        gm = gmag_numpy()
        vb = ((a.ravel().astype(np.float32) - vmin) * (nb / (vmax - vmin))).astype(np.int32)
        np.clip(vb, 0, nb - 1, out=vb)
        gb = (gm * (nb / gmax)).astype(np.int32)
        np.clip(gb, 0, nb - 1, out=gb)
        return np.bincount(gb * nb + vb, minlength=nb * nb)

    def hist_np2d():
        gm = gmag_numpy()
        return np.histogram2d(a.ravel(), gm, bins=nb, range=[[vmin, vmax], [0, gmax]])[0]
    emit("hist2d-fused", size, "vtkImageGradientMagnitude + np.bincount", lambda: median_time(reps, hist_bincount))
    if n <= 256:
        emit("hist2d-fused", size, "vtkImageGradientMagnitude + np.histogram2d", lambda: median_time(max(3, reps // 2), hist_np2d))

    # Statistics: numpy's separate min / max / mean / std, and percentiles.
    emit("stats-minmaxmeanstd", size, "numpy min+max+mean+std", lambda: median_time(reps, lambda: (a.min(), a.max(), a.mean(), a.std())))
    emit("stats-all-percentiles", size, "numpy min+max+mean+std+percentile",
         lambda: median_time(max(3, reps // 2), lambda: (a.min(), a.max(), a.mean(), a.std(), np.percentile(a, [1, 5, 50, 95, 99]))))

    # Isosurface.
    if not want("isosurface"):
        return
    tris = {}

    def fe():
        f = vtk.vtkFlyingEdges3D()
        f.SetInputData(img)
        f.SetValue(0, level)
        f.ComputeNormalsOn()
        f.ComputeGradientsOff()
        f.ComputeScalarsOff()
        f.Update()
        tris["fe"] = f.GetOutput().GetNumberOfPolys()
    t = median_time(reps, fe)
    emit("isosurface", size, "vtkFlyingEdges3D", t, triangles=tris["fe"])

    def mc():
        f = vtk.vtkMarchingCubes()
        f.SetInputData(img)
        f.SetValue(0, level)
        f.ComputeNormalsOn()
        f.ComputeScalarsOff()
        f.Update()
        tris["mc"] = f.GetOutput().GetNumberOfPolys()
    if n <= 256:
        t = median_time(max(2, reps // 2), mc)
        emit("isosurface", size, "vtkMarchingCubes", t, triangles=tris["mc"])
    if n <= 256:
        from skimage import measure

        def sk():
            v, f, _, _ = measure.marching_cubes(a, level)
            tris["sk"] = len(f)
        t = median_time(3, sk)
        emit("isosurface", size, "skimage marching_cubes", t, triangles=tris["sk"])


def main():
    data_dir = sys.argv[1]
    quick = "quick" in sys.argv[2:]
    with open(os.path.join(data_dir, "voltile.jsonl")) as f:
        results = [json.loads(l) for l in f if l.strip()]
    print(f"VTK {vtk.vtkVersion.GetVTKVersion()}, numpy {np.__version__}, SMP backend "
          f"{smp.GetBackend()}, {smp.GetEstimatedNumberOfThreads()} threads", file=sys.stderr)
    run(data_dir, 256, "u8", 128.5, 7, results)
    if not quick:
        run(data_dir, 512, "u8", 128.5, 5, results)
        run(data_dir, 512, "f32", 500.0, 5, results)
    with open(os.path.join(data_dir, "peers.jsonl"), "w") as f:
        for r in OUT:
            f.write(json.dumps(r) + "\n")
    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    print(f"load average after the peers: {load}", file=sys.stderr)
    with open(os.path.join(data_dir, "peers-machine.json"), "w") as f:
        json.dump({"vtk": vtk.vtkVersion.GetVTKVersion(), "numpy": np.__version__, "threads": THREADS,
                   "load_after": load}, f)


if __name__ == "__main__":
    main()
