"""Benchmark: the interval model's frame time over the EA ray caster's, frame
by frame (issue 14's goal: at most 2 on every data set of
``benchmarks/interval.py``).

Each interval frame is timed right after the EA frame of the same view, and
the ratio of the two is taken per pair, so that a machine shared with other
jobs slows both sides of a ratio more alike: on the shared 2-core EPYC the
fps of ``interval.py`` moved by a factor of 2 to 4 between runs, while this
script's cubic ratio on hydrogen(128) stayed within 2.5–2.6 over three runs
(marschner_lobb(128)'s long frames still ranged 5–9). Reported: the median
ratio over ``--rounds`` × ``--frames`` pairs per data set, transfer function
and reconstruction, and the EA fps of the fastest pair for scale.

    python benchmarks/interval_ratio.py [--size 512] [--frames 3] [--rounds 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    from interval import scenes  # the same data sets, transfer functions and views
    from machine import describe

    import fieldray as fr

    size = (args.size, args.size)
    print(f"{args.size}² pixels, interval / EA frame time, median of {args.rounds} × "
          f"{args.frames} interleaved pairs (orbit views), {time.strftime('%Y-%m-%d')}")
    print(f"Machine: {describe()}")
    print("\n| data set | model | none / EA | explicit / EA | cubic / EA | EA [fps] |")
    print("|---|---|---|---|---|---|")
    for name, n, vol, dvr, both, cams in scenes(args.frames):
        ea = fr.Renderer(vol, dvr)
        ea.render(cams[0], (32, 32))
        for label, tf in (("DVR only", dvr), ("DVR + IV", both)):
            r = fr.Renderer(vol, tf, model="interval")
            r.render(cams[0], (32, 32))                    # tables built outside the timing
            ratios, t_ea = {}, []
            for rec in ("none", "explicit", "cubic"):
                ratios[rec] = []
                for _ in range(args.rounds):
                    for cam in cams:
                        t0 = time.perf_counter()
                        ea.render(cam, size)
                        t1 = time.perf_counter()
                        r.render(cam, size, reconstruction=rec)
                        t2 = time.perf_counter()
                        ratios[rec].append((t2 - t1) / (t1 - t0))
                        t_ea.append(t1 - t0)
            med = {k: float(np.median(v)) for k, v in ratios.items()}
            print(f"| {name}({n}) | {label} | {med['none']:.2f} | {med['explicit']:.2f} | "
                  f"{med['cubic']:.2f} | {1.0 / min(t_ea):.2f} |", flush=True)


if __name__ == "__main__":
    main()
