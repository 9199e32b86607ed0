"""Benchmark: the general 3D tomography projector, ns per ray–cell pair.

Random views on the sphere (``tomo.spherical_views``, seed 0), a random
volume of n³ samples, n × n images; the forward and the adjoint projection
each timed as the best of ``--repeat`` runs, per core: seconds × threads /
pairs, where the pairs are the cells the rays cross (per ray its length in
the volume times ``|dx| + |dy| + |dz|``, the face crossings per unit
length). Each case runs in its own process with ``FIELDRAY_THREADS`` set:

- this build (eight rays walked together on AVX2, ``tomo/packet.rs``);
- its portable path (``FIELDRAY_SIMD=baseline``, no SIMD);
- with ``--before DIR``: another build of fieldray (an unpacked wheel of
  an earlier commit, put first on ``PYTHONPATH``), for the speed-up.

Then colour: a three-channel volume projected forward and back in one
traversal against its three channels one after another (this build).

    python benchmarks/projector.py [--sizes 128,256] [--views 16]
                                   [--threads 1,2] [--before /tmp/oldpkg]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def best(f, arg, repeat):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f(arg)
        t.append(time.perf_counter() - t0)
    return min(t)


def worker(spec):
    import fieldray.tomo as T

    n, nv, repeat = spec["n"], spec["views"], spec["repeat"]
    views = T.spherical_views(nv, seed=0)
    p = T.Projector((n, n, n), views, (n, n))
    rng = np.random.default_rng(0)
    x = rng.random((n, n, n), dtype=np.float32)
    ones = p.forward(np.ones_like(x))  # the rays' lengths in the volume
    pairs = sum(float(ones[k].sum()) * float(np.abs(np.asarray(v[0])).sum())
                for k, v in enumerate(views))
    out = {"pairs": pairs}
    if spec.get("colour"):
        xc = rng.random((n, n, n, 3), dtype=np.float32)
        bc = p.forward(xc)
        out["joint"] = best(lambda a: p.adjoint(p.forward(a)), xc, repeat)
        out["apart"] = best(lambda a: [p.adjoint(p.forward(a[..., c])) for c in range(3)], xc,
                            repeat)
        out["same"] = bool(np.array_equal(bc[..., 1], p.forward(xc[..., 1])))
    else:
        out["forward"] = best(p.forward, x, repeat)
        out["adjoint"] = best(p.adjoint, ones, repeat)
    json.dump(out, open(spec["out"], "w"))


def launch(spec, env):
    import tempfile

    with tempfile.TemporaryDirectory(prefix="fieldray-proj-") as d:
        spec = dict(spec, out=os.path.join(d, "out.json"))
        sp = os.path.join(d, "spec.json")
        json.dump(spec, open(sp, "w"))
        p = subprocess.run([sys.executable, __file__, "--_worker", sp],
                           env={**os.environ, **env}, capture_output=True, text=True)
        if p.returncode != 0:
            sys.stderr.write(p.stdout[-3000:] + p.stderr[-3000:])
            raise SystemExit(f"worker failed: {spec}")
        return json.load(open(spec["out"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog=__doc__.split("\n", 2)[2],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="128,256")
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", help="an unpacked wheel of another fieldray build")
    ap.add_argument("--_worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._worker:
        worker(json.load(open(args._worker)))
        return
    sys.path.insert(0, str(HERE))
    from machine import describe

    print(f"Machine: `{describe()}`.")
    print(f"Command: `python benchmarks/projector.py {shlex.join(sys.argv[1:])}` "
          f"({time.strftime('%Y-%m-%d')}).\n")
    builds = [("this build", {}), ("portable (FIELDRAY_SIMD=baseline)",
                                   {"FIELDRAY_SIMD": "baseline"})]
    if args.before:
        builds.insert(0, ("before", {"PYTHONPATH": args.before}))
    print(f"#### ns per ray–cell pair and core, {args.views} spherical views\n")
    print("| n³ | threads | build | forward ns | adjoint ns | forward + adjoint ns |")
    print("|---|---|---|---|---|---|")
    for n in (int(s) for s in args.sizes.split(",")):
        for t in (int(s) for s in args.threads.split(",")):
            for name, env in builds:
                r = launch(dict(n=n, views=args.views, repeat=args.repeat),
                           {**env, "FIELDRAY_THREADS": str(t)})
                f, a = (1e9 * r[k] * t / r["pairs"] for k in ("forward", "adjoint"))
                print(f"| {n}³ | {t} | {name} | {f:.2f} | {a:.2f} | {f + a:.2f} |", flush=True)
    print("\n#### Colour: three channels forward and back, in one traversal or one by one\n")
    print("| n³ | threads | one traversal s | channel by channel s | speed-up | "
          "channel 1 bit for bit |")
    print("|---|---|---|---|---|---|")
    for n in (int(s) for s in args.sizes.split(",")):
        t = max(int(s) for s in args.threads.split(","))
        r = launch(dict(n=n, views=args.views, repeat=args.repeat, colour=True),
                   {"FIELDRAY_THREADS": str(t)})
        print(f"| {n}³ | {t} | {r['joint']:.3f} | {r['apart']:.3f} | "
              f"**{r['apart'] / r['joint']:.2f}×** | {r['same']} |", flush=True)


if __name__ == "__main__":
    main()
