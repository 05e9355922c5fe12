"""VTK half of the side-by-side render benchmark (see bench/run-render.sh).

Reads the raw volume and scene description written by the Rust bench (crates/render/benches/
peers.rs), renders the same volume, transfer function, camera path and image size with
vtkFixedPointVolumeRayCastMapper (CPU, 2 threads) unshaded and shaded, and with
vtkGPUVolumeRayCastMapper offscreen through Mesa (EGL) when that works, at sample distance 1.0
(= 1 sample per voxel at unit spacing; automatic sample-distance adjustment off), and prints one
JSON object per size with median fps. Writes the first frame of each as a PNG next to the data.

usage: peers.py DATA_DIR SIZE [SIZE ...] [--frames N] [--no-gpu]
"""

import json
import os
import sys
import time

import numpy as np
import vtk
from vtk.util import numpy_support


def build_volume(raw_path, n):
    data = np.fromfile(raw_path, dtype=np.uint8)
    assert data.size == n * n * n, f"{raw_path}: {data.size} bytes, expected {n**3}"
    img = vtk.vtkImageData()
    img.SetDimensions(n, n, n)
    img.SetSpacing(1.0, 1.0, 1.0)
    # VTK puts point samples at the grid points; Voltile treats voxels as cells with the sample at
    # the centre: shift by half a voxel so both sample the same positions.
    img.SetOrigin(0.5, 0.5, 0.5)
    arr = numpy_support.numpy_to_vtk(data, deep=False, array_type=vtk.VTK_UNSIGNED_CHAR)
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


def render_fps(img, scene, mapper_kind, shaded, frames, png_path):
    n = scene["dims"][0]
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
    target = scene["target"]
    up = scene["up"]
    ren.AutomaticLightCreationOff()
    light = vtk.vtkLight()
    light.SetLightTypeToHeadlight()
    ren.AddLight(light)

    def place(i):
        # Same orbit as the Rust side: azimuth 30° + i·step about +z, elevation 20°.
        az = np.radians(30.0 + i * scene["azimuth_step_degrees"])
        el = np.radians(20.0)
        dist = 2.2 * n
        d = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        eye = np.array(target) + dist * d
        cam.SetPosition(*eye)
        cam.SetFocalPoint(*target)
        cam.SetViewUp(*up)
        cam.SetClippingRange(0.01 * dist, 4.0 * dist)

    times = []
    cpu = 0.0
    for i in range(frames + 1):
        place(i)
        t = time.perf_counter()
        c = time.process_time()
        win.Render()
        dt = time.perf_counter() - t
        if i > 0:
            cpu += time.process_time() - c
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
            times.append(dt)
    times.sort()
    return 1.0 / times[len(times) // 2], win, 1e3 * cpu / max(frames, 1)


def main():
    args = sys.argv[1:]
    frames = 5
    gpu = True
    if "--frames" in args:
        i = args.index("--frames")
        frames = int(args[i + 1])
        del args[i : i + 2]
    if "--no-gpu" in args:
        args.remove("--no-gpu")
        gpu = False
    data_dir, sizes = args[0], [int(s) for s in args[1:]]
    vtk.vtkObject.GlobalWarningDisplayOff()
    vtk.vtkMultiThreader.SetGlobalMaximumNumberOfThreads(2)
    for n in sizes:
        scene = json.load(open(os.path.join(data_dir, f"scene{n}.json")))
        img = build_volume(os.path.join(data_dir, scene["raw"]), n)
        out = {"size": n, "vtk_version": vtk.vtkVersion.GetVTKVersion()}
        out["vtk_fixed_fps"], _, out["vtk_fixed_cpu_ms"] = render_fps(img, scene, "fixed", False, frames, os.path.join(data_dir, f"vtk_fixed_{n}.png"))
        out["vtk_fixed_shaded_fps"], _, out["vtk_fixed_shaded_cpu_ms"] = render_fps(img, scene, "fixed", True, frames, os.path.join(data_dir, f"vtk_fixed_shaded_{n}.png"))
        if gpu:
            try:
                fps, win, cpu = render_fps(img, scene, "gpu", False, frames, os.path.join(data_dir, f"vtk_gpu_{n}.png"))
                out["vtk_gpu_fps"] = fps
                out["vtk_gpu_cpu_ms"] = cpu
                out["vtk_gpu_renderer"] = (win.ReportCapabilities() or "").split("\n")[:4]
            except Exception as e:  # noqa: BLE001 - report and go on
                out["vtk_gpu_fps"] = None
                out["vtk_gpu_error"] = str(e)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
