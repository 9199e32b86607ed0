"""Benchmark: tomographic reconstruction (thesis ch. 7).

Parts (``--part``, default all):

* ``iteration``: median time of one forward projection, one adjoint and one
  FISTA iteration, for the general 3D projector (random views on the sphere)
  and the slice fast path (views exactly around the z axis), at 128³ and 256³.
* ``fig711``: the Fig. 7.11 setup: Marschner–Lobb 128³, 128 views evenly
  about the up axis, 100 FISTA iterations; relative squared error per
  iteration (CSV + PNG), total time; and the same iterations through the 3D
  path (``slices=False``) for a few iterations, to show what the fast path saves.
* ``axial``: a bipolar nebula, one 512² image (analytic line integrals), the
  axial reconstruction at 128 × 512 × 128 (the image averaged to 128 columns):
  wall time from the image to the volume, 64 and 128 views, 100 iterations,
  against the 14.7 s Wenger et al. (2013) report on a 4-core CPU.
* ``astra``: the same axial problem slice by slice with the ASTRA toolbox's
  CPU 2D projector (``linear``, Joseph's kernel) and its SIRT and CGLS at the
  same 100 iterations (timed on ``--astra-slices`` evenly spaced slices and
  scaled to 512; ASTRA's CPU algorithms run on one core).

    python benchmarks/nebula.py [--part all|iteration|fig711|axial|astra] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import functools
import os
import time

import numpy as np


def median_time(n, f, *args):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f(*args)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def part_iteration(args):
    import fieldray as fr
    from fieldray import tomo

    print(f"\n### per iteration (median of {args.repeat})\n")
    print("| path | volume | views | forward [s] | adjoint [s] | FISTA iteration [s] |")
    print("|---|---|---|---|---|---|")
    cases = [("3D", 128, 64), ("3D", 128, 128), ("3D", 256, 64),
             ("slices", 128, 64), ("slices", 128, 256), ("slices", 256, 64),
             ("slices", 256, 256)]
    for path, n, nv in cases:
        vol = fr.datasets.marschner_lobb(n).array.astype(np.float32)
        views = tomo.spherical_views(nv, seed=0) if path == "3D" else \
            tomo.axial_views(nv, earth=(0.0, 1.0, 0.0))
        proj = tomo.Projector(vol.shape, views, (n, n))
        reps = 1 if (path == "3D" and n == 256) else args.repeat
        if path == "3D":
            b = proj.forward(vol)
            tf = median_time(reps, proj.forward, vol)
            ta = median_time(reps, proj.adjoint, b)
        else:
            op = proj._slices()
            xs = op.volume_in(vol)
            bs = op.forward(xs)
            tf = median_time(reps, op.forward, xs)
            ta = median_time(reps, op.adjoint, bs)
            b = None
        # The Earth view as an image (the fast path's rows are the slices,
        # top row = last slice).
        image = b[0] if b is not None else np.ascontiguousarray(bs[0].T[::-1])
        stamps = []
        tomo.reconstruct(image, proj, iterations=reps + 1, lipschitz=2.0 * nv * n * n,
                         slices=(path == "slices"),
                         callback=lambda i, x, info, s=stamps: s.append(time.perf_counter()))
        per = float(np.median(np.diff(stamps)))
        print(f"| {path} | {n}³ | {nv} | {tf:.3f} | {ta:.3f} | {per:.3f} |", flush=True)


def part_fig711(args):
    import fieldray as fr
    from fieldray import tomo

    n, nv, iters = 128, 128, 100
    truth = fr.datasets.marschner_lobb(n).array.astype(np.float32)
    proj = tomo.Projector(truth.shape, tomo.circular_views(nv, axis="z"), (n, n))
    assert proj.slice_axis == "z"
    b = proj.forward(truth)
    norm = float(np.sum(truth.astype(np.float64) ** 2))
    errs, stamps = [], []

    def track(i, x, info):
        stamps.append(time.perf_counter())
        errs.append(float(np.sum((x.astype(np.float64) - truth) ** 2) / norm))

    t0 = time.perf_counter()
    x, info = tomo.reconstruct(b, proj, iterations=iters, callback=track)
    total = time.perf_counter() - t0
    # The error bookkeeping is the benchmark's, not the solver's: subtract it.
    t_err = median_time(3, lambda: float(np.sum((x.astype(np.float64) - truth) ** 2)))
    # The 3D path, a few iterations, for the per-iteration ratio.
    st3 = []
    tomo.reconstruct(b, proj, iterations=3, lipschitz=info.lipschitz, slices=False,
                     callback=lambda i, x, inf: st3.append(time.perf_counter()))
    per3 = float(np.median(np.diff(st3)))
    per = float(np.median(np.diff(stamps))) - t_err
    print("\n### Fig. 7.11 setup (Marschner-Lobb 128³, 128 views about z, 100 iterations)\n")
    print(f"- relative squared error: it 10 {errs[9]:.2e}, 25 {errs[24]:.2e}, 50 {errs[49]:.2e}, "
          f"100 {errs[99]:.2e} (thesis: about 1e-3 after 100)")
    print(f"- monotone after iteration 5: {bool(np.all(np.diff(errs[5:]) <= 0))}")
    print(f"- total {total - iters * t_err:.2f} s (setup + 100 iterations, error bookkeeping "
          f"excluded); per iteration: slice path {per:.3f} s, 3D path {per3:.2f} s "
          f"({per3 / per:.0f}x)")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "nebula_fig7_11.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "relative_squared_error", "residual"])
        for i, e in enumerate(errs, 1):
            w.writerow([i, e, info.residual[i]])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=120)
    ax.semilogy(np.arange(1, len(errs) + 1), errs, label="fieldray FISTA")
    ax.axhline(1e-3, color="0.5", ls="--", lw=0.8, label="thesis, 100 it. (≈1e-3)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("relative squared error")
    ax.set_title("Fig. 7.11 setup: Marschner–Lobb 128³, 128 views")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "nebula_fig7_11.png"))
    print(f"- wrote {args.out}/nebula_fig7_11.csv and .png")


def bipolar(shape_px):
    """Analytic bipolar nebula in pixel units: two Gaussian lobes along z and
    a waist ring; returns (density function, 512² line-integral image along y)."""
    nz, nx = shape_px
    a, c, bl = (0.18 * nx) ** 2, 0.22 * nz, (0.12 * nz) ** 2
    r0, wr, wz = 0.3 * nx, (0.03 * nx) ** 2, (0.03 * nz) ** 2

    def density(x, y, z):
        lobes = np.exp(-(x ** 2 + y ** 2) / a - (np.abs(z) - c) ** 2 / bl)
        ring = 0.7 * np.exp(-(np.sqrt(x ** 2 + y ** 2) - r0) ** 2 / wr - z ** 2 / wz)
        return (lobes + ring).astype(np.float32)

    z = (np.arange(nz) - (nz - 1) / 2)[:, None]
    x = (np.arange(nx) - (nx - 1) / 2)[None, :]
    # Lobes: the y integral of exp(-y²/a) is sqrt(pi a); the ring by quadrature.
    img = np.sqrt(np.pi * a) * np.exp(-x ** 2 / a - (np.abs(z) - c) ** 2 / bl)
    ys = np.linspace(-nx / 2, nx / 2, 4 * nx + 1)
    dy = ys[1] - ys[0]
    ring = np.zeros((nz, nx))
    zr = np.exp(-z ** 2 / wz)
    for yv in ys:
        ring += np.exp(-(np.sqrt(x ** 2 + yv ** 2) - r0) ** 2 / wr) * dy
    img = img + 0.7 * ring * zr
    return density, img[::-1].astype(np.float32)  # row 0 at the top (+z)


@functools.lru_cache(maxsize=1)  # the axial and ASTRA parts share it
def axial_problem():
    """The 512² image, averaged to 512 × 128 pixels of 4 × 1 px (a voxel of
    the 128 × 512 × 128 model is 4 px wide and 1 px tall): image in voxel
    units, and the truth sampled on the voxel grid."""
    density, img = bipolar((512, 512))
    small = img.reshape(512, 128, 4).mean(axis=2) / 4.0   # line integral in voxel units
    z = (np.arange(512) - 255.5)[:, None, None]
    y = ((np.arange(128) - 63.5) * 4)[None, :, None]
    x = ((np.arange(128) - 63.5) * 4)[None, None, :]
    truth = density(x, y, z)
    return img, np.ascontiguousarray(small), truth


def part_axial(args):
    from fieldray import tomo

    img, small, truth = axial_problem()
    norm = float(np.sum(truth.astype(np.float64) ** 2))
    print("\n### Axial case: 128 × 512 × 128 from a 512² image (100 iterations)\n")
    print("| views | constraint | total [s] | per iteration [s] | Earth-view residual | "
          "rel. sq. error vs truth |")
    print("|---|---|---|---|---|---|")
    for nv, constrain in ((64, False), (128, False), (64, True)):
        t0 = time.perf_counter()
        proj = tomo.Projector((512, 128, 128), tomo.axial_views(nv), (512, 128))
        stamps = []
        x, info = tomo.reconstruct(small, proj, iterations=100,
                                   constrain_view=0 if constrain else None,
                                   inner=2 if constrain else 0,
                                   callback=lambda i, x, inf, s=stamps: s.append(
                                       time.perf_counter()))
        total = time.perf_counter() - t0
        err = float(np.sum((x.astype(np.float64) - truth) ** 2) / norm)
        print(f"| {nv} | {'front, 2 inner' if constrain else 'none'} | {total:.2f} | "
              f"{np.median(np.diff(stamps)):.3f} | {info.earth_residual[-1]:.2e} | "
              f"{err:.2e} |", flush=True)


def part_astra(args):
    try:
        import astra
    except ImportError:
        print("\n### ASTRA: not installed (pip install astra-toolbox); skipped")
        return
    from fieldray import tomo

    img, small, truth = axial_problem()
    nv, iters = 64, 100
    views = tomo.axial_views(nv)
    # Our view k rotates the Earth view (along +y) about z by phi_k.
    phis = np.array([0.0] + [-np.pi / 2 + np.pi * k / nv for k in range(1, nv)])
    vol_geom = astra.create_vol_geom(128, 128)            # rows = y, columns = x
    proj_geom = astra.create_proj_geom("parallel", 1.0, 128, phis)
    pid = astra.create_projector("linear", proj_geom, vol_geom)
    slices = np.linspace(0, 511, args.astra_slices).round().astype(int)
    norm = float(np.sum(truth[slices].astype(np.float64) ** 2))
    print(f"\n### ASTRA {astra.__version__} CPU vs fieldray, slice-wise axial case "
          f"({nv} views, {iters} iterations, {len(slices)} of 512 slices timed)\n")
    print("| solver | time for 512 slices [s] | rel. sq. error vs truth (timed slices) |")
    print("|---|---|---|")
    for alg in ("SIRT", "CGLS"):
        rec = np.zeros((len(slices), 128, 128), np.float32)
        t = 0.0
        for j, z in enumerate(slices):
            sino = np.repeat(small[511 - z][None, :], nv, axis=0)  # row 0 is the top (z = 511)
            sid = astra.data2d.create("-sino", proj_geom, sino)
            rid = astra.data2d.create("-vol", vol_geom, 0.0)
            cfg = astra.astra_dict(alg)
            cfg.update(ProjectorId=pid, ProjectionDataId=sid, ReconstructionDataId=rid)
            if alg == "SIRT":
                cfg["option"] = {"MinConstraint": 0.0}
            aid = astra.algorithm.create(cfg)
            t0 = time.perf_counter()
            astra.algorithm.run(aid, iters)
            t += time.perf_counter() - t0
            rec[j] = astra.data2d.get(rid)
            astra.algorithm.delete(aid)
            astra.data2d.delete([sid, rid])
        # ASTRA's volume rows run along +y downwards or upwards: take the better.
        err = min(float(np.sum((r - truth[slices]) ** 2) / norm)
                  for r in (rec, rec[:, ::-1, :], rec[:, :, ::-1], rec[:, ::-1, ::-1]))
        print(f"| ASTRA {alg} (1 core) | {t * 512 / len(slices):.1f} | {err:.2e} |", flush=True)
    t0 = time.perf_counter()
    proj = tomo.Projector((512, 128, 128), views, (512, 128))
    x, info = tomo.reconstruct(small, proj, iterations=iters)
    t = time.perf_counter() - t0
    err = float(np.sum((x[slices].astype(np.float64) - truth[slices]) ** 2) / norm)
    print(f"| fieldray FISTA (2 cores, all 512 slices) | {t:.1f} | {err:.2e} |")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--part", default="all",
                   choices=["all", "iteration", "fig711", "axial", "astra"])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--astra-slices", type=int, default=16)
    p.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = p.parse_args()
    print(f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}")
    parts = ["iteration", "fig711", "axial", "astra"] if args.part == "all" else [args.part]
    for part in parts:
        globals()[f"part_{part}"](args)


if __name__ == "__main__":
    main()
