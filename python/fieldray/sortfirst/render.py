"""Sort-first parallel volume rendering over MPI (thesis ch. 6).

Each rank renders one region of the image. Per frame:

1. the regions are balanced (:mod:`.partition`): by the pixel cost of the
   current view (Moloney et al.: ray lengths through visible bricks, a SAT,
   the two-level split with the staged communication of Fig. 6.6), or by
   the previous frame's times;
2. each rank finds the bricks its region's frustum meets (:mod:`.frustum`),
   culls those its transfer function makes invisible (Section 6.4.1) and
   makes the others resident in its brick cache (:mod:`.cache`, LRU or
   proximity caching, Section 6.4.2) under its memory budget;
3. it assembles a *window*, the box of the bricks its frustum meets, from
   the resident bricks (culled ones filled with an invisible value), and
   renders its region with the render core, each ray keeping the whole
   volume's sample lattice (``domain=``): the pixels equal the one-rank
   image's;
4. the regions are gathered on rank 0 (the final gather).

Why a window and not a brick list in the core: every optical model, its
caches and its SIMD paths then work unchanged on bricks; the window of a
region's frustum is a small part of the volume, and its bytes are reported
with the cache's.

The illumination models (shadow, ao, ambient) build volume-wide light
caches, which every sample reads along light paths that leave any region's
frustum. The shadow model with one light is split in the light's image
space instead when the visible bricks do not fit a rank's budget (or when
asked, ``shadows="hybrid"``): hybrid partitioning, Section 6.5.2
(:mod:`.shadows`; early termination off, so the image equals the one-rank
image rendered without it). Otherwise each rank holds all visible bricks,
in a window of the whole volume, and renders its region from them
(performance scaling, not data scaling): their images equal the one-rank
image bit for bit.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..render import Renderer
from ..transfer import TransferFunction
from . import cache as _cache
from . import compositing as _comp
from . import frustum as _frustum
from . import partition as _partition
from . import shadows as _shadows
from . import window as _win

#: Models whose caches are volume-wide: each rank holds every visible brick.
GLOBAL_MODELS = ("shadow", "ao", "ambient")


class SortFirstError(RuntimeError):
    """A rank failed during a frame; every rank raises it, naming the rank."""


@dataclass
class FrameReport:
    """What one frame cost, per rank (lists indexed by rank)."""
    regions: list
    samples: list
    seconds: list
    misses: list
    precached: list
    resident_bytes: list
    window_bytes: list
    needed_bytes: list
    reads: list
    balance_bytes: list
    balance_seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def launched_ranks() -> int:
    """How many ranks ``mpiexec`` started this process among (1 when it was
    not started by mpiexec): read from the launcher's environment, so that
    a plain run never imports MPI."""
    for key in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "SLURM_NTASKS"):
        value = os.environ.get(key, "")
        if value.isdigit():
            return int(value)
    return 1


def world_comm():
    """MPI's world communicator, or a clear error without mpi4py."""
    if launched_ranks() > (os.cpu_count() or 1):
        # More ranks than cores (a laptop): MPICH's waiting ranks would spin
        # on the cores the working ones need. (Read when MPI starts.)
        os.environ.setdefault("MPIR_CVAR_ENABLE_HEAVY_YIELD", "1")
        os.environ.setdefault("MPIR_CVAR_POLLS_BEFORE_YIELD", "1")
    try:
        from mpi4py import MPI
    except ImportError:
        raise ImportError("sort-first rendering needs mpi4py and an MPI library: "
                          "pip install mpi4py mpich") from None
    return MPI.COMM_WORLD


def parse_bytes(text) -> int:
    """``"2GiB"``, ``"512MiB"``, ``"800MB"``, or a number of bytes."""
    if isinstance(text, (int, np.integer)):
        return int(text)
    s = str(text).strip()
    units = {"": 1, "b": 1, "kb": 1e3, "mb": 1e6, "gb": 1e9, "tb": 1e12,
             "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}
    num = s.rstrip("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ").strip()
    unit = s[len(num):].strip().lower()
    try:
        value = float(num)
    except ValueError:
        value = -1.0
    if unit not in units or not value > 0 or not math.isfinite(value):
        raise ValueError(f"memory_budget: expected a size such as 2GiB or 512MiB, got {text!r}")
    return int(value * units[unit])


def _report_death(rank: int) -> None:
    """A rank stopped by a signal says which rank it was before the launcher
    ends the others (which it does at once: they cannot report it). A rank
    killed outright (SIGKILL) cannot say it; the launcher names its PID."""
    import signal
    import sys
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def died(signum, frame):
        name = signal.Signals(signum).name
        sys.stderr.write(f"fieldray: rank {rank} (pid {os.getpid()}) stopped by {name}; "
                         f"mpiexec ends the other ranks\n")
        sys.stderr.flush()
        os._exit(128 + signum)

    for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGABRT):
        if signal.getsignal(s) in (signal.SIG_DFL, None):
            signal.signal(s, died)


def region_bricks(camera: Camera, region, width: int, height: int, lo, hi, wanted,
                  centres=None):
    """The bricks the frustum of ``region = (x0, y0, x1, y1)`` of a ``width ×
    height`` image needs: what :class:`SortFirst` makes resident on a rank
    each frame (and what Table 6.1 counts). Bricks are the boxes ``lo, hi``
    ``(nbz, nby, nbx, 3)``; ``wanted`` (bool over the brick grid) marks the
    bricks worth holding (the visible ones and the culled ones that are read
    all the same, :func:`.window.culled_fill`).

    Returns ``(in_frustum, keys, distances)``: the bricks the frustum meets
    (bool over the grid), the ``(bz, by, bx)`` keys of those ``wanted``
    marks, and, when ``centres`` ``(nbz, nby, nbx, 3)`` is given (proximity
    caching), ``{key: distance of the brick's centre to the region's cone}``
    over every ``wanted`` brick (only those are worth pre-caching), else
    ``None``."""
    planes = _frustum.region_planes(camera, region, width, height)
    in_frustum = _frustum.boxes_in_frustum(planes, lo, hi)
    keys = [tuple(int(v) for v in k) for k in np.argwhere(in_frustum & wanted)]
    distances = None
    if centres is not None:
        c = _frustum.cone(camera, region, width, height)
        d = _frustum.cone_distance(c, np.asarray(centres).reshape(-1, 3))
        flat = d.reshape(wanted.shape)
        distances = {(int(z), int(y), int(x)): float(flat[z, y, x])
                     for z, y, x in np.argwhere(wanted)}
    return in_frustum, keys, distances


class SortFirst:
    """Render a bricked volume with the ranks of ``comm`` (default: MPI's
    world), each rank one region of the image.

    ``source``: a :class:`fieldray.bricks.BrickStore`, a path to a bricked
    Zarr store, or a volume (bricked in memory, ``brick`` voxels). Options:
    ``memory_budget`` per rank (bytes or ``"2GiB"``): each rank holds only
    the bricks its region's view needs, within it (data scaling); ``None``
    (default): each rank holds every visible brick, in one window that
    serves every view (performance scaling, no redistribution);
    ``cache`` ``"proximity"`` (default) or ``"lru"``; ``precache`` (bricks
    pre-loaded per frame by proximity caching, under a budget); ``balance``
    ``"cost"`` (default) or ``"performance"``; ``cost_scale`` (pixels per
    cost sample); and every :class:`fieldray.Renderer` option.

    :meth:`render` returns the image on rank 0 and ``None`` elsewhere;
    :attr:`last` holds the frame's :class:`FrameReport` on every rank.
    """

    def __init__(self, source, tf=None, *, comm=None, memory_budget=None, cache="proximity",
                 precache: int = 8, balance: str = "cost", cost_scale: int = 4,
                 brick: int = 64, threads: int | None = None, shadows: str = "auto",
                 **options):
        from .. import bricks as _bricks

        self.comm = comm if comm is not None else world_comm()
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        self.store = _bricks.as_store(source, brick=brick)
        s = self.store
        if cache not in ("lru", "proximity"):
            raise ValueError(f"cache: expected 'lru' or 'proximity', got {cache!r}")
        if balance not in ("cost", "performance"):
            raise ValueError(f"balance: expected 'cost' or 'performance', got {balance!r}")
        if shadows not in ("auto", "hybrid", "replicate"):
            raise ValueError(f"shadows: expected 'auto', 'hybrid' or 'replicate', got "
                             f"{shadows!r}")
        self.balance = balance
        self.shadows = shadows
        self.cost_scale = int(cost_scale)
        self.threads = threads
        self.volume_info = s.volume  # shape, spacing, origin, range, bounds (no data)
        self.tf = TransferFunction.coerce(tf).resolve(self.volume_info)
        self.options = dict(options)
        self.model = self._model(self.options)
        every_brick = int(np.prod(s.nbricks)) * s.nbytes_brick
        budget = every_brick if memory_budget is None else parse_bytes(memory_budget)
        self.budget = budget
        self.visible = s.visible(self.tf)  # (nbz, nby, nbx)
        self.lo, self.hi = s.brick_boxes()  # world cell boxes (nbz, nby, nbx, 3)
        self.centres = (self.lo + self.hi) / 2
        self._fill_value, self._unsafe = self._fills()
        # Pre-caching fills a budget: without one it would load every brick.
        self._unbounded = memory_budget is None
        precache = int(precache) if memory_budget is not None and cache == "proximity" else 0
        self.cache = _cache.BrickCache(budget, self._load, policy=cache,
                                       precache=precache, nbytes=s.nbytes_brick)
        self.regions = None
        self._times = None
        self._renderer = None
        self._window_key = None
        self.last: FrameReport | None = None
        self._hybrid = _shadows.HybridShadows(self)
        self._check_same_everywhere()
        _report_death(self.rank)

    # -- set-up --------------------------------------------------------------

    def _check_same_everywhere(self) -> None:
        """Every rank must render the same thing: compare what each was given."""
        mine = (tuple(self.store.shape), str(self.store.dtype), self.store.brick,
                repr(sorted((k, repr(v)) for k, v in self.options.items())),
                self.tf.points.tobytes(), self.budget > 0, self.shadows)
        _win.check_same_everywhere(self.comm, mine, "sort-first")

    def _model(self, options: dict) -> str:
        """The optical model ``options`` ask for (``auto``: as Renderer picks)."""
        model = options.get("model", "auto")
        if model == "auto":
            model = "interval" if self.tf.intervals else "ea"
        return model

    def set_transfer_function(self, tf) -> None:
        """A new transfer function for the next frames (on every rank): the
        culling, the fill and the windows follow it; the bricks stay cached."""
        self.tf = TransferFunction.coerce(tf).resolve(self.volume_info)
        self.visible = self.store.visible(self.tf)
        self._fill_value, self._unsafe = self._fills()
        self._renderer, self._window_key = None, None

    def _hybrid_frame(self) -> bool:
        """Whether this frame's shadows are split in the light's image space
        (:mod:`.shadows`); a clear error when asked for and impossible."""
        if self.model != "shadow" or self.shadows == "replicate":
            return False
        why = _shadows.HybridShadows.supported(self._frame_options, *self.volume_info.bounds)
        if self.shadows == "hybrid":
            if why is not None:
                raise ValueError(f"shadows: 'hybrid' splits the light's image of one light "
                                 f"outside the volume, got {why}; use shadows='replicate'")
            return True
        if why is not None or self._unbounded:
            return False
        every = int((self.visible | self._unsafe).sum()) * self.store.nbytes_brick
        return every > self.budget

    def _fills(self):
        """The value culled bricks are filled with inside a window, and the
        culled bricks that must be read all the same (:func:`.window.culled_fill`)."""
        return _win.culled_fill(self.store, self.tf, self.visible)

    def _load(self, key):
        return self.store.read(*key)

    # -- one frame -------------------------------------------------------------

    def _partition(self, camera: Camera, width: int, height: int):
        """This frame's regions (the same on every rank) and the bytes this
        rank sent to compute them."""
        n = self.size
        if self.regions is None or self._size != (width, height):
            # First frame: equal areas in the two-level layout.
            cw, ch = (math.ceil(width / self.cost_scale), math.ceil(height / self.cost_scale))
            regions_c = _partition.split(np.ones((ch, cw)), n)
            self.regions = _partition.scale_regions(regions_c, self.cost_scale, width, height)
            self._size = (width, height)
            self._times = None
        if self.balance == "performance":
            if self._times is not None:
                self.regions = _partition.performance_split(self.regions, self._times,
                                                            width, height)
            return self.regions, 0
        sc = self.cost_scale
        x0, y0, x1, y1 = self.regions[self.rank]
        mine_c = (x0 // sc, y0 // sc, math.ceil(x1 / sc), math.ceil(y1 / sc))
        cw, ch = math.ceil(width / sc), math.ceil(height / sc)
        weight = self.visible.astype(np.float64)
        cost = _partition.pixel_cost(camera, width, height, (x0, y0, x1, y1),
                                     self.lo, self.hi, weight, scale=sc,
                                     voxel=min(self.store.spacing))
        sat = _partition.summed_area(cost)
        regions_c, sent = _partition.split_distributed(self.comm, mine_c, sat, (ch, cw), n)
        self.regions = _partition.scale_regions(regions_c, sc, width, height)
        return self.regions, sent

    def _needed(self, camera: Camera, region, width: int, height: int):
        """:func:`region_bricks` for this rank's region (every brick for the
        models with volume-wide caches)."""
        wanted = self.visible | self._unsafe
        proximity = self.cache.policy == "proximity"
        # Every visible brick, every frame: for the models with volume-wide
        # caches, and without a budget (each rank may hold all of them: one
        # window serves every view, performance scaling without data
        # scaling, the thesis's Fig. 6.2 path without redistribution).
        if self.model in GLOBAL_MODELS or self._unbounded:
            every = np.ones(self.visible.shape, dtype=bool)
            keys = [tuple(int(v) for v in k) for k in np.argwhere(wanted)]
            return every, keys, {k: 0.0 for k in keys} if proximity else None
        return region_bricks(camera, region, width, height, self.lo, self.hi, wanted,
                             self.centres if proximity else None)

    def _window(self, in_frustum: np.ndarray):
        """The window over the bricks ``in_frustum`` meets: a Volume of the box
        of those bricks plus the apron, visible bricks copied from the cache,
        the rest filled. ``None`` if the frustum meets no visible brick."""
        s = self.store
        need = in_frustum & (self.visible | self._unsafe)
        if not need.any():
            return None, 0
        # The box of the bricks to draw, with their apron: rays enter it
        # through culled bricks, whose samples (the apron's, and those a
        # step or less outside it) are invisible in the whole volume too.
        # A step longer than the apron could reach further: then the box of
        # every brick the frustum meets.
        step = float(self._frame_options.get("step", 0.5))
        v0, v1 = _win.voxel_box(s, need if step <= s.apron else in_frustum)
        if self.model in GLOBAL_MODELS:
            # Light caches over the whole volume's box, as on one rank.
            v0, v1 = np.zeros(3, int), np.array(s.shape) - 1
        key = (v0, v1, need)
        if self._window_key is not None:
            # The last window serves while it holds this frustum's box and
            # bricks (a camera moving a little, a partition shifting a row).
            o0, o1, oneed = self._window_key
            if (v0 >= o0).all() and (v1 <= o1).all() and not (need & ~oneed).any():
                return self._renderer, self._window_bytes
        volume = _win.assemble_window(s, self.cache.get, need, v0, v1, self._fill_value)
        self._renderer = Renderer(volume, self.tf, threads=self.threads)
        self._window_key = key
        self._window_bytes = volume.array.nbytes
        return self._renderer, self._window_bytes

    def _local(self, camera: Camera, width: int, height: int):
        """This rank's part: load, assemble, render. Returns (pixels, stats)."""
        region = self.regions[self.rank]
        t0 = time.perf_counter()
        in_frustum, keys, distances = self._needed(camera, region, width, height)
        reads0 = self.store.reads
        cstats = self.cache.frame(keys, distances)
        renderer, wbytes = self._window(in_frustum)
        x0, y0, x1, y1 = region
        if renderer is None:
            # No visible brick in view: the background, premultiplied.
            pm = _comp.premultiplied_background(self._frame_options.get("background",
                                                                        (0, 0, 0, 0)))
            pixels = np.broadcast_to(pm, (y1 - y0, x1 - x0, 4)).copy()
            samples = 0
        else:
            pixels = renderer.render(camera, (width, height), region=region,
                                     domain=(self.store.origin, self.store.shape),
                                     **self._frame_options)
            samples = int(renderer.tile_costs["samples"].sum())
        local = dict(samples=samples, seconds=time.perf_counter() - t0,
                     misses=cstats.misses, precached=cstats.precached,
                     resident_bytes=cstats.resident_bytes, window_bytes=wbytes,
                     needed_bytes=len(keys) * self.store.nbytes_brick,
                     reads=self.store.reads - reads0)
        return pixels, local

    def render(self, camera: Camera, size=(512, 512), **overrides) -> np.ndarray | None:
        """Render one frame with every rank (every rank calls it, with the same
        arguments); the image on rank 0. ``overrides``: Renderer options for
        this frame."""
        from .._checks import size2

        width, height = size2(size)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera: expected a fieldray.Camera, got {type(camera).__name__}")
        self._frame_options = {**self.options, **overrides}
        self.model = self._model(self._frame_options)
        if self._hybrid_frame():
            image, local, strips, extra = self._hybrid.render(camera, width, height,
                                                             self._frame_options)
            self._report(local, strips, 0.0, extra)
            return image
        tb = time.perf_counter()
        regions, sent = self._partition(camera, width, height)
        balance_seconds = time.perf_counter() - tb
        error = None
        try:
            pixels, local = self._local(camera, width, height)
        except Exception as e:  # reported by every rank below, then raised
            error, pixels, local = e, None, None
        _win.raise_if_any_failed(self.comm, error, SortFirstError)
        self._report(dict(local, balance_bytes=sent), regions, balance_seconds)
        return self._gather(pixels, regions, width, height)

    def _report(self, local: dict, regions, balance_seconds: float, extra=None) -> None:
        """Every rank's statistics of the frame into :attr:`last`."""
        everyone = self.comm.allgather(local)
        self._times = [e["seconds"] for e in everyone]
        self.last = FrameReport(regions=list(regions), balance_seconds=balance_seconds,
                               extra=extra or {},
                               **{k: [e[k] for e in everyone] for k in
                                  ("samples", "seconds", "misses", "precached",
                                   "resident_bytes", "window_bytes", "needed_bytes", "reads",
                                   "balance_bytes")})

    def _gather(self, pixels, regions, width, height):
        """The final gather: every region's pixels to rank 0."""
        parts = self.comm.gather(pixels, root=0)
        if self.rank != 0:
            return None
        return _comp.final_image(zip(regions, parts, strict=True), width, height)
