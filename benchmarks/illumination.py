"""Benchmark: the illumination models (thesis ch. 4, Table 4.1's columns) and
VTK's volumetric scattering on the same volume and image size.

For each data set and each fieldray model (ea / ao / shadow / ambient):
the time to rebuild after a transfer-function change, a phase-function (g)
change and a light change (each the first render after the change, at 1×1
pixel, so it is the cache rebuild), and the frame rate at 512² over an orbit
(median). VTK 9's ``vtkGPUVolumeRayCastMapper`` with
``VolumetricScatteringBlending`` 2 and ``GlobalIlluminationReach`` 1 (its
volumetric scattering model, g = ``ScatteringAnisotropy``) renders off screen
on this machine's OpenGL (Mesa llvmpipe, a software rasterizer using every
core), with the same transfer function converted to VTK's opacity convention.
Every renderer runs in its own process; fieldray and VTK alternate over
rounds so a slow spell of the shared machine hits both.

    python benchmarks/illumination.py [--n 256] [--size 512] [--frames 6] [--rounds 2]
                                      [--vtk-frames 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from vtk_scene import cameras, capture, image_data, offscreen, place

DATASETS = {"marschner_lobb": "bands", "turbulent_shell": "fire"}
MODELS = ("ea", "ao", "shadow", "ambient")
G, RADIUS = 0.6, 8.0
UNIT = 1.0  # VTK scalar-opacity unit distance (world units)


def volume(name, n):
    import fieldray as fr

    return getattr(fr.datasets, name)(n)


def lights(i):
    import fieldray as fr

    return [fr.DirectionalLight((0.35 + 0.02 * i, 0.61, -0.71))]


def median_of(f, reps):
    ts = []
    for i in range(reps):
        t0 = time.perf_counter()
        f(i)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def run_fieldray(args):
    import fieldray as fr

    vol = volume(args.dataset, args.n)
    tf_a = fr.TransferFunction.preset(DATASETS[args.dataset]).resolve(vol)
    pts = np.array(tf_a.points)
    pts[:, 4] *= 0.8
    tf_b = fr.TransferFunction.from_points(pts.tolist())
    cams = cameras(vol, args.frames)
    out, renderers = {}, {}
    for model in MODELS:
        r = fr.Renderer(vol, tf_a, model=model, g=G, radius=RADIUS, lights=lights(0))
        r.render(cams[0], (args.size, args.size))  # builds every cache
        row = {}

        def tf_change(i, r=r):
            r.set_transfer_function(tf_b if i % 2 == 0 else tf_a)
            r.render(cams[0], (1, 1))

        row["tf_ms"] = 1e3 * median_of(tf_change, 3)
        if model == "ambient":
            def g_change(i, r=r):
                r.set_phase(G - 0.1 if i % 2 == 0 else G)
                r.render(cams[0], (1, 1))

            row["g_ms"] = 1e3 * median_of(g_change, 3)
        if model in ("shadow", "ambient"):
            def light_change(i, r=r):
                r.set_lights(lights(i + 1))
                r.render(cams[0], (1, 1))

            row["light_ms"] = 1e3 * median_of(light_change, 3)
        r.render(cams[0], (args.size, args.size))
        row["frame_s"] = []
        out[model], renderers[model] = row, r
    # Frames interleaved over the models, so machine noise hits all alike.
    for cam in cams:
        for model, r in renderers.items():
            t0 = time.perf_counter()
            img = r.render(cam, (args.size, args.size))
            out[model]["frame_s"].append(time.perf_counter() - t0)
            if cam is cams[0]:
                fr.save_image(img, os.path.join(args.out, f"illum_{args.dataset}_{model}.png"))
    for model, r in renderers.items():
        out[model]["stats"] = r.stats
    return out


def run_vtk(args):
    import vtk

    import fieldray as fr

    vol = volume(args.dataset, args.n)
    tf = fr.TransferFunction.preset(DATASETS[args.dataset]).resolve(vol)
    img = image_data(vol)
    mapper = vtk.vtkGPUVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(0.5 * min(vol.spacing))
    mapper.SetVolumetricScatteringBlending(2.0)
    mapper.SetGlobalIlluminationReach(1.0)
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    # sigma_t per world unit -> VTK opacity per UNIT.
    for s, r_, g, b, sigma in tf.points:
        ctf.AddRGBPoint(s, r_, g, b)
        otf.AddPoint(s, float(1 - np.exp(-sigma * UNIT)))
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(UNIT)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    prop.SetScatteringAnisotropy(G)
    actor = vtk.vtkVolume()
    actor.SetMapper(mapper)
    actor.SetProperty(prop)
    ren, win = offscreen(actor, args.size)
    cams = cameras(vol, args.frames)[:args.vtk_frames]

    place(ren, cams[0])
    win.Render()
    times = []
    for cam in cams:
        place(ren, cam)
        t0 = time.perf_counter()
        win.Render()
        times.append(time.perf_counter() - t0)
        if cam is cams[0]:
            from PIL import Image

            Image.fromarray(capture(win, args.size)).save(
                os.path.join(args.out, f"illum_{args.dataset}_vtk.png"))
    return {"vtk_scattering": {"frame_s": times, "renderer": win.GetClassName()}}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, default=256)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--vtk-frames", type=int, default=2, help="VTK frames per round (slow)")
    p.add_argument("--datasets", default=",".join(DATASETS))
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    p.add_argument("--worker", choices=["fieldray", "vtk"])
    p.add_argument("--dataset")
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    if args.worker:
        fn = {"fieldray": run_fieldray, "vtk": run_vtk}[args.worker]
        print(json.dumps(fn(args)))
        return
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    print(f"{args.n}^3, {args.size}x{args.size}, {args.frames} orbit frames x {args.rounds} "
          f"rounds, step 0.5 voxel, g = {G}, radius {RADIUS:g} voxels, one directional light, "
          f"{os.cpu_count()} cores")
    print("| data set | model | TF change [ms] | g change [ms] | light change [ms] | "
          "render [fps] | × EA frame time |")
    print("|---|---|---|---|---|---|---|")
    for ds in args.datasets.split(","):
        res = {}
        for _ in range(args.rounds):
            for name in ("fieldray", "vtk"):
                cmd = [sys.executable, __file__, "--worker", name, "--dataset", ds, "--n",
                       str(args.n), "--size", str(args.size), "--frames", str(args.frames),
                       "--vtk-frames", str(args.vtk_frames), "--out", args.out]
                got = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True,
                                                env=env).stdout.strip().splitlines()[-1])
                for model, row in got.items():
                    if model in res:
                        res[model]["frame_s"] += row["frame_s"]
                        for k in ("tf_ms", "g_ms", "light_ms"):
                            if k in row:
                                res[model][k] = min(res[model][k], row[k])
                    else:
                        res[model] = row
        ea = float(np.median(res["ea"]["frame_s"]))
        for model, row in res.items():
            med = float(np.median(row["frame_s"]))
            cell = lambda k, row=row: f"{row[k]:.0f}" if k in row else "–"  # noqa: E731
            print(f"| {ds}({args.n}) | {model} | {cell('tf_ms')} | {cell('g_ms')} | "
                  f"{cell('light_ms')} | {1 / med:.2f} | {med / ea:.2f} |")
        ratio = np.median(res["vtk_scattering"]["frame_s"]) / np.median(res["ambient"]["frame_s"])
        print(f"| {ds}({args.n}) | **ambient vs VTK scattering** | | | | **{ratio:.1f}× "
              f"faster** | |")


if __name__ == "__main__":
    main()
