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
  ≥ 0.85 of the two-thread speed at 256³ for IP);
- the bytes each rank sends per iteration against Section 8.5's model: two
  halo exchanges of one n² plane each way (n² · 8 B · 2 · 2 per inner rank)
  plus the allgathers of the dot products, against the n³/N cells a rank
  computes on.

Every case runs in its own mpiexec (or plain) process. Ranks beyond the
cores (4 on a 2-core laptop) count for the message volume, not for time.

    python benchmarks/distributed.py [--sizes 128,256] [--ranks 1,2,4]
                                     [--iterations 30]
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


def worker(spec):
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
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._worker:
        worker(json.load(open(args._worker)))
        return
    from machine import describe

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
        for pc in ("none", "ip"):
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
