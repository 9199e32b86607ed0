"""Benchmark: the GPU backend next to the CPU path, in one run, on whatever
adapter wgpu finds (``FIELDRAY_GPU=NAME`` picks one).

- DVR (emission–absorption, shaded): frames per second, ``marschner_lobb``
  at 256³ → 512² and 512³ → 1024² (``--sizes``), orbit views, GPU with the
  texture unit's filter and with ``gpu_filter="exact"``;
- ambient volume scattering (ch. 4.4): frame time at 256³ → 512²
  (``--avs``), and the frames after a light change (the radiance caches
  rebuilt) and after a transfer-function change (every cache rebuilt);
- the interval model (ch. 5): frames per second with the explicit cubic
  (eight corners per cell) and the accelerated Newton cubic (three
  texture-filtered samples per cell, Section 5.7), ``--interval``, the
  cubic's speed-up over explicit on each device (issue #4's goal: 1.5×);
- PCG with the incomplete-Poisson and the multigrid preconditioners,
  float32: ns per unknown and iteration, 128³ and 256³ (``--pcg``), a box
  of fluid under air;
- the general 3D tomography projector: voxel–rays per second (rays × their
  crossed cells) forward and adjoint, 128³ with 64 spherical views
  (``--tomo``).

Each GPU time includes the upload of the frame's inputs and the read-back of
its result (what a Python caller waits for); the first call (shader
compilation, volume upload) is timed apart as "setup". On a software
adapter (lavapipe) the numbers only show that it runs: pass ``--quick``.

    python benchmarks/gpu.py [--quick] [--sizes 256,512] [--avs 256] [--interval 256]
                             [--pcg 128,256] [--tomo 128]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import describe

import fieldray as fr
from fieldray import datasets, gpu, poisson, tomo


def timed(f, repeat):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def dvr(n, size, frames):
    vol = datasets.marschner_lobb(n)
    r = fr.Renderer(vol, "bands", shading=True)
    cams = [fr.Camera.orbit(vol, 30.0 + 360.0 * k / frames) for k in range(frames)]
    rows = []
    for label, opts in (("cpu", {}), ("gpu", {"device": "gpu"}),
                        ("gpu exact", {"device": "gpu", "gpu_filter": "exact"})):
        t0 = time.perf_counter()
        r.render(cams[0], (size, size), **opts)  # caches, shaders, upload
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        for c in cams:
            r.render(c, (size, size), **opts)
        fps = frames / (time.perf_counter() - t0)
        rows.append((label, fps, setup))
    print(f"\nDVR marschner_lobb({n}) -> {size}^2, shaded, {frames} orbit frames")
    cpu = rows[0][1]
    for label, fps, setup in rows:
        print(f"  {label:<10} {fps:8.2f} fps  ({fps / cpu:5.2f}x CPU)   first frame {setup:.2f} s")


def avs(n, size, frames):
    vol = datasets.marschner_lobb(n)
    tf = fr.TransferFunction.preset("bands")
    other = fr.TransferFunction.preset("fire")
    lights = [fr.DirectionalLight((0.35, 0.61, -0.71))]
    moved = [fr.DirectionalLight((-0.5, 0.4, -0.7))]
    cams = [fr.Camera.orbit(vol, 30.0 + 360.0 * k / frames) for k in range(frames)]
    print(f"\nAVS marschner_lobb({n}) -> {size}^2, radius 8, {frames} orbit frames")
    rows = []
    for device in ("cpu", "gpu"):
        r = fr.Renderer(vol, tf, model="ambient", lights=lights)
        t0 = time.perf_counter()
        r.render(cams[0], (size, size), device=device)  # caches, shaders, upload
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for c in cams:
            r.render(c, (size, size), device=device)
        frame = (time.perf_counter() - t0) / frames
        r.set_lights(moved)
        t0 = time.perf_counter()
        r.render(cams[0], (size, size), device=device)
        light = time.perf_counter() - t0
        r.set_transfer_function(other)
        t0 = time.perf_counter()
        r.render(cams[0], (size, size), device=device)
        tfc = time.perf_counter() - t0
        rows.append((device, frame, first, light, tfc))
    cpu = rows[0][1]
    for device, frame, first, light, tfc in rows:
        print(f"  {device:<4} {frame * 1e3:8.1f} ms/frame ({1 / frame:6.2f} fps, "
              f"{cpu / frame:5.2f}x CPU)   first {first:6.2f} s   after a light change "
              f"{light:6.2f} s   after a TF change {tfc:6.2f} s")


def interval(n, size, frames):
    vol = datasets.marschner_lobb(n)
    tf = fr.TransferFunction.preset("bands").add_interval(0.3, 0.45, (0.2, 0.9, 0.3), 0.6) \
        .add_isosurface(0.6, (0.9, 0.9, 0.9), 0.5)
    r = fr.Renderer(vol, tf, model="interval", shading=True)
    cams = [fr.Camera.orbit(vol, 30.0 + 360.0 * k / frames) for k in range(frames)]
    print(f"\ninterval model marschner_lobb({n}) -> {size}^2, an interval and an isosurface, "
          f"shaded, {frames} orbit frames")
    fps = {}
    for device in ("cpu", "gpu"):
        for rec in ("explicit", "cubic"):
            r.render(cams[0], (size, size), device=device, reconstruction=rec)  # warm-up
            t0 = time.perf_counter()
            for c in cams:
                r.render(c, (size, size), device=device, reconstruction=rec)
            fps[device, rec] = frames / (time.perf_counter() - t0)
    for device in ("cpu", "gpu"):
        e, c = fps[device, "explicit"], fps[device, "cubic"]
        print(f"  {device:<4} explicit {e:8.2f} fps   cubic {c:8.2f} fps   cubic / explicit "
              f"{c / e:5.2f}x   (cubic {c / fps['cpu', 'cubic']:5.2f}x CPU)")


def pcg(n, repeat):
    t = np.full((n, n, n), poisson.FLUID, np.int8)
    dom = poisson.Domain(t, outside="air")
    b = np.random.default_rng(0).standard_normal(t.shape)
    print(f"\nPCG float32, {n}^3 fluid under air, rtol 1e-5")
    for pc, device in (("ip", "cpu"), ("ip", "gpu"), ("mg", "cpu"), ("mg", "gpu")):
        secs, (x, info) = timed(lambda d=device, pc=pc: poisson.solve(
            b, dom, pc, rtol=1e-5, dtype=np.float32, device=d), repeat)
        ns = secs / (info.iterations * n ** 3) * 1e9
        print(f"  {pc:<3} {device:<4} {info.iterations:4d} iterations  {secs:7.2f} s  "
              f"{ns:7.2f} ns per unknown and iteration  (true residual "
              f"{info.true_residual / info.b_norm:.1e})")


def projector(n, views, repeat):
    vs = tomo.spherical_views(views, seed=0)
    x = np.random.default_rng(0).random((n, n, n), np.float32)
    print(f"\nprojector {n}^3, {views} spherical views, {n}x{n} images")
    for device in ("cpu", "gpu"):
        p = tomo.Projector((n, n, n), vs, (n, n), device=device)
        b = p.forward(x)  # warm-up (and shaders)
        tf, _ = timed(lambda p=p: p.forward(x), repeat)
        ta, _ = timed(lambda p=p, b=b: p.adjoint(b), repeat)
        pairs = views * n * n * n * 1.7  # ~ cells per ray: n x (|dx|+|dy|+|dz|) ~ 1.7 n
        print(f"  {device:<4} forward {tf:6.2f} s ({pairs / tf / 1e9:6.2f} G voxel-rays/s)   "
              f"adjoint {ta:6.2f} s ({pairs / ta / 1e9:6.2f} G voxel-rays/s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="small sizes (a software adapter): 64^3 -> 256^2 (DVR, AVS, interval), "
                         "PCG 32^3, projector 32^3 x 8 views")
    ap.add_argument("--sizes", default="256,512", help="DVR volume edges [256,512]")
    ap.add_argument("--avs", default="256", help="AVS volume edges [256]")
    ap.add_argument("--interval", default="256", help="interval-model volume edges [256]")
    ap.add_argument("--pcg", default="128,256", help="PCG grid edges [128,256]")
    ap.add_argument("--tomo", default="128", help="projector volume edges [128]")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    found = gpu.adapters()
    print(f"CPU: {describe()}")
    if not found:
        print("no GPU adapter found: nothing to compare")
        return 1
    d = gpu.device()
    kind = "software" if d["software"] else "hardware"
    print(f"GPU: {d['name']} [{d['backend']}, {d['device_type']}, {kind}] {d['driver']}")
    if a.quick:
        dvr(64, 256, 4)
        avs(64, 256, 2)
        interval(64, 256, 2)
        pcg(32, 1)
        projector(32, 8, 1)
    else:
        for n in map(int, a.sizes.split(",")):
            dvr(n, 2 * n, a.frames)
        for n in map(int, a.avs.split(",")):
            avs(n, 2 * n, a.frames)
        for n in map(int, a.interval.split(",")):
            interval(n, 2 * n, a.frames)
        for n in map(int, a.pcg.split(",")):
            pcg(n, a.repeat)
        for n in map(int, a.tomo.split(",")):
            projector(n, 64, a.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
