"""Benchmark: tomographic reconstruction (thesis ch. 7), per-iteration cost.

For each volume size and view count: the median time of one forward
projection, one adjoint, and one FISTA iteration of
``fieldray.tomo.reconstruct`` (one forward + one adjoint + vector work), on
Marschner–Lobb with views evenly around the up axis.

    python benchmarks/nebula.py [--sizes 64,128] [--views 64] [--iterations 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", default="64,128")
    p.add_argument("--views", default="64")
    p.add_argument("--iterations", type=int, default=3)
    args = p.parse_args()
    import fieldray as fr
    from fieldray import tomo

    print(f"{os.cpu_count()} cores; Marschner-Lobb, views evenly about z, image n x n, "
          f"median of {args.iterations}")
    print("| volume | views | forward [s] | adjoint [s] | FISTA iteration [s] |")
    print("|---|---|---|---|---|")
    for n in (int(v) for v in args.sizes.split(",")):
        vol = fr.datasets.marschner_lobb(n).array.astype(np.float32)
        for nv in (int(v) for v in args.views.split(",")):
            proj = tomo.Projector(vol.shape, tomo.circular_views(nv), (n, n))
            tf, ta = [], []
            for _ in range(args.iterations):
                t0 = time.perf_counter()
                b = proj.forward(vol)
                tf.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                proj.adjoint(b)
                ta.append(time.perf_counter() - t0)
            stamps = []
            t_start = time.perf_counter()
            tomo.reconstruct(b, proj, iterations=args.iterations, lipschitz=2.0 * nv * n * n,
                             callback=lambda i, x, info, s=stamps: s.append(time.perf_counter()))
            per = np.diff([t_start, *stamps])[1:] if len(stamps) > 1 else [stamps[0] - t_start]
            print(f"| {n}³ | {nv} | {np.median(tf):.2f} | {np.median(ta):.2f} | "
                  f"{np.median(per):.2f} |", flush=True)


if __name__ == "__main__":
    main()
