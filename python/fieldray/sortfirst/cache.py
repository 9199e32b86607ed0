"""Brick caching for sort-first rendering (thesis ch. 6.4.2, Table 6.1): a
render unit keeps the bricks its frustum needs within a memory budget,
evicting the least recently used ones (LRU) or the ones farthest from its
frustum (proximity), and with proximity caching pre-loads a few bricks near
the frustum on every frame so that loading does not come in spurts."""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..camera import Camera

POLICIES = ("lru", "proximity")


@dataclass(frozen=True)
class FrameStats:
    """What one :meth:`BrickCache.frame` did: bricks loaded because the
    frame needs them (``misses``), loaded ahead (``precached``), dropped
    (``evicted``), the bytes resident after it and the most resident at any
    time during it."""

    misses: int
    precached: int
    evicted: int
    resident_bytes: int
    peak_bytes: int


class BrickCache:
    """``BrickCache(capacity_bytes, loader, policy="lru", precache=0,
    nbytes=None)``: bricks ``loader(key) -> ndarray`` kept within
    ``capacity_bytes``. A brick counts ``nbytes`` bytes (an int for every
    brick, a callable ``key -> int``, or ``None``: the loaded array's
    ``nbytes``). ``policy="proximity"`` evicts the bricks farthest from the
    frustum and pre-caches up to ``precache`` bricks per frame."""

    def __init__(self, capacity_bytes: int, loader, policy: str = "lru", precache: int = 0,
                 nbytes=None):
        cap = int(capacity_bytes)
        if cap != capacity_bytes or cap < 0:
            raise ValueError(f"capacity_bytes: expected an integer >= 0, got {capacity_bytes!r}")
        if not callable(loader):
            raise TypeError(f"loader: expected a callable key -> ndarray, got "
                            f"{type(loader).__name__}")
        if policy not in POLICIES:
            raise ValueError(f"policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
        pre = int(precache)
        if pre != precache or pre < 0:
            raise ValueError(f"precache: expected an integer >= 0, got {precache!r}")
        if pre and policy != "proximity":
            raise ValueError("precache: only policy='proximity' pre-caches bricks")
        if nbytes is not None and not callable(nbytes):
            size = int(nbytes)
            if size != nbytes or size < 1:
                raise ValueError(f"nbytes: expected a positive integer, a callable or None, "
                                 f"got {nbytes!r}")
            if size > cap:
                raise MemoryError(_budget_message(cap, size, "one brick"))
        self.capacity = cap
        self.policy = policy
        self.precache = pre
        self._loader = loader
        self._nbytes = nbytes
        # key -> (array, bytes); in LRU order (least recent first) for "lru".
        self._resident: OrderedDict = OrderedDict()
        self._bytes = 0

    @property
    def resident_bytes(self) -> int:
        return self._bytes

    def __contains__(self, key) -> bool:
        return key in self._resident

    def __len__(self) -> int:
        return len(self._resident)

    def keys(self) -> list:
        return list(self._resident)

    def get(self, key) -> np.ndarray:
        """A resident brick's data (``KeyError`` if it is not resident)."""
        try:
            return self._resident[key][0]
        except KeyError:
            raise KeyError(f"key: brick {key!r} is not resident; list it in frame()'s "
                           f"needed_keys") from None

    def _size(self, key, array=None) -> int | None:
        if self._nbytes is None:
            return None if array is None else int(array.nbytes)
        if callable(self._nbytes):
            return int(self._nbytes(key))
        return int(self._nbytes)

    def frame(self, needed_keys, distances=None) -> FrameStats:
        """Make every brick in ``needed_keys`` resident. ``distances``
        (``{key: distance to the frustum's cone}``, see
        :func:`~fieldray.sortfirst.frustum.cone_distance`; required for
        ``policy="proximity"``) rank the bricks to evict (farthest first;
        resident bricks without one are farthest) and to pre-cache (nearest
        first, among bricks not needed this frame). A brick needed this
        frame is never evicted. ``MemoryError`` if they do not all fit."""
        needed = list(dict.fromkeys(needed_keys))
        need_set = set(needed)
        if self.policy == "proximity" and distances is None:
            raise ValueError("distances: policy='proximity' needs {key: distance} per frame")
        dist = distances or {}
        if any(math.isnan(d) for d in dist.values()):
            raise ValueError("distances: expected numbers, got NaN")
        known = [self._size(k) for k in needed]
        if all(s is not None for s in known) and sum(known) > self.capacity:
            raise MemoryError(_budget_message(self.capacity, sum(known),
                                              f"the {len(needed)} bricks this frame needs"))
        peak = self._bytes
        evicted = 0

        def farthest_first():
            """Resident bricks that may go, in the order they should."""
            spare = [k for k in self._resident if k not in need_set]
            if self.policy == "proximity":
                spare.sort(key=lambda k: -dist.get(k, math.inf))
            return spare

        # Hits first, so that LRU order puts every needed brick last.
        for k in needed:
            if k in self._resident:
                self._resident.move_to_end(k)
        victims = None
        misses = 0
        for k in needed:
            if k in self._resident:
                continue
            array = self._loader(k)
            size = self._size(k, array)
            if victims is None:
                victims = farthest_first()
            while self._bytes + size > self.capacity and victims:
                self._drop(victims.pop(0))
                evicted += 1
            if self._bytes + size > self.capacity:
                what, total = ("one brick", size) if size > self.capacity else \
                    ("the bricks this frame needs (so far)", self._bytes + size)
                raise MemoryError(_budget_message(self.capacity, total, what))
            self._add(k, array, size)
            misses += 1
            peak = max(peak, self._bytes)

        precached = 0
        if self.precache:
            # Nearest first; a brick is loaded only in place of farther ones.
            cand = [k for k in dist if k not in need_set and k not in self._resident]
            cd = np.fromiter((dist[k] for k in cand), np.float64, len(cand))
            victims = farthest_first()
            for j in np.argsort(cd, kind="stable"):
                d, k = cd[j], cand[j]
                if precached == self.precache:
                    break
                size = self._size(k)
                array = None
                if size is None:
                    array = self._loader(k)
                    size = self._size(k, array)
                free = self.capacity - self._bytes
                i, gain = 0, 0
                while free + gain < size and i < len(victims) \
                        and dist.get(victims[i], math.inf) > d:
                    gain += self._resident[victims[i]][1]
                    i += 1
                if free + gain < size:
                    break  # nothing farther is left to make room
                for v in victims[:i]:
                    self._drop(v)
                evicted += i
                victims = victims[i:]
                self._add(k, self._loader(k) if array is None else array, size)
                precached += 1
                peak = max(peak, self._bytes)
        return FrameStats(misses, precached, evicted, self._bytes, peak)

    def _add(self, key, array, size):
        self._resident[key] = (array, size)
        self._bytes += size

    def _drop(self, key):
        self._bytes -= self._resident.pop(key)[1]


def _budget_message(capacity, need, what):
    return (f"--memory-budget: {capacity} bytes cannot hold {what} ({need} bytes); "
            f"give at least {need} bytes per rank, or use more ranks or smaller bricks")


def frames_above(misses_per_frame, threshold) -> float:
    """Table 6.1's metric: the share (0..1) of frames whose cache misses
    exceed ``threshold``."""
    m = np.asarray(misses_per_frame)
    if m.ndim != 1 or m.size == 0:
        raise ValueError("misses_per_frame: expected a non-empty sequence of counts")
    return float(np.mean(m > threshold))


def _smoothstep(t):
    return t * t * (3.0 - 2.0 * t)


def recorded_path(bounds, frames: int = 120, seed: int = 0, *, fov: float = 30.0) -> list:
    """A deterministic camera animation exploring the volume of ``bounds =
    (lo, hi)`` (world), as a user would (Table 6.1): rotation, zooming in,
    panning, then rotating while zooming partly out. Key poses (drawn from
    ``seed``) are joined by smoothsteps, so consecutive frames are coherent.
    Returns ``frames`` :class:`fieldray.Camera`\\ s."""
    n = int(frames)
    if n != frames or n < 2:
        raise ValueError(f"frames: expected an integer >= 2, got {frames!r}")
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
        raise ValueError(f"bounds: expected (lo, hi), two 3-vectors with lo < hi, got {bounds!r}")
    rng = np.random.default_rng(seed)
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    az0, el0 = rng.uniform(0, 360), rng.uniform(10, 30)
    az1 = az0 + rng.uniform(60, 100)
    el2, zoom = el0 + rng.uniform(-10, 10), rng.uniform(2.5, 3.5)
    a = rng.uniform(0, 2 * math.pi)
    pan = rng.uniform(0.25, 0.4) * np.array([math.cos(a), math.sin(a)])  # of the radius
    # (azimuth, elevation, zoom, pan right, pan up) at the phase boundaries.
    keys = np.array([
        [az0, el0, 1.0, 0.0, 0.0],
        [az1, el0, 1.0, 0.0, 0.0],                              # rotation
        [az1 + 10, el2, zoom, 0.0, 0.0],                        # zoom in
        [az1 + 10, el2, zoom, pan[0], pan[1]],                  # pan
        [az1 + rng.uniform(-110, -70), el0, 0.6 * zoom, 0.5 * pan[0], 0.0],  # both
    ])
    dist0 = 1.02 * radius / math.sin(math.radians(fov) / 2)
    cams = []
    for i in range(n):
        s = i / (n - 1) * (len(keys) - 1)
        j = min(int(s), len(keys) - 2)
        az, el, z, pr, pu = keys[j] + _smoothstep(s - j) * (keys[j + 1] - keys[j])
        a, e = math.radians(az), math.radians(el)
        d = np.array([math.cos(e) * math.sin(a), -math.cos(e) * math.cos(a), math.sin(e)])
        right = np.array([math.cos(a), math.sin(a), 0.0])
        target = centre + radius * (pr * right + pu * np.array([0.0, 0.0, 1.0]))
        cams.append(Camera(target + dist0 / z * d, target, (0.0, 0.0, 1.0), fov=fov))
    return cams
