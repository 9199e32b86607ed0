"""Refractive radiative transfer (issue 17): photons and view rays per second,
their scaling with threads, and an equal-time comparison with Mitsuba 3.

The comparison needs a medium both renderers handle: a heterogeneous,
scattering medium of constant index (Mitsuba bends light only at surfaces),
here the density of ``datasets.turbulent_shell`` in a box, lit by parallel
light (sunlight: Mitsuba's ``directional``, fieldray's ``ParallelLight``
through a disc that covers the box) and seen from outside. Mitsuba's ``volpath`` at a high
sample count is the reference. fieldray's converged image is progressive
photon mapping over many passes; at equal time both are compared by their
RMS error against the reference.

    python benchmarks/rrte.py [--size 96] [--ref-spp 4096] [--quick]

Needs ``pip install mitsuba`` (its LLVM variant wants Debian's
``libllvm19``; else the much slower ``scalar_rgb`` runs).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import machine  # noqa: E402

import fieldray.rrte as R  # noqa: E402
from fieldray import datasets  # noqa: E402

HALF = 1.0  # the box is [-1, 1]^3
ALBEDO = 0.8
SUN = np.array([0.35, 0.5, -0.8]) / np.linalg.norm([0.35, 0.5, -0.8])
DISC = 1.74  # the sunlight's disc (radius): just covers the box (sqrt 3)
IRRADIANCE = 1.0


def sunlight() -> R.ParallelLight:
    return R.ParallelLight(tuple(SUN), tuple(-3.0 * SUN), radius=DISC,
                           power=IRRADIANCE * np.pi * DISC ** 2)


def density(n: int = 32) -> np.ndarray:
    rho = np.asarray(datasets.turbulent_shell(n).array, np.float64)
    return 6.0 * rho / rho.max()  # sigma_t, up to 6 per unit (optical depth ~ a few)


def fieldray_medium(sigma_t: np.ndarray) -> R.Medium:
    # Samples at the voxel centres, as Mitsuba's grid volume places them.
    n = sigma_t.shape[0]
    cell = 2 * HALF / n
    grid = lambda a: (a, (-HALF + 0.5 * cell,) * 3, (cell,) * 3)  # noqa: E731
    return R.Medium(R.ConstantIndex(1.0), sigma_a=grid((1 - ALBEDO) * sigma_t),
                    sigma_s=grid(ALBEDO * sigma_t), phase="hg", g=0.0,
                    bounds=((-HALF,) * 3, (HALF,) * 3))


VIEW = dict(eye=(0.0, -3.2, 0.4), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov=40.0)


def mitsuba_scene(mi, sigma_t: np.ndarray, size: int, spp: int):
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": 256, "rr_depth": 1000},
        "sensor": {
            "type": "perspective", "fov": VIEW["fov"], "fov_axis": "y",
            "to_world": T().look_at(origin=list(VIEW["eye"]), target=list(VIEW["target"]),
                                    up=list(VIEW["up"])),
            "film": {"type": "hdrfilm", "width": size, "height": size,
                     "rfilter": {"type": "box"}, "pixel_format": "luminance"},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "light": {"type": "directional", "direction": SUN.tolist(),
                  "irradiance": {"type": "uniform", "value": IRRADIANCE}},
        "box": {
            "type": "cube", "to_world": T().scale(HALF), "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous",
                "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(
                    sigma_t.astype(np.float32)),
                    "to_world": T().translate([-HALF] * 3).scale(2 * HALF)},
                "albedo": ALBEDO, "scale": 1.0, "phase": {"type": "isotropic"},
            },
        },
    })


def mitsuba_render(mi, sigma_t, size, spp, seed=0):
    scene = mitsuba_scene(mi, sigma_t, size, spp)
    t0 = time.perf_counter()
    img = np.asarray(mi.render(scene, seed=seed, spp=spp), np.float64)
    return img.reshape(size, size), time.perf_counter() - t0


def mitsuba_at(mi, sigma_t, size, budget, per_spp, tries=4):
    """Mitsuba's render in the time ``budget``: the sample count from its
    time per sample, corrected from each try's time until within 5 %
    (the machine's load moves it). Returns ``(image, seconds, spp)``."""
    spp = max(1, int(round(budget / per_spp)))
    for _ in range(tries):
        img, t = mitsuba_render(mi, sigma_t, size, spp, seed=4)
        if abs(t / budget - 1) <= 0.05:
            break
        spp = max(1, int(round(spp * budget / t)))
    return img, t, spp


def fieldray_render(medium, size, photons, passes, radius, threads=None, seed=0):
    t0 = time.perf_counter()
    img, _ = R.render_progressive(medium, sunlight(), passes=passes,
                                  photons=photons, radius=radius, max_bounces=256, seed=seed,
                                  size=(size, size), threads=threads, step=0.01, **VIEW)
    return img.astype(np.float64), time.perf_counter() - t0


def cloud() -> R.Medium:
    """A small dense cloud (σt up to 40) in a 4-unit box of σt 0.02: where a
    grid of local majorants pays."""
    ax = np.linspace(-2, 2, 33)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    s = 40 * np.exp(-((x - 0.5) ** 2 + y ** 2 + z ** 2) / 0.05) + 0.02
    return R.Medium(R.ConstantIndex(1.0), sigma_a=0.0, sigma_s=(s, (-2.0,) * 3, (0.125,) * 3),
                    bounds=((-2.0,) * 3, (2.0,) * 3))


def majorants(shell: R.Medium):
    """Seconds to trace photons (best of 3) with one global bound of σt, the
    grid of local bounds, and the automatic choice."""
    cases = [("a small dense cloud, 300 000 paths", cloud(), R.PointLight((-1.5, 0, 0)),
              300_000),
             ("the shell below, 1 000 000 paths", shell, sunlight(), 1_000_000)]
    rows = []
    for name, m, light, n in cases:
        times = []
        for choice in ("global", "grid", "auto"):
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                R.trace_photons(m, light, photons=n, max_bounces=256, majorant=choice)
                best = min(best, time.perf_counter() - t0)
            times.append(best)
        rows.append((name, *times))
    return rows


def rms(a, ref):
    return float(np.sqrt(np.mean((a - ref) ** 2)) / np.mean(ref))


def throughput(medium, threads_list):
    """Photon paths and view rays per second, per thread count."""
    light = sunlight()
    rows = []
    for t in threads_list:
        R.trace_photons(medium, light, photons=20_000, threads=t)  # warm up
        t0 = time.perf_counter()
        ph = R.trace_photons(medium, light, photons=200_000, max_bounces=256, threads=t)
        tp = time.perf_counter() - t0
        t0 = time.perf_counter()
        R.render(medium, ph, size=(128, 128), radius=0.05, step=0.01, threads=t, **VIEW)
        tv = time.perf_counter() - t0
        rows.append((t, 200_000 / tp, len(ph.flux) / tp, 128 * 128 / tv))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--quick", action="store_true", help="small counts (a smoke run)")
    a = ap.parse_args(argv)
    print(f"machine: {machine.describe()}")
    sigma_t = density()
    medium = fieldray_medium(sigma_t)
    print("\n| threads | photon paths/s | stored photons/s | view rays/s |\n|---|---|---|---|")
    for t, paths, stored, rays in throughput(medium, [1, os.cpu_count() or 1]):
        print(f"| {t} | {paths:,.0f} | {stored:,.0f} | {rays:,.0f} |")
    print("\n| delta tracking in | global bound | majorant grid | auto |\n|---|---|---|---|")
    for name, g, grid, auto in majorants(medium):
        print(f"| {name} | {g:.2f} s | {grid:.2f} s | {auto:.2f} s |")
    try:
        import mitsuba as mi
    except ImportError:
        print("\nmitsuba is not installed (pip install mitsuba): no comparison")
        return 0
    variant = "llvm_ad_mono" if "llvm_ad_mono" in mi.variants() else "scalar_rgb"
    try:
        mi.set_variant(variant)
    except Exception:  # no libLLVM
        variant = "scalar_rgb"
        mi.set_variant(variant)
    size, ref_spp = (32, 256) if a.quick else (a.size, a.ref_spp)
    ref, t_ref = mitsuba_render(mi, sigma_t, size, ref_spp, seed=1)
    print(f"\nMitsuba {mi.__version__} ({variant}) reference: volpath {ref_spp} spp, {size}², "
          f"{t_ref:.1f} s")
    passes, photons = (4, 100_000) if a.quick else (24, 6_000_000)
    conv, t_conv = fieldray_render(medium, size, photons, passes, radius=0.04)
    print(f"fieldray converged: {passes} progressive passes of {photons:,} photons, "
          f"{t_conv:.1f} s: mean {conv.mean() / ref.mean() - 1:+.2%} of the reference, "
          f"mean |difference| {np.mean(np.abs(conv - ref)) / ref.mean():.2%}, "
          f"RMS {rms(conv, ref):.2%}")
    print("\n| budget | fieldray (PPM) | RMS error | Mitsuba volpath | RMS error |\n"
          "|---|---|---|---|---|")
    # Mitsuba's time per sample (a warm-up render first: its kernels are
    # compiled on the first call), then equal-time pairs.
    mitsuba_render(mi, sigma_t, size, 4, seed=2)
    _, t64 = mitsuba_render(mi, sigma_t, size, 64, seed=2)
    per_spp = t64 / 64
    # The gather's cost is per pass and about fixed while photons are
    # cheap, so each budget takes one pass with as many photons as it
    # affords, the radius the one that holds a fixed count of photons
    # (r ∝ N^(-1/3), as a k-nearest-neighbour radius would), from
    # r = 0.06 at 10⁶. The last row: progressive passes at the budget of
    # the one before.
    budgets = [(n, 1, round(0.06 * (n / 1e6) ** (-1 / 3), 4))
               for n in (1_000_000, 3_000_000, 8_000_000, 16_000_000)]
    budgets.append((4_000_000, 4, budgets[2][2]))
    for photons, passes, radius in budgets if not a.quick else ((50_000, 1, 0.1),):
        img, t_f = fieldray_render(medium, size, photons, passes, radius=radius, seed=3)
        m_img, t_m, spp = mitsuba_at(mi, sigma_t, size, t_f, per_spp)
        print(f"| {t_f:.1f} s | {passes} × {photons:,} photons, r {radius} | "
              f"{rms(img, ref):.1%} | "
              f"{spp} spp ({t_m:.1f} s) | {rms(m_img, ref):.1%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
