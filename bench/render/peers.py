"""VTK half of the side-by-side render benchmark (see bench/run-render.sh).

Reads every case written by the Rust bench (crates/render/benches/peers.rs): `case-KEY.json`
(volume file, type, transfer function, image size, and the cameras: one warm-up, then the timed
ones). Renders each with vtkFixedPointVolumeRayCastMapper (CPU, 2 threads) unshaded and shaded
and, for the cases that ask (`gpu`), with vtkGPUVolumeRayCastMapper offscreen through Mesa (EGL)
when that works, at the case's sample distance (automatic sample-distance adjustment off), and
prints one JSON object per case with median fps and CPU ms per frame. Writes the first frame of
each as a PNG next to the data, and what it ran with to peers-machine.json.

usage: peers.py DATA_DIR [--only WORD,...] [--no-gpu]
"""

import json
import os
import sys
import time

import numpy as np
import vtk
from vtk.util import numpy_support


DTYPES = {
    "u8": (np.uint8, vtk.VTK_UNSIGNED_CHAR),
    "i16": (np.int16, vtk.VTK_SHORT),
    "f32": (np.float32, vtk.VTK_FLOAT),
}


def build_volume(raw_path, dims, dtype, spacing):
    npt, vt = DTYPES[dtype]
    data = np.fromfile(raw_path, dtype=npt)
    want = dims[0] * dims[1] * dims[2]
    assert data.size == want, f"{raw_path}: {data.size} voxels, expected {want}"
    img = vtk.vtkImageData()
    img.SetDimensions(*dims)
    img.SetSpacing(*spacing)
    # VTK puts point samples at the grid points; Voltile treats voxels as cells with the sample at
    # the centre: shift by half a voxel so both sample the same positions.
    img.SetOrigin(*[0.5 * s for s in spacing])
    arr = numpy_support.numpy_to_vtk(data, deep=False, array_type=vt)
    arr.SetName("v")
    img.GetPointData().SetScalars(arr)
    img._keep = data  # keep the numpy buffer alive
    return img


def build_property(tf, shaded):
    color = vtk.vtkColorTransferFunction()
    opacity = vtk.vtkPiecewiseFunction()
    for p in tf["points"]:
        r, g, b, a = p["rgba"]
        color.AddRGBPoint(p["value"], r, g, b)
        opacity.AddPoint(p["value"], a)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(color)
    prop.SetScalarOpacity(opacity)
    # Opacities are per unit length, as in Voltile (opacity unit = one voxel at unit spacing).
    prop.SetScalarOpacityUnitDistance(1.0)
    prop.SetInterpolationTypeToLinear()
    if shaded:
        prop.ShadeOn()
        prop.SetAmbient(0.3)
        prop.SetDiffuse(0.7)
        prop.SetSpecular(0.3)
        prop.SetSpecularPower(24.0)
    else:
        prop.ShadeOff()
    return prop


def render_fps(img, scene, mapper_kind, shaded, png_path):
    if mapper_kind == "fixed":
        mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        mapper.SetNumberOfThreads(2)
        mapper.SetLockSampleDistanceToInputSpacing(False)
        mapper.SetAutoAdjustSampleDistances(False)
        mapper.SetSampleDistance(scene["sample_distance"])
        mapper.SetInteractiveSampleDistance(scene["sample_distance"])
        mapper.SetImageSampleDistance(1.0)
        mapper.SetMinimumImageSampleDistance(1.0)
        mapper.SetMaximumImageSampleDistance(1.0)
    else:
        mapper = vtk.vtkGPUVolumeRayCastMapper()
        mapper.SetAutoAdjustSampleDistances(False)
        mapper.SetLockSampleDistanceToInputSpacing(False)
        mapper.SetSampleDistance(scene["sample_distance"])
        mapper.SetUseJittering(False)
    mapper.SetInputData(img)
    mapper.SetBlendModeToComposite()
    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(build_property(scene["tf"], shaded))
    ren = vtk.vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    ren.AddVolume(volume)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetSize(scene["width"], scene["height"])
    win.AddRenderer(ren)
    cam = ren.GetActiveCamera()
    cam.SetViewAngle(scene["fovy_degrees"])
    ren.AutomaticLightCreationOff()
    light = vtk.vtkLight()
    light.SetLightTypeToHeadlight()
    ren.AddLight(light)

    times = []
    cpu = 0.0
    # The first camera is the warm-up frame (and the PNG); the rest are timed.
    for i, c in enumerate(scene["cameras"]):
        cam.SetPosition(*c["eye"])
        cam.SetFocalPoint(*c["target"])
        cam.SetViewUp(*c["up"])
        cam.SetClippingRange(c["near"], c["far"])
        t = time.perf_counter()
        p = time.process_time()
        win.Render()
        dt = time.perf_counter() - t
        if i == 0:
            grab = vtk.vtkWindowToImageFilter()
            grab.SetInput(win)
            grab.ReadFrontBufferOff()
            grab.Update()
            w = vtk.vtkPNGWriter()
            w.SetFileName(png_path)
            w.SetInputConnection(grab.GetOutputPort())
            w.Write()
        else:
            cpu += time.process_time() - p
            times.append(dt)
    times.sort()
    timed = max(len(times), 1)
    return 1.0 / times[len(times) // 2], win, 1e3 * cpu / timed


def main():
    args = sys.argv[1:]
    gpu = True
    only = []
    if "--only" in args:
        i = args.index("--only")
        only = args[i + 1].split(",")
        del args[i : i + 2]
    if "--no-gpu" in args:
        args.remove("--no-gpu")
        gpu = False
    data_dir = args[0]
    vtk.vtkObject.GlobalWarningDisplayOff()
    vtk.vtkMultiThreader.SetGlobalMaximumNumberOfThreads(2)
    cases = sorted(f for f in os.listdir(data_dir) if f.startswith("case-") and f.endswith(".json"))
    for name in cases:
        scene = json.load(open(os.path.join(data_dir, name)))
        key = scene["key"]
        if only and not any(w in key for w in only):
            continue
        img = build_volume(os.path.join(data_dir, scene["raw"]), scene["dims"], scene["dtype"], scene["spacing"])
        out = {"case": key, "vtk_version": vtk.vtkVersion.GetVTKVersion(), "modes": {}}
        for mode, shaded in (("full", False), ("shaded", True)):
            fps, _, cpu = render_fps(img, scene, "fixed", shaded, os.path.join(data_dir, f"vtk_{mode}_{key}.png"))
            out["modes"][mode] = {"fps": fps, "cpu_ms": cpu}
        if gpu and scene.get("gpu"):
            try:
                fps, win, cpu = render_fps(img, scene, "gpu", False, os.path.join(data_dir, f"vtk_gpu_{key}.png"))
                out["gpu"] = {"fps": fps, "cpu_ms": cpu, "renderer": (win.ReportCapabilities() or "").split("\n")[:4]}
            except Exception as e:  # noqa: BLE001 - report and go on
                out["gpu"] = {"fps": None, "error": str(e)}
        print(json.dumps(out), flush=True)
    with open("/proc/loadavg") as f:
        load = [float(v) for v in f.read().split()[:3]]
    with open(os.path.join(data_dir, "peers-machine.json"), "w") as f:
        json.dump({"vtk": vtk.vtkVersion.GetVTKVersion(), "threads": 2, "load_after": load}, f)


if __name__ == "__main__":
    main()
