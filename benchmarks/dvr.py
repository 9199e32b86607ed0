"""Benchmark: fieldray's ray caster against VTK's vtkFixedPointVolumeRayCastMapper.

Renders marschner_lobb(256) at 512×512, 10 orbit frames, unshaded and shaded,
with the same sample distance (0.5 voxel), camera, shading coefficients and
transfer function (given in VTK's convention, opacity per unit distance, and
converted exactly for fieldray). Each renderer runs in its own process so its
peak memory is its own. Images are compared against a fine-step fieldray
reference (step 0.05 voxel) on the first frame.

    python benchmarks/dvr.py [--tf bands|surface] [--n 256] [--size 512] [--frames 10]
                             [--rounds 3] [--out benchmarks/out]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
from machine import describe
from vtk_scene import cameras, capture, image_data, offscreen, place

# Control points in VTK's convention: (scalar, r, g, b, opacity per unit distance).
# Dense enough that interpolating opacity (VTK) or extinction (fieldray)
# between them gives the same function to well under 1 %.
UNIT = 0.05  # world units: scalar opacity unit distance


TF = "bands"


def vtk_points():
    """The benchmark transfer function: 'bands', three semi-transparent
    Gaussian peaks (most of the volume contributes), or 'surface', one
    near-opaque peak at 0.5 (an isosurface-like classification, where early
    ray termination and empty-space skipping matter)."""
    s = np.linspace(0, 1, 65)
    if TF == "surface":
        peaks = [(0.5, (0.9, 0.85, 0.7))]
        s = np.linspace(0, 1, 129)
    else:
        peaks = [(0.25, (0.2, 0.4, 1.0)), (0.5, (0.3, 1.0, 0.3)), (0.75, (1.0, 0.45, 0.1))]
    op = np.zeros_like(s)
    rgb = np.zeros((len(s), 3))
    wsum = np.zeros_like(s)
    for c, col in peaks:
        w = np.exp(-(((s - c) / 0.04) ** 2))
        op += (0.95 if TF == "surface" else 0.35) * w
        rgb += w[:, None] * col
        wsum += w
    rgb = np.where(wsum[:, None] > 1e-6, rgb / np.maximum(wsum, 1e-6)[:, None], 1.0)
    op = np.where(op < 2e-3, 0.0, np.minimum(op, 0.95))  # transparent between the peaks
    return [(float(a), *map(float, c), float(o)) for a, c, o in zip(s, rgb, op, strict=False)]


SHADING = dict(ambient=0.1, diffuse=0.7, specular=0.2, shininess=10.0)


def run_fieldray(args, shading):
    import fieldray as fr

    vol = fr.datasets.marschner_lobb(args.n)
    tf = fr.TransferFunction.from_opacity_points(vtk_points(), unit_length=UNIT)
    r = fr.Renderer(vol, tf, step=0.5, shading=fr.Shading(**SHADING) if shading else False,
                    early_termination=0.98)
    cams = cameras(vol, args.frames)
    r.render(cams[0], (args.size, args.size))  # warm-up: builds the caches
    times, cpu, first = [], [], None
    for cam in cams:
        c0, t0 = time.process_time(), time.perf_counter()
        img = r.render(cam, (args.size, args.size))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if first is None:
            first = img[..., :3]
    return times, cpu, first


def run_vtk(args, shading):
    import vtk

    import fieldray as fr

    vol = fr.datasets.marschner_lobb(args.n)
    img = image_data(vol)
    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(0.5 * min(vol.spacing))
    mapper.SetImageSampleDistance(1.0)
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    for s, r_, g, b, o in vtk_points():
        ctf.AddRGBPoint(s, r_, g, b)
        otf.AddPoint(s, o)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(UNIT)
    prop.SetInterpolationTypeToLinear()
    if shading:
        prop.ShadeOn()
        prop.SetAmbient(SHADING["ambient"])
        prop.SetDiffuse(SHADING["diffuse"])
        prop.SetSpecular(SHADING["specular"])
        prop.SetSpecularPower(SHADING["shininess"])
    actor = vtk.vtkVolume()
    actor.SetMapper(mapper)
    actor.SetProperty(prop)
    ren, win = offscreen(actor, args.size)
    cams = cameras(vol, args.frames)

    place(ren, cams[0])
    win.Render()  # warm-up
    times, cpu, first = [], [], None
    for cam in cams:
        place(ren, cam)
        c0, t0 = time.process_time(), time.perf_counter()
        win.Render()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if first is None:
            first = capture(win, args.size).astype(np.float32) / 255
    return times, cpu, first


def worker(args):
    fn = {"fieldray": run_fieldray, "vtk": run_vtk}[args.worker]
    times, cpu, first = fn(args, args.shading)
    os.makedirs(args.out, exist_ok=True)
    tag = f"{args.tf}_{'shaded' if args.shading else 'flat'}"
    np.save(os.path.join(args.out, f"{args.worker}_{tag}.npy"), first)
    print(json.dumps({"times": times, "cpu": cpu,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def reference(args, shading):
    import fieldray as fr

    vol = fr.datasets.marschner_lobb(args.n)
    tf = fr.TransferFunction.from_opacity_points(vtk_points(), unit_length=UNIT)
    img = fr.render(vol, tf, cameras(vol, args.frames)[0], (args.size, args.size), step=0.05,
                    shading=fr.Shading(**SHADING) if shading else False, early_termination=2.0)
    return img[..., :3]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, default=256)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3, help="alternating runs of each renderer")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    p.add_argument("--worker", choices=["fieldray", "vtk"])
    p.add_argument("--shading", action="store_true")
    p.add_argument("--tf", choices=["bands", "surface"], default="bands")
    args = p.parse_args()
    global TF
    TF = args.tf
    if args.worker:
        return worker(args)
    import fieldray as fr

    rows = []
    for shading in (False, True):
        ref = reference(args, shading)
        res = {}
        # Alternate the two renderers over several rounds, so a slow spell of
        # this shared machine hits both; medians are over all timed frames.
        for _ in range(args.rounds):
            for name in ("fieldray", "vtk"):
                cmd = [sys.executable, __file__, "--worker", name, "--n", str(args.n), "--size",
                       str(args.size), "--frames", str(args.frames), "--out", args.out,
                       "--tf", args.tf]
                if shading:
                    cmd.append("--shading")
                # Idle OpenBLAS threads (numpy) spin and steal cores from both renderers.
                env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
                out = subprocess.run(cmd, check=True, capture_output=True, text=True,
                                     env=env).stdout
                got = json.loads(out.strip().splitlines()[-1])
                if name in res:
                    for key in ("times", "cpu"):
                        res[name][key] += got[key]
                    res[name]["peak_rss_mb"] = max(res[name]["peak_rss_mb"], got["peak_rss_mb"])
                else:
                    res[name] = got
        tag = f"{args.tf}_{'shaded' if shading else 'flat'}"
        for name in res:
            img = np.load(os.path.join(args.out, f"{name}_{tag}.npy"))
            diff = np.clip(img, 0, 1) - np.clip(ref, 0, 1)
            res[name]["rmse"] = float(np.sqrt(np.mean(diff ** 2)))
            fr.save_image(img, os.path.join(args.out, f"{name}_{tag}.png"))
        fr.save_image(ref, os.path.join(args.out, f"reference_{tag}.png"))
        for name, r in res.items():
            med = float(np.median(r["times"]))
            rows.append((("shaded" if shading else "unshaded"), name, 1 / med,
                         float(np.median(r["cpu"])), r["peak_rss_mb"], r["rmse"]))
        ratio = np.median(res["vtk"]["times"]) / np.median(res["fieldray"]["times"])
        rows.append((("shaded" if shading else "unshaded"), "ratio fieldray / VTK (fps)", ratio,
                     None, None, None))
    print(f"marschner_lobb({args.n}), {args.size}x{args.size}, {args.frames} orbit frames x "
          f"{args.rounds} alternating rounds, step 0.5 voxel, transfer function '{args.tf}'")
    print(f"Machine: {describe()}")
    print("| mode | renderer | frames/s (median) | CPU s/frame | peak RSS MB | RMSE vs fine ref |")
    print("|---|---|---|---|---|---|")
    for mode, name, fps, cpu, mem, rmse in rows:
        if cpu is None:
            print(f"| {mode} | **{name}** | **{fps:.2f}×** | | | |")
        else:
            print(f"| {mode} | {name} | {fps:.2f} | {cpu:.3f} | {mem:.0f} | {rmse:.4f} |")


if __name__ == "__main__":
    main()
