"""Brick caching for sort-first rendering (thesis ch. 6.4.2, Table 6.1):
LRU and proximity eviction on small hand-checked cases, the memory budget,
and Table 6.1's finding on a recorded exploration of a 1024³ volume."""

import numpy as np
import pytest

import fieldray as fr
from fieldray.sortfirst import (
    BrickCache,
    boxes_in_frustum,
    cone,
    cone_distance,
    frames_above,
    pixel_cost,
    recorded_path,
    region_planes,
    scale_regions,
    split,
)


def loader(key):
    return np.full(1, key)


def test_lru_evicts_the_least_recently_used_brick():
    c = BrickCache(30, loader, nbytes=10)
    s = c.frame([1, 2, 3])
    assert (s.misses, s.evicted, s.resident_bytes, s.peak_bytes) == (3, 0, 30, 30)
    s = c.frame([4])  # 1 is the oldest
    assert (s.misses, s.evicted) == (1, 1) and sorted(c.keys()) == [2, 3, 4]
    s = c.frame([2, 5])  # 2 is a hit and becomes recent; 3 goes
    assert (s.misses, s.evicted) == (1, 1) and sorted(c.keys()) == [2, 4, 5]
    assert c.frame([2, 4, 5]).misses == 0
    assert c.get(5)[0] == 5
    with pytest.raises(KeyError, match="not resident"):
        c.get(1)


def test_proximity_evicts_the_farthest_and_precaches_the_nearest():
    c = BrickCache(30, loader, policy="proximity", precache=2, nbytes=10)
    s = c.frame([1], {1: 0.0, 2: 1.0, 3: 2.0, 4: 3.0, 5: 4.0})
    assert (s.misses, s.precached, s.evicted) == (1, 2, 0) and sorted(c.keys()) == [1, 2, 3]
    # 4 is needed: 1 (farthest now) goes. Then 5 is pre-cached in place of 2,
    # which is farther; 1 is not, as nothing left is farther than it.
    s = c.frame([4], {4: 0.0, 3: 1.0, 2: 5.0, 1: 6.0, 5: 0.5})
    assert (s.misses, s.precached, s.evicted) == (1, 1, 2) and sorted(c.keys()) == [3, 4, 5]
    # Needed bricks stay even when they are the farthest ones.
    s = c.frame([3, 4], {3: 9.0, 4: 8.0, 5: 7.0, 6: -1.0})
    assert (s.precached, s.evicted) == (1, 1) and sorted(c.keys()) == [3, 4, 6]


def test_the_budget_is_never_exceeded_and_too_small_budgets_say_so():
    with pytest.raises(MemoryError, match=r"--memory-budget: 5 bytes cannot hold one brick "
                                          r"\(10 bytes\)"):
        BrickCache(5, loader, nbytes=10)
    c = BrickCache(50, lambda k: np.zeros(100, np.uint8))  # bytes from the arrays
    with pytest.raises(MemoryError, match=r"--memory-budget.*one brick \(100 bytes\)"):
        c.frame([0])
    c = BrickCache(30, loader, nbytes=10)
    with pytest.raises(MemoryError, match=r"--memory-budget: 30 bytes.*4 bricks.*\(40 bytes\)"):
        c.frame([1, 2, 3, 4])
    rng = np.random.default_rng(0)
    c = BrickCache(100, loader, policy="proximity", precache=3, nbytes=lambda k: 5 + k % 7)
    for _ in range(200):
        keys = rng.choice(60, 6, replace=False).tolist()
        s = c.frame(keys, {k: float(rng.normal()) for k in range(60)})
        assert s.peak_bytes <= 100 and s.resident_bytes <= 100 and s.precached <= 3
        assert all(k in c for k in keys)


def test_bad_arguments():
    with pytest.raises(ValueError, match="policy"):
        BrickCache(10, loader, policy="fifo")
    with pytest.raises(ValueError, match="precache: only policy='proximity'"):
        BrickCache(10, loader, precache=2)
    with pytest.raises(TypeError, match="loader"):
        BrickCache(10, None)
    with pytest.raises(ValueError, match="distances"):
        BrickCache(10, loader, policy="proximity", nbytes=1).frame([1])
    with pytest.raises(ValueError, match="misses_per_frame"):
        frames_above([], 2)
    assert frames_above([0, 3, 5, 2], 2) == 0.5


def test_recorded_path_rotates_zooms_and_pans_smoothly():
    bounds = ((0, 0, 0), (10, 20, 30))
    path = recorded_path(bounds, 120, seed=3)
    assert len(path) == 120 and all(isinstance(c, fr.Camera) for c in path)
    again = recorded_path(bounds, 120, seed=3)
    assert all(np.array_equal(a.eye, b.eye) for a, b in zip(path, again, strict=True))
    assert not np.allclose(recorded_path(bounds, 120, seed=4)[60].eye, path[60].eye)
    eye = np.array([c.eye for c in path])
    target = np.array([c.target for c in path])
    dist = np.linalg.norm(eye - target, axis=1)
    radius = 0.5 * np.linalg.norm([10, 20, 30])
    assert dist.max() / dist.min() > 2  # zooming
    assert np.linalg.norm(target - target[0], axis=1).max() > 0.2 * radius  # panning
    view = (eye - target) / dist[:, None]
    turn = np.degrees(np.arccos(np.clip(np.sum(view[0] * view, axis=1), -1, 1)))
    assert turn.max() > 50  # rotation
    # Coherent: every step is small.
    assert np.linalg.norm(np.diff(eye, axis=0), axis=1).max() < 0.15 * dist.max()


def test_proximity_caching_loads_in_fewer_spurts_than_lru():
    # Table 6.1 at small scale: 16³ bricks of 64 voxels (2 bytes each, nominal)
    # over a 1024³ volume, nine render units partitioned by pixel cost on
    # every frame of a recorded exploration, each with a budget of 40% of the
    # bricks. The threshold is proximity caching's pre-cache limit.
    nb, size, n = 16, 64, 1024
    idx = np.stack(np.meshgrid(*[np.arange(nb)] * 3, indexing="ij"), -1).reshape(-1, 3)
    lo, hi = idx * size * 1.0, np.minimum((idx + 1) * size, n - 1) * 1.0
    centres = (lo + hi) / 2
    brick = size ** 3 * 2
    capacity = int(0.4 * nb ** 3) * brick
    w = h = 192
    units = 9
    needed, distances = [[] for _ in range(units)], [[] for _ in range(units)]
    for cam in recorded_path(((0, 0, 0), (n - 1,) * 3), 120, seed=0):
        cost = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, 1.0, 16)
        for u, region in enumerate(scale_regions(split(cost, units), 16, w, h)):
            inside = boxes_in_frustum(region_planes(cam, region, w, h), lo, hi)
            needed[u].append(np.flatnonzero(inside).tolist())
            d = cone_distance(cone(cam, region, w, h), centres)
            distances[u].append(dict(enumerate(d.tolist())))

    def misses(policy, precache):
        out = []
        for u in range(units):
            c = BrickCache(capacity, loader, policy, precache, nbytes=brick)
            m = []
            for keys, d in zip(needed[u], distances[u], strict=True):
                s = c.frame(keys, d if policy == "proximity" else None)
                assert s.peak_bytes <= capacity and s.precached <= precache
                m.append(s.misses)
            out.append(m)
        return out

    lru = misses("lru", 0)
    for threshold in (2, 4, 6, 8, 10):
        above_lru = np.mean([frames_above(m, threshold) for m in lru])
        above_prox = np.mean([frames_above(m, threshold) for m in misses("proximity", threshold)])
        assert above_prox < above_lru, threshold
        if threshold >= 6:  # the gap widens with the limit, as in Table 6.1
            assert above_prox < 0.75 * above_lru, (threshold, above_prox, above_lru)
    assert above_lru > 0.1  # the scenario does load in spurts
