"""Benchmark: fieldray's matrix-free PCG against SciPy's CG and PyAMG.

3D 7-point Poisson problem with zero Dirichlet boundary on n³ unknowns
(``Domain.box``; the same matrix as ``pyamg.gallery.poisson``), right-hand
sides ``ones`` and ``random`` (standard normal, seed 0), stopping at
``‖b − Ax‖ ≤ 1e-6 ‖b‖`` on the true residual (checked after every solve).
Every case runs in its own process, so peak memory is its own.

Columns: ``assemble`` builds the operator (the CSR matrix for SciPy/PyAMG, the
cell-type domain for fieldray, not counted in ``total``); ``setup`` is the
preconditioner/hierarchy setup; ``total = setup + solve``. ``ns/unk/it`` is
solve time per unknown per iteration; ``bound`` is the fused PCG iteration's
minimum memory traffic (11 float64 vector streams + 2 code bytes = 90 B per
unknown) at this machine's measured 2-thread STREAM-triad bandwidth.

    python benchmarks/poisson.py [--sizes 64,128,256] [--rhs ones,random]
                                 [--timeout 600] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time

import numpy as np

BYTES_PER_UNKNOWN = 11 * 8 + 2

METHODS = {
    "fieldray cg": ("fieldray", "none"),
    "fieldray cg-jacobi": ("fieldray", "jacobi"),
    "fieldray cg-ip": ("fieldray", "ip"),
    "fieldray cg-ip (1 thread)": ("fieldray1", "ip"),
    "fieldray pcg-mg": ("fieldray", "mg"),
    "scipy cg": ("scipy", "none"),
    "scipy cg-jacobi": ("scipy", "jacobi"),
    "pyamg sa": ("pyamg", None),
    "pyamg sa-pcg": ("pyamg", "cg"),
}


def triad_bandwidth(threads: int = 2, n: int = 1 << 24, reps: int = 5) -> float:
    """GB/s of a STREAM-like triad c = a + 2b on `threads` NumPy threads
    (NumPy releases the GIL in ufuncs); 5 nominal streams per element."""
    arrs = [(np.ones(n), np.ones(n), np.empty(n)) for _ in range(threads)]

    def work(a, b, c):
        np.multiply(b, 2.0, out=c)
        np.add(a, c, out=c)

    best = float("inf")
    for _ in range(reps):
        ts = [threading.Thread(target=work, args=x) for x in arrs]
        t0 = time.perf_counter()
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        best = min(best, time.perf_counter() - t0)
    return threads * 5 * 8 * n / best / 1e9


def rss_mb() -> float:
    """Peak resident memory of this process in MB. VmHWM, not ru_maxrss: the
    latter survives exec, so a worker would inherit its parent's peak."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rhs_of(kind: str, n: int) -> np.ndarray:
    if kind == "ones":
        return np.ones((n, n, n))
    return np.random.default_rng(0).standard_normal((n, n, n))


def worker(method: str, n: int, rhs: str) -> dict:
    lib, variant = METHODS[method]
    b3 = rhs_of(rhs, n)
    base = rss_mb()
    out = {"method": method, "n": n, "rhs": rhs}
    rtol = 1e-6
    if lib.startswith("fieldray"):
        import fieldray.poisson as P

        t0 = time.perf_counter()
        dom = P.Domain.box((n, n, n))
        out["assemble"] = time.perf_counter() - t0
        _, info = P.solve(b3, dom, precond=variant, rtol=rtol, maxiter=20000,
                          threads=1 if lib == "fieldray1" else None)
        out.update(setup=info.setup_seconds, solve=info.seconds - info.setup_seconds,
                   iterations=info.iterations, relres=info.relative_residual,
                   converged=info.converged)
    else:
        import pyamg
        import scipy.sparse.linalg as spla

        b = b3.reshape(-1)
        t0 = time.perf_counter()
        a = pyamg.gallery.poisson((n, n, n), format="csr")
        out["assemble"] = time.perf_counter() - t0
        count = [0]
        if lib == "scipy":
            t0 = time.perf_counter()
            m = None
            if variant == "jacobi":
                m = spla.aslinearoperator(
                    __import__("scipy.sparse", fromlist=["diags"]).diags(1.0 / a.diagonal()))
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            x, _ = spla.cg(a, b, rtol=rtol, M=m, maxiter=20000,
                           callback=lambda xk: count.__setitem__(0, count[0] + 1))
            solve = time.perf_counter() - t0
            its = count[0]
        else:
            t0 = time.perf_counter()
            ml = pyamg.smoothed_aggregation_solver(a)
            setup = time.perf_counter() - t0
            res: list[float] = []
            t0 = time.perf_counter()
            x = ml.solve(b, tol=rtol, accel=variant, maxiter=2000, residuals=res)
            solve = time.perf_counter() - t0
            its = len(res) - 1
        relres = float(np.linalg.norm(b - a @ x) / np.linalg.norm(b))
        out.update(setup=setup, solve=solve, iterations=its, relres=relres,
                   converged=relres <= rtol * (1 + 1e-9))
    out["total"] = out["setup"] + out["solve"]
    out["peak_mb"] = rss_mb() - base
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="64,128,256")
    ap.add_argument("--rhs", default="ones,random")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case")
    ap.add_argument("--json", default=None, help="also write the rows as JSON")
    ap.add_argument("--worker", nargs=3, metavar=("METHOD", "N", "RHS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]), args.worker[2])))
        return 0

    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    bw = triad_bandwidth()
    print(f"2-thread triad bandwidth: {bw:.1f} GB/s; fused-PCG bound "
          f"{BYTES_PER_UNKNOWN / bw:.2f} ns per unknown per iteration", flush=True)
    rows = []
    methods = args.methods.split(",")
    for n in (int(s) for s in args.sizes.split(",")):
        for rhs in args.rhs.split(","):
            for method in methods:
                cmd = [sys.executable, __file__, "--worker", method, str(n), rhs]
                try:
                    p = subprocess.run(cmd, capture_output=True, text=True, env=env,
                                       timeout=args.timeout)
                    row = json.loads(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 \
                        else {"method": method, "n": n, "rhs": rhs,
                              "error": p.stderr.strip().splitlines()[-1][:80]}
                except subprocess.TimeoutExpired:
                    row = {"method": method, "n": n, "rhs": rhs,
                           "error": f"over {args.timeout:.0f} s"}
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    print(table(rows, bw))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"bandwidth_gbs": bw, "rows": rows}, f, indent=1)
    return 0


def table(rows, bw) -> str:
    lines = ["| n³ | rhs | method | iters | assemble s | setup s | solve s | total s | "
             "vs scipy cg | ns/unk/it | × bound | peak MB | rel. residual |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    bound = BYTES_PER_UNKNOWN / bw
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['n']} | {r['rhs']} | {r['method']} | {r['error']} |"
                         + " |" * 9)
            continue
        ref = next((q for q in rows if q["n"] == r["n"] and q["rhs"] == r["rhs"]
                    and q["method"] == "scipy cg" and "error" not in q), None)
        speed = f"{ref['total'] / r['total']:.1f}×" if ref else "–"
        per = r["solve"] / max(r["iterations"], 1) / r["n"] ** 3 * 1e9
        two = r["method"].startswith("fieldray cg") and "1 thread" not in r["method"]
        over = f"{per / bound:.2f}" if two else ""
        lines.append(
            f"| {r['n']} | {r['rhs']} | {r['method']} | {r['iterations']} | "
            f"{r['assemble']:.2f} | {r['setup']:.2f} | {r['solve']:.2f} | {r['total']:.2f} | "
            f"{speed} | {per:.2f} | {over} | {r['peak_mb']:.0f} | {r['relres']:.1e}"
            f"{'' if r['converged'] else ' (not converged)'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
