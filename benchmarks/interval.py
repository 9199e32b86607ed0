"""Benchmark: direct interval volume rendering (thesis ch. 5), Table 5.1's layout.

Frames per second of ``model="interval"`` for each reconstruction (none:
linear between cell faces; explicit: the cubic from the 8 corners; cubic:
Newton form from 4 samples) with the DVR part only (the ``bands`` preset) and
with DVR + an interval volume and an isosurface, on ``marschner_lobb(128)``,
``hydrogen(128)``, ``bucky_ball(128)`` and ``turbulent_shell(256)``. Empty-space
skipping and early ray termination on, as in the thesis. For scale, the
emission–absorption ray caster (``model="ea"``, step 0.5) on the same views.

    python benchmarks/interval.py [--size 512] [--frames 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

#: The data sets of Table 5.1's layout: (name, samples per side).
CASES = [("marschner_lobb", 128), ("hydrogen", 128), ("bucky_ball", 128),
         ("turbulent_shell", 256)]


def scenes(frames: int):
    """Per data set: ``(name, n, volume, the DVR-only transfer function, the
    same with an interval volume and an isosurface, orbit cameras)``."""
    import fieldray as fr

    for name, n in CASES:
        vol = fr.datasets.BUILTIN[name](n)
        dvr = fr.TransferFunction.preset("bands")
        both = fr.TransferFunction(dvr.points, normalized=True)
        both.add_interval(0.55, 0.65, (0.3, 0.6, 1.0), 1.5).add_isosurface(0.3, (1, .5, .1), 0.5)
        cams = [fr.Camera.orbit(vol, azimuth=30 + 40 * k, elevation=20, zoom=1.3)
                for k in range(frames)]
        yield name, n, vol, dvr, both, cams


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--frames", type=int, default=3)
    args = p.parse_args()
    import fieldray as fr

    size = (args.size, args.size)
    from machine import describe

    print(f"{args.size}² pixels, median of {args.frames} frames (orbit views), "
          f"{time.strftime('%Y-%m-%d')}")
    print(f"Machine: {describe()}")
    print("\n| data set | model | none [fps] | explicit [fps] | cubic [fps] | cubic / explicit |"
          " EA ray caster [fps] |")
    print("|---|---|---|---|---|---|---|")
    for name, n, vol, dvr, both, cams in scenes(args.frames):
        ea = fr.Renderer(vol, dvr)
        ea.render(cams[0], (32, 32))
        t_ea = []
        for cam in cams:
            t0 = time.perf_counter()
            ea.render(cam, size)
            t_ea.append(time.perf_counter() - t0)
        for label, tf in (("DVR only", dvr), ("DVR + IV", both)):
            r = fr.Renderer(vol, tf, model="interval")
            r.render(cams[0], (32, 32))                    # tables built outside the timing
            fps = {}
            for rec in ("none", "explicit", "cubic"):
                ts = []
                for cam in cams:
                    t0 = time.perf_counter()
                    r.render(cam, size, reconstruction=rec)
                    ts.append(time.perf_counter() - t0)
                fps[rec] = 1.0 / float(np.median(ts))
            print(f"| {name}({n}) | {label} | {fps['none']:.2f} | {fps['explicit']:.2f} | "
                  f"{fps['cubic']:.2f} | {fps['cubic'] / fps['explicit']:.2f} | "
                  f"{1.0 / float(np.median(t_ea)):.2f} |", flush=True)


if __name__ == "__main__":
    main()
