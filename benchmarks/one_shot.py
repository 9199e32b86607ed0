"""One-shot ``fieldray.render`` calls in a loop over cameras against one
``Renderer`` on the same frames (the render-core issue: within 10 %).

    python benchmarks/one_shot.py [--n 256] [--size 512] [--frames 8] [--rounds 3]
"""

from __future__ import annotations

import argparse
import time

from machine import describe

import fieldray as fr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    vol = fr.datasets.marschner_lobb(a.n)
    size = (a.size, a.size)
    cams = [fr.Camera.orbit(vol, azimuth=30 + 360 * i / a.frames) for i in range(a.frames)]
    opts = dict(shading=True)
    print(f"marschner_lobb({a.n}), {a.size}^2, shaded, {a.frames} frames x {a.rounds} rounds")
    print(f"Machine: {describe()}")
    r = fr.Renderer(vol, "bands", **opts)
    r.render(cams[0], size)
    fr.render(vol, "bands", cams[0], size, **opts)  # warm the one-shot cache too
    # Frame by frame in turn, so a drift of the machine's speed hits both.
    best = {"Renderer.render": float("inf"), "fieldray.render": float("inf")}
    for _ in range(a.rounds):
        spent = dict.fromkeys(best, 0.0)
        for c in cams:
            t = time.perf_counter()
            r.render(c, size)
            spent["Renderer.render"] += time.perf_counter() - t
            t = time.perf_counter()
            fr.render(vol, "bands", c, size, **opts)
            spent["fieldray.render"] += time.perf_counter() - t
        best = {k: min(best[k], spent[k]) for k in best}
    for k, v in best.items():
        print(f"{k:16s} {a.frames / v:6.2f} fps")
    ratio = best["fieldray.render"] / best["Renderer.render"]
    print(f"one-shot / Renderer frame time: {ratio:.3f}")


if __name__ == "__main__":
    main()
