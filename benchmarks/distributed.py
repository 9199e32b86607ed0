"""Benchmark: the Poisson solver over MPI ranks (thesis Section 8.5, Table 8.2).

The 3D 7-point Poisson problem with zero Dirichlet boundary on n³ unknowns
(``Domain.box``), a standard-normal right-hand side (seed 0), a fixed number
of PCG iterations (``--iterations``; rtol 1e-30 so none stops early), timed
per iteration:

- Table 8.2's layout: size × ranks × overlapped / not overlapped ("n.o.")
  × CG / IP (``fieldray.poisson.solve(..., comm=, overlap=)``), ranks with
  FIELDRAY_THREADS=1;
- strong scaling: 2 ranks × 1 thread against the one-node solver on one
  rank with 2 threads (``solve(..., threads=2)``) and 1 thread (goal: 2 ranks
  ≥ 0.85 of the two-thread speed at 256³ for IP), for CG, IP and the
  multigrid (whose coarse levels gather; it may stop before ``--iterations``
  at the precision floor, so its rows are per iteration run);
- the bytes each rank sends per iteration against Section 8.5's model: two
  halo exchanges of one n² plane each way (n² · 8 B · 2 · 2 per inner rank)
  plus the allgathers of the dot products, against the n³/N cells a rank
  computes on.

With ``--tomo``, FISTA reconstructions (``tomo.reconstruct(..., comm=)``,
Section 7.6) instead: the 3D path (spherical views) and the slice path (exact
axial views), seconds per iteration on one node with 2 threads against 2
ranks × 1 thread, and Fig. 7.13's breakdown of a 3D-path iteration on 2 ranks
(projection, compositing, back-projection, shared planes, the rest: FISTA's
vector operations and records).

Every case runs in its own mpiexec (or plain) process. Ranks beyond the
cores (4 on a 2-core laptop) count for the message volume, not for time.

    python benchmarks/distributed.py [--sizes 128,256] [--ranks 1,2,4]
                                     [--iterations 30]
    python benchmarks/distributed.py --tomo [--tomo-size 96] [--tomo-views 48]

With ``--flow``: the pressure solve of ``fieldray flow``'s default scene
(410 × 256 cells) after 20 steps, the one-node MG-PCG and IP-PCG (2 threads)
against IP-PCG over 2 ranks (whether the 2D flow is worth distributing).

    python benchmarks/distributed.py --flow
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

MPI_ENV = {"FIELDRAY_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MPIR_CVAR_ENABLE_HEAVY_YIELD": "1", "MPIR_CVAR_POLLS_BEFORE_YIELD": "1"}


def tomo_worker(spec):
    import fieldray.tomo as T

    n, v = spec["n"], spec["views"]
    z, y, x = np.indices((n, n, n))
    r = np.sqrt((x - n / 2) ** 2 + (y - n / 2) ** 2 + (z - n / 2) ** 2)
    vol = np.exp(-((r - 0.3 * n) ** 2) / (0.01 * n * n)).astype(np.float32)
    views = T.spherical_views(v, seed=1) if spec["path"] == "3d" else T.axial_views(v)
    P = T.Projector(vol.shape, views, (n, n))
    b = P.forward(vol)[0]  # the nebula case: one image for every view
    lip = T.lipschitz_constant(P)  # outside the timing, as the slice path's matrices
    P._slices()
    comm, ops = None, []
    if spec["ranks"] is not None:
        from mpi4py import MPI

        from fieldray.distributed import tomo as dist

        comm = MPI.COMM_WORLD
        init = dist.DistributedOperator.__init__

        def recorded(self, *a, **k):
            init(self, *a, **k)
            ops.append(self)

        dist.DistributedOperator.__init__ = recorded
        comm.Barrier()
    x, info = T.reconstruct(b, P, iterations=spec["iterations"], lipschitz=lip, comm=comm)
    parts = {}
    for op in ops:
        for k, t in op.seconds.items():
            parts[k] = parts.get(k, 0.0) + t
    if comm is not None and comm.rank != 0:  # rank 0's own parts and time
        return
    json.dump(dict(seconds=info.seconds, iterations=info.iterations, parts=parts,
                   slice_axis=P.slice_axis), open(spec["out"], "w"))


def tomo_section(args):
    n, v, its = args.tomo_size, args.tomo_views, args.tomo_iterations
    print(f"#### Tomography over ranks: FISTA, {n}³ volume, {v} views of {n}×{n} pixels, "
          f"{its} iterations (seconds per iteration including the start's projections; "
          f"the Lipschitz constant and the slice path's matrices made before)\n")
    print("| path | one node, 2 threads s/it | 2 ranks × 1 thread s/it | 2 ranks / 2 threads "
          "(speed) |")
    print("|---|---|---|---|")
    breakdown = None
    for path in ("3d", "slices"):
        spec = dict(task="tomo", n=n, views=v, iterations=its, path=path)
        one = launch(spec, env={"FIELDRAY_THREADS": "2"})
        two = launch(spec, ranks=2)
        a, b = one["seconds"] / its, two["seconds"] / its
        print(f"| {path} ({one['slice_axis'] or 'spherical views'}) | {a:.3f} | {b:.3f} | "
              f"**{a / b:.2f}** |")
        if path == "3d":
            breakdown = two
    print("\n#### Fig. 7.13's breakdown of the 3D path on 2 ranks (rank 0, seconds per "
          "iteration, the start's two projections spread over the iterations)\n")
    print("| part | s/it | share |")
    print("|---|---|---|")
    total = breakdown["seconds"] / its
    parts = {k: t / its for k, t in breakdown["parts"].items()}
    parts["FISTA vector operations, records, the rest"] = total - sum(parts.values())
    for k, t in parts.items():
        print(f"| {k} | {t:.3f} | {100 * t / total:.0f} % |")
    print(f"| **iteration** | {total:.3f} | |")


def flow_worker(spec):
    import fieldray.poisson as P
    from fieldray import flow

    sim = flow.FlowSimulation()
    for _ in range(20):
        sim.step()
    b = -sim.divergence() / sim.dt
    b[sim._types == P.AIR] = 0.0
    comm = None
    if spec["ranks"] is not None:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    out = {}
    for pc in spec["preconds"]:
        best = None
        for _ in range(5):
            comm and comm.Barrier()
            t0 = time.perf_counter()
            _, info = P.solve(b, sim._domain, precond=pc, rtol=1e-6, x0=sim.p,
                              **({"comm": comm} if comm else {}))
            t = time.perf_counter() - t0
            best = t if best is None else min(best, t)
        out[pc] = dict(seconds=best, iterations=info.iterations)
    if comm is None or comm.rank == 0:
        json.dump(out, open(spec["out"], "w"))


def flow_section():
    one = launch(dict(task="flow", preconds=["mg", "ip"]), env={"FIELDRAY_THREADS": "2"})
    two = launch(dict(task="flow", preconds=["ip"]), ranks=2)
    print("#### The 2D flow's pressure solve (410 × 256 cells, warm-started, rtol 1e-6, best "
          "of 5)\n")
    print("| solver | ms per solve | iterations | ms per iteration |")
    print("|---|---|---|---|")
    rows = [("one node, 2 threads, MG-PCG (the flow's)", one["mg"]),
            ("one node, 2 threads, IP-PCG", one["ip"]), ("2 ranks × 1 thread, IP-PCG", two["ip"])]
    for name, r in rows:
        print(f"| {name} | {1e3 * r['seconds']:.1f} | {r['iterations']} | "
              f"{1e3 * r['seconds'] / r['iterations']:.3f} |")


def worker(spec):
    if spec.get("task") == "tomo":
        tomo_worker(spec)
        return
    if spec.get("task") == "flow":
        flow_worker(spec)
        return
    import fieldray.poisson as P

    n, its = spec["n"], spec["iterations"]
    dom = P.Domain.box((n, n, n))
    b = np.random.default_rng(0).standard_normal((n, n, n))
    kw = dict(precond=spec["precond"], rtol=1e-30, maxiter=its)
    if spec["ranks"] is None:
        x, info = P.solve(b, dom, threads=spec["threads"], **kw)
        out = dict(seconds=info.seconds - info.setup_seconds, iterations=info.iterations,
                   sent=0)
    else:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
        sent = _count_sends(comm)
        comm.Barrier()
        x, info = P.solve(b, dom, comm=comm, overlap=spec["overlap"], **kw)
        per_rank = comm.allgather(sent[0])
        out = dict(seconds=info.seconds - info.setup_seconds, iterations=info.iterations,
                   sent=max(per_rank))
        if comm.rank != 0:
            return
    json.dump(out, open(spec["out"], "w"))


def _count_sends(comm):
    """Count the bytes this rank's halo exchanges send (wrapping
    ``Slabs.exchange_begin``) and its dot-product messages (8 B per value)."""
    from fieldray.distributed import poisson, slabs

    sent = [0]
    begin = slabs.Slabs.exchange_begin
    sum_rows = poisson._Iteration._sum_rows

    def counted_begin(self, planes, into=None):
        own = self.owned
        sent[0] += planes[own.start].nbytes * ((self.rank > 0) + (self.rank < self.size - 1))
        return begin(self, planes, into)

    def counted_sum_rows(self, *rows):
        sent[0] += 8 * len(rows)
        return sum_rows(self, *rows)

    slabs.Slabs.exchange_begin = counted_begin
    poisson._Iteration._sum_rows = counted_sum_rows
    return sent


def launch(spec, ranks=None, env=None):
    with tempfile.TemporaryDirectory(prefix="fieldray-dist-") as d:
        spec = dict(spec, out=os.path.join(d, "out.json"), ranks=ranks)
        sp = os.path.join(d, "spec.json")
        json.dump(spec, open(sp, "w"))
        cmd = [sys.executable, __file__, "--_worker", sp]
        if ranks is not None:
            cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
        p = subprocess.run(cmd, env={**os.environ, **MPI_ENV, **(env or {})},
                           capture_output=True, text=True)
        if p.returncode != 0:
            sys.stderr.write(p.stdout[-3000:] + p.stderr[-3000:])
            raise SystemExit(f"worker failed: {spec}")
        return json.load(open(spec["out"]))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="128,256")
    p.add_argument("--ranks", default="1,2,4")
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--tomo", action="store_true", help="the tomography section instead")
    p.add_argument("--flow", action="store_true", help="the 2D flow's pressure solve instead")
    p.add_argument("--tomo-size", type=int, default=96)
    p.add_argument("--tomo-views", type=int, default=48)
    p.add_argument("--tomo-iterations", type=int, default=6)
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._worker:
        worker(json.load(open(args._worker)))
        return
    from machine import describe

    if args.flow:
        print(f"Machine: `{describe()}`.")
        print(f"Command: `python benchmarks/distributed.py {shlex.join(sys.argv[1:])}` "
              f"({time.strftime('%Y-%m-%d')}).\n")
        flow_section()
        return
    if args.tomo:
        print(f"Machine: `{describe()}`.")
        print(f"Command: `python benchmarks/distributed.py {shlex.join(sys.argv[1:])}` "
              f"({time.strftime('%Y-%m-%d')}; ranks with "
              f"{' '.join(f'{k}={v}' for k, v in MPI_ENV.items())}).\n")
        t0 = time.perf_counter()
        tomo_section(args)
        print(f"\n({time.perf_counter() - t0:.0f} s)")
        return

    sizes = [int(s) for s in args.sizes.split(",")]
    ranks = [int(r) for r in args.ranks.split(",")]
    its = args.iterations
    print(f"Machine: `{describe()}`.")
    print(f"Command: `python benchmarks/distributed.py {shlex.join(sys.argv[1:])}` "
          f"({time.strftime('%Y-%m-%d')}; ranks with "
          f"{' '.join(f'{k}={v}' for k, v in MPI_ENV.items())}).\n")
    t0 = time.perf_counter()
    print("#### Table 8.2's layout: ms per PCG iteration (ns per unknown and iteration)\n")
    cols = [(pc, ov) for pc in ("none", "ip") for ov in (True, False)]
    print("| n³ | ranks | " + " | ".join(f"{'CG' if pc == 'none' else 'CG IP'}"
                                          f"{'' if ov else ' n.o.'}" for pc, ov in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    res = {}
    for n in sizes:
        for r in ranks:
            cells = []
            for pc, ov in cols:
                spec = dict(n=n, iterations=its, precond=pc, overlap=ov)
                out = launch(spec, ranks=r)
                res[(n, r, pc, ov)] = out
                per = out["seconds"] / out["iterations"]
                cells.append(f"{1e3 * per:.1f} ({1e9 * per / n ** 3:.2f})")
            print(f"| {n}³ | {r} | " + " | ".join(cells) + " |")
    print("\n#### Strong scaling: 2 ranks × 1 thread against one rank's solver\n")
    print("| n³ | precond | 1 thread ms/it | 2 threads ms/it | 2 ranks ms/it | 2 ranks / "
          "2 threads (speed) |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        for pc in ("none", "ip", "mg"):
            one = {t: launch(dict(n=n, iterations=its, precond=pc, overlap=True, threads=t),
                             env={"FIELDRAY_THREADS": str(t)}) for t in (1, 2)}
            per = {t: one[t]["seconds"] / one[t]["iterations"] for t in one}
            two = res.get((n, 2, pc, True)) or launch(
                dict(n=n, iterations=its, precond=pc, overlap=True), ranks=2)
            p2 = two["seconds"] / two["iterations"]
            print(f"| {n}³ | {pc} | {1e3 * per[1]:.1f} | {1e3 * per[2]:.1f} | {1e3 * p2:.1f} | "
                  f"**{per[2] / p2:.2f}** |")
    print("\n#### Bytes sent per iteration by the busiest rank, against Section 8.5's model\n")
    print("| n³ | ranks | measured KiB/it | model KiB/it (2 exchanges × neighbours × n² × 8 B) "
          "| cells per rank |")
    print("|---|---|---|---|---|")
    for n in sizes:
        for r in ranks:
            if r == 1:
                continue
            out = res[(n, r, "ip", True)]
            model = 2 * min(2, r - 1) * n * n * 8
            print(f"| {n}³ | {r} | {out['sent'] / out['iterations'] / 1024:.0f} | "
                  f"{model / 1024:.0f} | {n ** 3 // r} |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
