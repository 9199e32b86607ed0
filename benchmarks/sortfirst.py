"""Benchmark: sort-first parallel volume rendering (thesis ch. 6, issue 18).

Sections (all of them when none is named), each printing a Markdown table for
benchmarks/RESULTS.md:

  --table61   Table 6.1: LRU vs proximity caching, share of the frames of a
              recorded exploration whose cache misses exceed the threshold
              (= proximity's pre-cache limit), 9 and 16 render units, a
              per-unit memory budget below the volume. Counts only: nothing
              is rendered, no brick is read.
  --table62   Table 6.2: cost-based vs performance-based load balancing,
              0 / 2 / 4 frames of the recorded path skipped, mean +- std over
              frames of (slowest - fastest rank), in ray samples and seconds
              (SortFirst under mpiexec -n RANKS).
  --scaling   Frame time of SortFirst on 1 rank x 1 thread, 1 x 2 threads,
              2 ranks x 1 thread, and of the plain one-process
              fieldray.Renderer (2 threads, the whole volume loaded densely:
              what a user would pick) on the same frames; memory per rank for
              N = 1, 2, 4; and where a SortFirst frame's time goes.
  --sortlast  Sort-first vs sort-last (fieldray.sortfirst.sortlast.SortLast,
              if it exists): frame time and bytes sent on 2 and 4 ranks, high
              and low opacity, over an axial rotation.
  --shadows   The shadow model on 1, 2 and 4 ranks: hybrid partitioning of
              the light's image (Section 6.5.2) against every rank holding
              every visible brick ("replicate"): bricks each rank needs, its
              window, the first frame (loads, transmittance cache) and the
              next frames of an axial rotation, and the largest difference
              between the two images (early termination off in both).

Data: a smooth procedural field with empty regions (Marschner-Lobb inside a
sphere, 0 outside: the cube's corners are culled), uint8, n^3, bricked at
--brick, written once to --data (default benchmarks/data/, ignored by git)
and reused. Two transfer functions: "high" (opaque above 0.5, isosurface-
like: visibility culling pays) and "low" (thin and cloud-like).

    python benchmarks/sortfirst.py --quick          # 256^3, bricks of 32: ~1 min
    python benchmarks/sortfirst.py                  # 1024^3, bricks of 64, 1024^2 px
    python benchmarks/sortfirst.py --table62 --ranks 9 --frames62 90 --size 1448

The full run is estimated from the quick one (not measured) at roughly an
hour on 2 cores, most of it Table 6.2 (16 ranks, ~180 frames), and up to
~15 GiB with 16 ranks (per rank: its window, the box of the bricks its
frustum meets, plus its brick cache); writing the 1024^3 store once takes a
minute or two and ~1 GiB of memory.

Timings under oversubscription (more ranks than cores) mean little: the
ray samples each rank takes are the fair measure of load balance there.
MPI ranks run with FIELDRAY_THREADS=1 (unless a section says otherwise) and
MPICH told to sleep while it waits (MPIR_CVAR_ENABLE_HEAVY_YIELD=1,
MPIR_CVAR_POLLS_BEFORE_YIELD=1): MPICH busy-polls by default, and a rank
that waits in a collective then takes the cores from the ranks that work.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

FULL = dict(n=1024, brick=64, size=1024, frames61=120, frames62=60, ranks=16, frames=6,
            sl_frames=8, budget62=0.5)
QUICK = dict(n=256, brick=32, size=256, frames61=60, frames62=21, ranks=4, frames=4,
             sl_frames=4)

#: What MPI ranks run with (see the module's notes).
MPI_ENV = {"FIELDRAY_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MPIR_CVAR_ENABLE_HEAVY_YIELD": "1", "MPIR_CVAR_POLLS_BEFORE_YIELD": "1"}

SECTIONS = ("table61", "table62", "scaling", "sortlast", "shadows")

#: Degrees per frame of the sort-first vs sort-last rotation.
ROTATION = 4.0

#: Render options shared by every renderer here.
RENDER = dict(step=0.5, early_termination=0.98)


# -- data ---------------------------------------------------------------------------------

def field(n: int):
    """Slab generator of the benchmark field: Marschner-Lobb (values in
    [0, 1]) times a smooth taper to 0 between radius 0.85 and 0.95 of the
    [-1, 1]^3 cube, as uint8."""
    import fieldray as fr

    ml = fr.datasets.marschner_lobb_slabs(n, dtype=np.float32)
    c = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    plane = c[None, :, None] ** 2 + c[None, None, :] ** 2
    step = max(1, (1 << 20) // (n * n))

    def f(z0, z1):
        out = np.empty((z1 - z0, n, n), np.uint8)
        for a in range(z0, z1, step):
            b = min(a + step, z1)
            r = np.sqrt(plane + c[a:b, None, None] ** 2)
            t = np.clip((0.95 - r) / 0.10, 0.0, 1.0)
            out[a - z0:b - z0] = np.rint(ml(a, b) * (t * t * (3 - 2 * t)) * 255)
        return out

    f.shape, f.dtype, f.spacing, f.origin = (n, n, n), np.dtype(np.uint8), ml.spacing, ml.origin
    return f


def store_path(data: str, n: int, brick: int) -> str:
    return os.path.join(data, f"ml-sphere-{n}-b{brick}.zarr")


def ensure_data(data: str, n: int, brick: int):
    """The bricked store, written on first use."""
    from fieldray import bricks

    path = store_path(data, n, brick)
    if bricks.is_bricked(path):
        s = bricks.BrickStore(path)
        if s.shape == (n, n, n) and s.brick == brick:
            return s, None
    os.makedirs(data, exist_ok=True)
    t0 = time.perf_counter()
    s = bricks.write_bricked(field(n), path, brick=brick, plain=False, overwrite=True)
    return s, time.perf_counter() - t0


def transfer(kind: str):
    """'high': opaque above 0.5 (isosurface-like); 'low': a thin cloud."""
    import fieldray as fr

    if kind == "high":
        pts = [(0.0, .9, .85, .7, 0.0), (0.46, .9, .85, .7, 0.0), (0.52, .9, .8, .6, 400.0),
               (1.0, .9, .7, .5, 400.0)]
    elif kind == "low":
        pts = [(0.0, .2, .3, .9, 0.0), (0.3, .2, .3, .9, 0.0), (0.5, .3, .9, .4, 3.0),
               (0.75, 1.0, .5, .1, 6.0), (1.0, 1.0, .45, .1, 6.0)]
    else:
        raise ValueError(f"tf: expected 'high' or 'low', got {kind!r}")
    return fr.TransferFunction(pts, normalized=True, name=kind)


def budget_for(store, tf_name: str, share: float):
    """A per-rank memory budget of ``share`` of the bricks a rank may hold
    (the visible ones and the culled ones read all the same), and that count."""
    from fieldray.sortfirst.window import culled_fill

    tf = transfer(tf_name).resolve(store.volume)
    visible = store.visible(tf)
    _, unsafe = culled_fill(store, tf, visible)
    wanted = visible | unsafe
    return max(1, int(share * wanted.sum())) * store.nbytes_brick, int(wanted.sum())


# -- Table 6.1 (serial, counts) ------------------------------------------------------------

def table61(store, tf_name, args):
    from fieldray.sortfirst import (
        BrickCache,
        frames_above,
        pixel_cost,
        recorded_path,
        scale_regions,
        split,
    )
    from fieldray.sortfirst.render import region_bricks
    from fieldray.sortfirst.window import culled_fill

    tf = transfer(tf_name).resolve(store.volume)
    visible = store.visible(tf)
    _, unsafe = culled_fill(store, tf, visible)
    wanted = visible | unsafe
    lo, hi = store.brick_boxes()
    centres = (lo + hi) / 2
    nb = store.nbytes_brick
    budget, _ = budget_for(store, tf_name, args.budget_share)
    w = h = args.size
    sc = args.cost_scale61
    units = (9, 16)
    thresholds = (2, 4, 6, 8, 10)
    cams = recorded_path(store.bounds, args.frames61, seed=args.seed)

    def noload(key):
        return None  # nominal bytes: nothing is read

    caches = {n: [{"lru": BrickCache(budget, noload, "lru", nbytes=nb),
                   **{t: BrickCache(budget, noload, "proximity", t, nbytes=nb)
                      for t in thresholds}} for _ in range(n)] for n in units}
    misses = {n: {k: [[] for _ in range(n)] for k in ("lru", *thresholds)} for n in units}
    needed = {n: [] for n in units}
    t0 = time.perf_counter()
    weight = visible.astype(np.float64)
    for cam in cams:
        cost = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, scale=sc,
                          voxel=min(store.spacing))
        for n in units:
            for u, region in enumerate(scale_regions(split(cost, n), sc, w, h)):
                _, keys, dist = region_bricks(cam, region, w, h, lo, hi, wanted, centres)
                needed[n].append(len(keys))
                for k, cache in caches[n][u].items():
                    try:
                        s = cache.frame(keys, dist if cache.policy == "proximity" else None)
                    except MemoryError as e:
                        raise SystemExit(f"table61: {e} (raise --budget-share)") from None
                    misses[n][k][u].append(s.misses)
    seconds = time.perf_counter() - t0

    print("\n### Table 6.1: LRU vs proximity caching\n")
    print(f"{store.shape[0]}^3 uint8, bricks of {store.brick}^3 ({store.side}^3 stored, "
          f"{nb / 2**10:.0f} KiB), {int(wanted.sum())} of {visible.size} bricks visible with "
          f"the '{tf_name}' transfer function ({wanted.sum() * nb / 2**20:.0f} MiB); budget "
          f"per unit {budget / 2**20:.0f} MiB ({args.budget_share:.0%} of the visible "
          f"bricks); recorded_path (rotation, zoom, pan), {len(cams)} frames, seed "
          f"{args.seed}; regions from split(pixel_cost) at {w}x{h}, cost scale {sc}; the "
          f"first frame (cold cache) counts. Threshold = proximity's pre-cache limit per "
          f"frame. ({seconds:.0f} s)\n")
    print("| threshold | 9 units LRU | 9 units proximity | 16 units LRU | 16 units proximity |")
    print("|---|---|---|---|---|")
    for t in thresholds:
        cells = []
        for n in units:
            for k in ("lru", t):
                cells.append(np.mean([frames_above(m, t) for m in misses[n][k]]))
        print(f"| {t} | " + " | ".join(f"{100 * c:.1f}%" for c in cells) + " |")
    for n in units:
        lru = np.array(misses[n]["lru"])
        print(f"\n{n} units: bricks needed per unit and frame {np.mean(needed[n]):.0f} mean, "
              f"{np.max(needed[n])} max; LRU misses per unit and frame {lru.mean():.2f} mean "
              f"(frames after the first {lru[:, 1:].mean():.2f}), {lru.max()} max.", end="")
    print()


# -- MPI workers ----------------------------------------------------------------------------

T: dict = defaultdict(float)  # seconds per phase, this rank, running totals
PEAK = {"cache": 0}


def _timed(fn, name):
    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            T[name] += time.perf_counter() - t0
    return wrapper


def instrument(sf):
    """Time SortFirst's phases on this rank (wrappers around the functions
    its frame calls; they cost microseconds)."""
    import fieldray.sortfirst.partition as sfp
    import fieldray.sortfirst.render as sfr
    import fieldray.sortfirst.window as sfw

    if not getattr(sfp.pixel_cost, "_timed", False):
        sfp.pixel_cost = _timed(sfp.pixel_cost, "pixel cost")
        sfp.pixel_cost._timed = True
        sfw.assemble_window = _timed(sfw.assemble_window, "window assembly")

        class TimedRenderer(sfr.Renderer):
            def __init__(self, *a, **k):
                t0 = time.perf_counter()
                super().__init__(*a, **k)
                T["Renderer()"] += time.perf_counter() - t0

            def render(self, *a, **k):
                t0 = time.perf_counter()
                try:
                    return super().render(*a, **k)
                finally:
                    T["render core"] += time.perf_counter() - t0

        sfr.Renderer = TimedRenderer
    sf._needed = _timed(sf._needed, "frustum + cone")
    frame = sf.cache.frame

    def cache_frame(*a, **k):
        t0 = time.perf_counter()
        try:
            s = frame(*a, **k)
            PEAK["cache"] = max(PEAK["cache"], s.peak_bytes)
            return s
        finally:
            T["brick cache (reads)"] += time.perf_counter() - t0
    sf.cache.frame = cache_frame


PHASES = ("pixel cost", "split (SAT, 2 allgathers)", "frustum + cone", "brick cache (reads)",
          "window assembly", "Renderer()", "render core", "other Python",
          "gather, collectives, waiting")


def timed_frame(sf, comm, cam, size):
    """Render one frame; this rank's phase seconds and the frame's wall time
    (the slowest rank's)."""
    before = dict(T)
    comm.Barrier()
    t0 = time.perf_counter()
    sf.render(cam, (size, size))
    wall = time.perf_counter() - t0
    d = {k: T[k] - before.get(k, 0.0) for k in T}
    last = sf.last
    me = sf.rank
    local = last.seconds[me]
    d["split (SAT, 2 allgathers)"] = last.balance_seconds - d.get("pixel cost", 0.0)
    inner = sum(d.get(k, 0.0) for k in ("frustum + cone", "brick cache (reads)",
                                         "window assembly", "Renderer()", "render core"))
    d["other Python"] = local - inner
    d["gather, collectives, waiting"] = wall - last.balance_seconds - local
    walls = comm.allgather(wall)
    return d, max(walls)


def work_balance(spec, comm):
    from fieldray.bricks import BrickStore
    from fieldray.sortfirst import SortFirst, recorded_path

    store = BrickStore(spec["store"])
    tf = transfer(spec["tf"])
    cams = recorded_path(store.bounds, spec["frames"], seed=spec["seed"])
    out = {}
    for balance in ("cost", "performance"):
        for skip in (0, 2, 4):
            sf = SortFirst(store, tf, comm=comm, balance=balance,
                           memory_budget=spec["budget"], **RENDER)
            samples, seconds, render = [], [], []
            instrument(sf)
            for i, cam in enumerate(cams[::skip + 1]):
                r0 = T["render core"]
                sf.render(cam, (spec["size"], spec["size"]))
                r = comm.allgather(T["render core"] - r0)
                if i:  # the first frame loads every brick and starts from equal areas
                    samples.append(sf.last.samples)
                    seconds.append(sf.last.seconds)
                    render.append(r)
            out[f"{balance}/{skip}"] = dict(samples=samples, seconds=seconds, render=render)
    return out


def work_frames(spec, comm):
    from fieldray.bricks import BrickStore
    from fieldray.sortfirst import SortFirst, recorded_path

    store = BrickStore(spec["store"])
    sf = SortFirst(store, transfer(spec["tf"]), comm=comm, memory_budget=spec.get("budget"),
                   cache=spec.get("cache", "proximity"), **RENDER)
    instrument(sf)
    cams = recorded_path(store.bounds, spec["path"], seed=spec["seed"])[:spec["frames"] + 1]
    phases, walls, resident, window, samples, needed = [], [], 0, 0, [], 0
    for i, cam in enumerate(cams):
        d, wall = timed_frame(sf, comm, cam, spec["size"])
        resident = max(resident, sf.last.resident_bytes[sf.rank])
        window = max(window, sf.last.window_bytes[sf.rank])
        needed = max(needed, sf.last.needed_bytes[sf.rank])
        if i:  # the first frame warms up (loads every brick it needs)
            phases.append(d)
            walls.append(wall)
            samples.append(sum(sf.last.samples))
    # The last frame's render again on the same renderer (its lazy caches built).
    again = None
    if sf._renderer is not None:
        region = sf.regions[sf.rank]
        t0 = time.perf_counter()
        sf._renderer.render(cams[-1], (spec["size"],) * 2, region=region,
                            domain=(store.origin, store.shape), **sf.options)
        again = (time.perf_counter() - t0, phases[-1].get("render core", 0.0)) if phases \
            else None
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    everyone = comm.allgather(dict(phases=phases, resident=resident, window=window, needed=needed,
                                   peak_cache=PEAK["cache"], rss=rss, again=again))
    return dict(walls=walls, samples=samples, ranks=everyone, reads=store.reads)


def work_dense(spec):
    import fieldray as fr
    from fieldray.bricks import BrickStore
    from fieldray.sortfirst import recorded_path

    store = BrickStore(spec["store"])
    t0 = time.perf_counter()
    vol = store.to_volume()
    load = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = fr.Renderer(vol, transfer(spec["tf"]), threads=spec["threads"], **RENDER)
    build = time.perf_counter() - t0
    cams = recorded_path(store.bounds, spec["path"], seed=spec["seed"])[:spec["frames"] + 1]
    walls, samples = [], []
    for i, cam in enumerate(cams):
        t0 = time.perf_counter()
        r.render(cam, (spec["size"],) * 2)
        if i:
            walls.append(time.perf_counter() - t0)
            samples.append(int(r.tile_costs["samples"].sum()))
    return dict(walls=walls, samples=samples, load=load, build=build,
                rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)


def work_sortlast(spec, comm):
    import fieldray as fr
    from fieldray.bricks import BrickStore
    from fieldray.sortfirst import SortFirst
    from fieldray.sortfirst.sortlast import SortLast

    store = BrickStore(spec["store"])
    size = (spec["size"],) * 2
    cams = [fr.Camera.orbit(store.volume, 30 + ROTATION * i, 15)
            for i in range(spec["frames"] + 1)]  # about the z axis
    out = {}
    for tf_name in ("high", "low"):
        tf = transfer(tf_name)
        for kind in ("sort-first", "sort-last"):
            comm.Barrier()
            t0 = time.perf_counter()
            reads0 = store.reads
            if kind == "sort-first":
                r = SortFirst(store, tf, comm=comm, model="ea", **RENDER)
            else:
                r = SortLast(store, tf, comm=comm, model="ea", **RENDER)
            comm.Barrier()
            setup = time.perf_counter() - t0
            setup_reads = sum(comm.allgather(store.reads - reads0))
            walls, sent, reads, samples = [], [], [], []
            for i, cam in enumerate(cams):
                reads0 = store.reads
                comm.Barrier()
                t0 = time.perf_counter()
                r.render(cam, size)
                wall = max(comm.allgather(time.perf_counter() - t0))
                last = r.last
                if kind == "sort-first":
                    px = sum((x1 - x0) * (y1 - y0) * 16 for j, (x0, y0, x1, y1)
                             in enumerate(last.regions) if j != 0)
                    b = sum(last.balance_bytes) + px
                else:
                    b = sum(last.bytes_sent) + sum(last.gather_bytes)
                n_reads = sum(comm.allgather(store.reads - reads0))
                if i:
                    walls.append(wall)
                    sent.append(b)
                    reads.append(n_reads)
                    samples.append(sum(last.samples))
            out[f"{tf_name}/{kind}"] = dict(walls=walls, sent=sent, reads=reads, setup=setup,
                                            setup_reads=setup_reads, samples=samples)
    return out


def work_shadows(spec, comm):
    import fieldray as fr
    from fieldray.bricks import BrickStore
    from fieldray.sortfirst import SortFirst

    store = BrickStore(spec["store"])
    size = (spec["size"],) * 2
    tf = transfer(spec["tf"])
    cams = [fr.Camera.orbit(store.volume, 30 + ROTATION * i, 15)
            for i in range(spec["frames"] + 1)]
    light = fr.DirectionalLight(tuple(spec["light"]))
    sf = SortFirst(store, tf, comm=comm, shadows=spec["mode"], model="shadow", lights=[light],
                   step=RENDER["step"], early_termination=1.0)
    walls, needed, window = [], 0, 0
    for cam in cams:
        comm.Barrier()
        t0 = time.perf_counter()
        img = sf.render(cam, size)
        walls.append(max(comm.allgather(time.perf_counter() - t0)))
        needed = max(needed, sf.last.needed_bytes[sf.rank])
        window = max(window, sf.last.window_bytes[sf.rank])
    if comm.rank == 0:
        np.save(spec["image"], img)  # the last frame, for the driver's comparison
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return dict(walls=walls, needed=max(comm.allgather(needed)),
                window=max(comm.allgather(window)), reads=max(comm.allgather(store.reads)),
                rss=max(comm.allgather(rss)))


def worker(spec_path):
    spec = json.load(open(spec_path))
    task = spec["task"]
    if task == "dense":
        result = work_dense(spec)
        json.dump(result, open(spec["out"], "w"))
        return
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    result = {"balance": work_balance, "frames": work_frames, "sortlast": work_sortlast,
              "shadows": work_shadows}[task](spec, comm)
    if comm.rank == 0:
        json.dump(result, open(spec["out"], "w"))


# -- driver ---------------------------------------------------------------------------------

def launch(spec, ranks=None, env=None):
    """Run a worker (under mpiexec -n ranks, or alone) and return its result."""
    with tempfile.TemporaryDirectory(prefix="fieldray-bench-") as d:
        spec = dict(spec, out=os.path.join(d, "out.json"))
        sp = os.path.join(d, "spec.json")
        json.dump(spec, open(sp, "w"))
        cmd = [sys.executable, __file__, "--_worker", sp]
        if ranks is not None:
            cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
        full_env = {**os.environ, **MPI_ENV, **(env or {})}
        p = subprocess.run(cmd, env=full_env, capture_output=True, text=True)
        if p.returncode != 0:
            sys.stderr.write(p.stdout[-4000:] + p.stderr[-4000:])
            raise SystemExit(f"worker {spec['task']} on {ranks} rank(s) failed "
                             f"(exit {p.returncode})")
        return json.load(open(spec["out"]))


def mean_std(values):
    v = np.asarray(values, np.float64)
    return float(v.mean()), float(v.std())


def table62(store, args):
    from fieldray.sortfirst import imbalance_summary

    budget = None
    if args.budget62 is not None:
        budget, _ = budget_for(store, args.tf, args.budget62)
    spec = dict(task="balance", store=store.path, tf=args.tf, frames=args.frames62,
                seed=args.seed, size=args.size, budget=budget)
    t0 = time.perf_counter()
    res = launch(spec, ranks=args.ranks)
    seconds = time.perf_counter() - t0
    print("\n### Table 6.2: cost-based vs performance-based load balancing\n")
    print(f"SortFirst under `mpiexec -n {args.ranks}` (FIELDRAY_THREADS=1), {store.shape[0]}^3, "
          f"bricks of {store.brick}, '{args.tf}' transfer function, {args.size}x{args.size} "
          f"pixels, step 0.5, early termination 0.98, proximity caching, "
          + ("no budget; " if budget is None else f"budget {budget / 2**20:.0f} MiB per rank "
             f"({args.budget62:.0%} of the visible bricks); ") +
          f"recorded_path of {args.frames62} frames (seed {args.seed}), every (k+1)-th "
          f"frame for k skipped; the first frame of each run (all bricks loaded, equal "
          f"areas) left out. Deviation = slowest - fastest rank per frame, mean +- std over "
          f"frames: in ray samples (`last.samples`: the fair measure when ranks share "
          f"cores), in seconds of each rank's part of the frame (`last.seconds`: loading, "
          f"window, render; what the performance heuristic balances) and of the render "
          f"core alone. {os.cpu_count()} cores for {args.ranks} ranks: the seconds are "
          f"those of an oversubscribed machine. ({seconds:.0f} s)\n")
    print("| frames skipped | frames | performance-based, Msamples | cost-based, Msamples | "
          "performance-based, ms | cost-based, ms | performance-based, render ms | "
          "cost-based, render ms |")
    print("|---|---|---|---|---|---|---|---|")
    for skip in (0, 2, 4):
        p, c = res[f"performance/{skip}"], res[f"cost/{skip}"]
        cells = []
        for key, unit in (("samples", 1e-6), ("seconds", 1e3), ("render", 1e3)):
            for r in (p, c):
                m, s = imbalance_summary(np.asarray(r[key], np.float64) * unit)
                cells.append(f"{m:.3g} ± {s:.2g}" if unit == 1e-6 else f"{m:.0f} ± {s:.0f}")
        print(f"| {skip} | {len(c['samples'])} | " + " | ".join(cells) + " |")
    per_rank = np.mean([np.mean(r) for r in res["cost/0"]["samples"]])
    print(f"\nMean samples per rank and frame: {per_rank / 1e6:.3g} M (cost-based, 0 skipped).")


def fmt_bytes(b):
    return f"{b / 2**20:.0f}"


def scaling(store, args):
    base = dict(store=store.path, tf=args.tf, path=args.frames62, seed=args.seed,
                size=args.size, frames=args.frames)
    t0 = time.perf_counter()
    runs = {
        "1 rank × 1 thread": (1, {"FIELDRAY_THREADS": "1"}),
        "1 rank × 2 threads": (1, {"FIELDRAY_THREADS": "2"}),
        "2 ranks × 1 thread": (2, {"FIELDRAY_THREADS": "1"}),
        "4 ranks × 1 thread": (4, {"FIELDRAY_THREADS": "1"}),
    }
    res = {k: launch(dict(base, task="frames"), ranks=n, env=env)
           for k, (n, env) in runs.items()}
    dense = launch(dict(base, task="dense", threads=2), env={"FIELDRAY_THREADS": "2"})
    seconds = time.perf_counter() - t0

    med = {k: statistics.median(r["walls"]) for k, r in res.items()}
    dmed = statistics.median(dense["walls"])
    print("\n### Scaling: SortFirst on 1 and 2 ranks vs one Renderer\n")
    print(f"{store.shape[0]}^3 uint8, bricks of {store.brick}, '{args.tf}' transfer function, "
          f"{args.size}x{args.size} pixels, step 0.5, early termination 0.98; the first "
          f"{args.frames + 1} frames of recorded_path({args.frames62}, seed {args.seed}) (the "
          f"rotation), the first a warm-up, the median of the other {args.frames}. SortFirst: "
          f"cost balancing, proximity caching, no budget, `mpiexec -n N` with "
          f"FIELDRAY_THREADS as given; frame = slowest rank from a barrier to the gather. "
          f"Renderer: `fieldray.Renderer(store.to_volume(), tf, threads=2)` (dense volume "
          f"loaded in {dense['load']:.1f} s, Renderer built in {dense['build']:.2f} s, "
          f"neither in the frame time). ({seconds:.0f} s)\n")
    print("| renderer | frame s (median) | Msamples/frame | Msamples/s |")
    print("|---|---|---|---|")
    for k, r in res.items():
        ms = statistics.median(r["samples"]) / 1e6
        print(f"| SortFirst, {k} | {med[k]:.3f} | {ms:.2f} | {ms / med[k]:.1f} |")
    ms = statistics.median(dense["samples"]) / 1e6
    print(f"| fieldray.Renderer, 2 threads, dense | {dmed:.3f} | {ms:.2f} | {ms / dmed:.1f} |")
    ratio = med["1 rank × 2 threads"] / med["2 ranks × 1 thread"]
    core = {}
    for k, r in res.items():
        # The slowest rank's render core, per frame, median over the frames.
        per = zip(*[[p.get("render core", 0.0) for p in rank["phases"]]
                    for rank in r["ranks"]], strict=True)
        core[k] = statistics.median(max(f) for f in per)
    core_ratio = core["1 rank × 2 threads"] / core["2 ranks × 1 thread"]
    print(f"\n**2 ranks / (1 rank × 2 threads)** (speed, = t(1×2) / t(2×1)): **{ratio:.2f}** "
          f"(goal ≥ 0.85); the render core alone (slowest rank): {core_ratio:.2f}. SortFirst "
          f"1 rank × 2 threads / Renderer (speed): {dmed / med['1 rank × 2 threads']:.2f}.")

    print("\n#### Memory per rank (max over ranks, peaks over the frames)\n")
    print("| N | peak brick cache MiB | window MiB | peak RSS MiB | bricks read |")
    print("|---|---|---|---|---|")
    for k in ("1 rank × 1 thread", "2 ranks × 1 thread", "4 ranks × 1 thread"):
        rk = res[k]["ranks"]
        print(f"| {len(rk)} | {fmt_bytes(max(r['peak_cache'] for r in rk))} | "
              f"{fmt_bytes(max(r['window'] for r in rk))} | "
              f"{fmt_bytes(max(r['rss'] for r in rk))} | {res[k]['reads']} |")
    print(f"| Renderer (dense) | – | {fmt_bytes(np.prod(store.shape) * store.dtype.itemsize)} "
          f"(the volume) | {fmt_bytes(dense['rss'])} | {np.prod(store.nbricks)} |")
    print(f"\n(bricks read: by rank 0's process; the volume has "
          f"{np.prod(store.nbricks)} bricks of {store.nbytes_brick / 2**10:.0f} KiB.)")

    # Data scaling: with a budget each rank holds only what its view needs.
    visible = int(store.visible(transfer(args.tf)).sum()) * store.nbytes_brick
    scaled = {n: launch(dict(base, task="frames", budget=visible, cache="lru"), ranks=n,
                        env={"FIELDRAY_THREADS": "1"}) for n in (1, 2, 4)}
    print(f"\n#### Data scaling: the same frames with a budget (LRU, {visible / 2**20:.0f} MiB, "
          f"the visible bricks), each rank holding what its region's view needs\n")
    print("| N | frame s (median) | bricks needed per frame MiB | window MiB | peak RSS MiB |")
    print("|---|---|---|---|---|")
    for n, r in scaled.items():
        rk = r["ranks"]
        print(f"| {n} | {statistics.median(r['walls']):.3f} | "
              f"{fmt_bytes(max(x['needed'] for x in rk))} | "
              f"{fmt_bytes(max(x['window'] for x in rk))} | "
              f"{fmt_bytes(max(x['rss'] for x in rk))} |")

    print(f"\n#### Where a SortFirst frame's time goes (ms per frame, mean over ranks and "
          f"the {args.frames} timed frames; share of the frame)\n")
    print("| phase | " + " | ".join(res) + " |")
    print("|---|" + "---|" * len(res))
    table = {}
    for k, r in res.items():
        ph = [p for rank in r["ranks"] for p in rank["phases"]]
        table[k] = {name: np.mean([p.get(name, 0.0) for p in ph]) for name in PHASES}
    for name in PHASES:
        cells = [f"{1e3 * table[k][name]:.1f} ({100 * table[k][name] / med[k]:.0f}%)"
                 for k in res]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("| **frame (median)** | " + " | ".join(f"{1e3 * med[k]:.1f}" for k in res) + " |")
    notes = []
    for k, r in res.items():
        ag = [rank["again"] for rank in r["ranks"] if rank["again"]]
        if ag:
            a, b = np.mean([x[0] for x in ag]), np.mean([x[1] for x in ag])
            notes.append(f"{k}: {1e3 * b:.1f} ms on the frame's fresh Renderer, "
                         f"{1e3 * a:.1f} ms again on it")
    print("\nThe last frame's render core again on the same Renderer (its lazy caches "
          "built): " + "; ".join(notes) + ".")


def sortlast(store, args):
    try:
        from fieldray.sortfirst.sortlast import SortLast  # noqa: F401
    except Exception as e:  # missing, or not importable yet
        print(f"\n### Sort-first vs sort-last\n\nfieldray.sortfirst.sortlast.SortLast is "
              f"missing ({type(e).__name__}: {e}); section skipped.")
        return
    base = dict(task="sortlast", store=store.path, size=args.size, frames=args.sl_frames)
    t0 = time.perf_counter()
    res = {n: launch(base, ranks=n) for n in (2, 4)}
    seconds = time.perf_counter() - t0
    print("\n### Sort-first vs sort-last\n")
    print(f"{store.shape[0]}^3 uint8, bricks of {store.brick}, {args.size}x{args.size} "
          f"pixels, EA, step 0.5, early termination 0.98 for both (sort-last: within each "
          f"rank's box); an axial rotation ({ROTATION:g}° per frame, elevation 15°), "
          f"{args.sl_frames} timed frames after a warm-up, median. SortFirst: cost "
          f"balancing, proximity caching, no budget (culled bricks never read); SortLast: "
          f"static k-d split, direct send, each rank reads its bricks once when it is made "
          f"('set-up'). Bytes sent per frame, all ranks: SortFirst the cost SAT pieces plus "
          f"the final gather of the regions; SortLast the compositing messages plus the "
          f"final gather. FIELDRAY_THREADS=1 per rank on {os.cpu_count()} cores. "
          f"({seconds:.0f} s)\n")
    print("| ranks | TF | method | frame s (median) | Msamples/frame | MiB sent/frame | "
          "bricks read/frame | set-up s (bricks read) |")
    print("|---|---|---|---|---|---|---|---|")
    for n, r in res.items():
        for tf_name in ("high", "low"):
            for kind in ("sort-first", "sort-last"):
                x = r[f"{tf_name}/{kind}"]
                print(f"| {n} | {tf_name} | {kind} | {statistics.median(x['walls']):.3f} | "
                      f"{statistics.median(x['samples']) / 1e6:.2f} | "
                      f"{np.mean(x['sent']) / 2**20:.2f} | {np.mean(x['reads']):.1f} | "
                      f"{x['setup']:.2f} ({x['setup_reads']}) |")


def shadows(store, args):
    light = (0.35, 0.61, -0.71)  # the default light, across the brick grid
    base = dict(task="shadows", store=store.path, size=args.size, frames=args.sl_frames,
                tf=args.tf, light=light)
    t0 = time.perf_counter()
    res, diff = {}, {}
    with tempfile.TemporaryDirectory(prefix="fieldray-shadows-") as d:
        for n in (1, 2, 4):
            res[n] = {}
            for mode in ("replicate", "hybrid"):
                spec = dict(base, mode=mode, image=os.path.join(d, f"{n}-{mode}.npy"))
                res[n][mode] = launch(spec, ranks=n)
            a, b = (np.load(os.path.join(d, f"{n}-{m}.npy")) for m in ("replicate", "hybrid"))
            diff[n] = float(np.abs(a - b).max())
    seconds = time.perf_counter() - t0
    visible = int(store.visible(transfer(args.tf)).sum())
    print("\n### Shadows with hybrid partitioning (Section 6.5.2)\n")
    print(f"{store.shape[0]}^3 uint8, bricks of {store.brick} ({visible} visible under "
          f"'{args.tf}'), {args.size}x{args.size} pixels, the shadow model with one directional "
          f"light {light}, step {RENDER['step']}, cache scale 0.5, early termination off in "
          f"both modes; an axial rotation ({ROTATION:g}° per frame), the first frame (bricks "
          f"read, transmittance cache built) and the median of the next {args.sl_frames}. "
          f"'replicate': every rank holds every visible brick and renders its region of the "
          f"image; 'hybrid': the light's image split across ranks, each rank its piece of the "
          f"volume, partial images composited by direct send. Bytes: the most any rank "
          f"held; each mode and rank count its own `mpiexec` run. FIELDRAY_THREADS=1 per rank "
          f"on {os.cpu_count()} cores. ({seconds:.0f} s)\n")
    print("| ranks | mode | bricks needed MiB | window MiB | bricks read | peak RSS MiB | "
          "first frame s | frame s (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for n, r in res.items():
        for mode in ("replicate", "hybrid"):
            x = r[mode]
            print(f"| {n} | {mode} | {fmt_bytes(x['needed'])} | {fmt_bytes(x['window'])} | "
                  f"{x['reads']} | {fmt_bytes(x['rss'])} | {x['walls'][0]:.2f} | "
                  f"{statistics.median(x['walls'][1:]):.3f} |")
    print("\nLargest difference hybrid − replicate (last frame): " +
          ", ".join(f"{n} ranks {d:.1e}" for n, d in diff.items()) + ".")
    path = figure_6_8(store, args, light)
    print(f"\nFig. 6.8's analogue (two units' partial images and their composite): "
          f"`{path.relative_to(HERE.parent)}`.")


def figure_6_8(store, args, light):
    """The partial images of two pieces of the light's image and their
    composite (one process, the core's ``own=`` as each rank renders it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import fieldray as fr
    from fieldray.image import to_srgb8
    from fieldray.sortfirst import shadows as sh

    vol = store.to_volume()
    tf = transfer(args.tf)
    r = fr.Renderer(vol, tf, model="shadow", lights=[fr.DirectionalLight(light)],
                    step=RENDER["step"], early_termination=1.0)
    lo, hi = vol.bounds
    view = sh.light_view(fr.DirectionalLight(light), lo, hi)
    b_lo, b_hi = store.brick_boxes()
    regions = sh.light_regions(view, b_lo, b_hi, store.visible(tf.resolve(vol)), 2)
    pieces = [sh.piece(view, reg) for reg in regions]
    cam = fr.Camera.orbit(vol, 60, 20)
    size = (args.size, args.size)
    full = (0, 0, *size)
    parts = {i: (full, r.render(cam, size, own=p)) for i, p in enumerate(pieces)}
    out = sh.composite_by_entry(parts, full, pieces, cam, *size, np.asarray(lo),
                                np.asarray(hi))
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.3))
    titles = ["(a) unit 1: its piece of the light's frustum",
              "(b) unit 2", "(c) composited in each ray's order"]
    for ax, img, title in zip(axes, [parts[0][1], parts[1][1], out], titles, strict=True):
        over_black = np.concatenate([img[..., :3], np.ones_like(img[..., :1])], axis=-1)
        ax.imshow(to_srgb8(over_black, tone="filmic"))
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.suptitle(f"Hybrid partitioning for shadows (thesis Fig. 6.8): {store.shape[0]}^3, "
                 f"light {light}", fontsize=11)
    fig.tight_layout()
    path = HERE / "shadows_fig6_8.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="256^3, bricks of 32, 256^2 pixels, few frames, 4 ranks (~1 min)")
    for s in SECTIONS:
        p.add_argument(f"--{s}", action="store_true", help=f"run the {s} section")
    p.add_argument("--data", default=str(HERE / "data"), help="cache folder of the store")
    p.add_argument("--n", type=int, help="volume side (1024; quick 256)")
    p.add_argument("--brick", type=int, help="brick side in cells (64; quick 32)")
    p.add_argument("--size", type=int, help="image side in pixels (1024; quick 256)")
    p.add_argument("--frames61", type=int, help="recorded path frames for Table 6.1 (120)")
    p.add_argument("--frames62", type=int,
                   help="recorded path frames for Table 6.2 (60; quick 21)")
    p.add_argument("--ranks", type=int, help="ranks for Table 6.2 (16; quick 4)")
    p.add_argument("--frames", type=int, help="timed frames for --scaling (6; quick 4)")
    p.add_argument("--sl-frames", type=int, help="timed frames for --sortlast (8; quick 4)")
    p.add_argument("--tf", default="low", choices=("low", "high"),
                   help="transfer function of Tables 6.1, 6.2 and --scaling")
    p.add_argument("--budget-share", type=float, default=0.5,
                   help="Table 6.1's budget per unit, share of the visible bricks (0.5)")
    p.add_argument("--budget62", type=float, metavar="SHARE",
                   help="Table 6.2's budget per rank, share of the visible bricks (0.5; "
                   "quick: none, as --scaling and --sortlast: 4 ranks need more)")
    p.add_argument("--cost-scale61", type=int, default=8,
                   help="pixels per cost sample of Table 6.1's split (8; SortFirst's is 4)")
    p.add_argument("--seed", type=int, default=0, help="recorded_path's seed")
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._worker:
        worker(args._worker)
        return
    for k, v in (QUICK if args.quick else FULL).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    from machine import describe

    sections = [s for s in SECTIONS if getattr(args, s)] or list(SECTIONS)
    print(f"Machine: `{describe()}`.")
    print(f"Command: `python benchmarks/sortfirst.py {shlex.join(sys.argv[1:])}`"
          f" ({time.strftime('%Y-%m-%d')}; MPI ranks with "
          f"{' '.join(f'{k}={v}' for k, v in MPI_ENV.items())}).")
    store, written = ensure_data(args.data, args.n, args.brick)
    print(f"Data: `{store.path}` ({store.shape[0]}^3 uint8, bricks of {store.brick}, "
          f"{np.prod(store.nbricks)} bricks, {store.nbytes_disk / 2**20:.0f} MiB on disk; "
          + (f"written in {written:.1f} s" if written is not None else "reused") + ").")
    for name in ("high", "low"):
        vis = store.visible(transfer(name))
        print(f"Transfer function '{name}': {int(vis.sum())} of {vis.size} bricks visible.")
    sys.stdout.flush()
    t0 = time.perf_counter()
    for s in sections:
        {"table61": lambda: table61(store, args.tf, args), "table62": lambda: table62(store, args),
         "scaling": lambda: scaling(store, args), "sortlast": lambda: sortlast(store, args),
         "shadows": lambda: shadows(store, args)}[s]()
        sys.stdout.flush()
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
