"""Load balancing for sort-first rendering (thesis ch. 6.4.3, 6.6.2): the
pixel cost of Moloney et al., the two-level ragged partition of the image
into one region per render unit, computed serially or with the staged
communication of Fig. 6.6 over the summed-area tables the units hold, and
the performance-based heuristic it is compared with in Table 6.2.

Costs are summed as integers (multiples of ``QUANTUM``): integer sums do not
depend on their order, so a partition computed from the pieces of the cost
image that the ranks hold is bit for bit the one computed from the whole."""

from __future__ import annotations

import math

import numpy as np

from .frustum import _check_camera, _check_region, _check_size, camera_rays

#: The unit costs are rounded to before they are summed.
QUANTUM = 2.0 ** -16
# Headroom so that n * (sum of a whole image) still fits an int64.
_MAX_TOTAL = 2 ** 56


def pixel_cost(camera, width: int, height: int, region, lo, hi, weight, scale: int = 4,
               *, voxel: float = 1.0) -> np.ndarray:
    """The cost image of ``region = (x0, y0, x1, y1)`` of a ``width × height``
    image at ``1/scale`` resolution: one value per ``scale × scale`` block of
    pixels (blocks aligned to the whole image, so a region that starts on a
    multiple of ``scale`` gives the same values as the whole image there),
    estimated from the ray through the block's centre as
    ``pixels in the block × Σ_bricks weight · length inside the brick`` with
    lengths in voxels of ``voxel`` world units. Bricks are boxes ``lo, hi``
    ``(..., 3)`` (e.g. the brick grid's ``(nbz, nby, nbx, 3)``); ``weight``
    ``(...)`` per brick (0 for culled bricks, 1 for
    visible ones). Returns float64 ``(rows, columns)`` of the blocks the
    region overlaps: ``(ceil((y1 - y0) / scale), ceil((x1 - x0) / scale))``
    for a region starting on multiples of ``scale``.

    The rays are walked through the grid of the boxes' faces (a 3-D DDA,
    Amanatides & Woo, on the distinct face coordinates of each axis, so
    uneven bricks such as a grid's shorter last ones are exact): a brick
    grid is one cell per brick, overlapping boxes add their weights in the
    cells they share. Each ray's value depends on that ray and the boxes
    only, so a block gets the same cost bit for bit whatever the region (and
    whichever bricks have weight 0). A ray lying exactly in a face between
    two boxes counts once, in the box on the upper side."""
    _check_camera(camera)
    w, h = _check_size(width, height)
    x0, y0, x1, y1 = _check_region(region, w, h)
    s = int(scale)
    if s != scale or s < 1:
        raise ValueError(f"scale: expected a positive integer, got {scale!r}")
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if lo.shape != hi.shape or lo.shape[-1:] != (3,):
        raise ValueError(f"lo, hi: expected two arrays (..., 3) of brick boxes, got shapes "
                         f"{lo.shape} and {hi.shape}")
    try:
        weight = np.broadcast_to(np.asarray(weight, np.float64), lo.shape[:-1]).ravel()
    except ValueError:
        raise ValueError(f"weight: expected one value per brick, shape {lo.shape[:-1]}, got "
                         f"{np.shape(weight)}") from None
    lo, hi = lo.reshape(-1, 3), hi.reshape(-1, 3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("lo, hi: expected finite brick boxes")
    if np.any(lo > hi):
        raise ValueError("lo, hi: expected lo <= hi in every axis")
    if not np.all(np.isfinite(weight)) or np.any(weight < 0):
        raise ValueError("weight: expected finite values >= 0, one per brick")
    if not (math.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel: expected a positive world length, got {voxel!r}")
    # Blocks of the whole image's grid that the region covers, clipped to it.
    bx = np.arange(x0 // s * s, x1, s)
    by = np.arange(y0 // s * s, y1, s)
    ax, bx_ = np.maximum(bx, x0), np.minimum(bx + s, x1)
    ay, by_ = np.maximum(by, y0), np.minimum(by + s, y1)
    cx, cy = np.meshgrid(0.5 * (ax + bx_) - 0.5, 0.5 * (ay + by_) - 0.5)
    count = np.outer(by_ - ay, bx_ - ax)
    edges, cells = _cell_grid(lo, hi, weight)
    if cells.size == 0 or not cells.any():
        return np.zeros(count.shape)
    origins, dirs = camera_rays(camera, cx, cy, w, h)
    per_ray = _weighted_lengths(origins, dirs, edges, cells) / voxel
    return per_ray.reshape(count.shape) * count


#: Most cells :func:`_cell_grid` makes of boxes that are not a grid (a brick
#: grid has one per brick).
_MAX_CELLS = 1 << 22


def _cell_grid(lo, hi, weight):
    """The rectilinear grid of the faces of boxes ``lo, hi`` ``(n, 3)``: per
    axis (x, y, z) the sorted distinct face coordinates, and ``cells``
    ``(nx, ny, nz)``, the summed ``weight`` of the boxes covering each cell
    (a box of zero thickness covers none)."""
    edges = [np.unique(np.concatenate([lo[:, a], hi[:, a]])) for a in range(3)]
    shape = tuple(max(len(e) - 1, 0) for e in edges)
    if math.prod(shape) > max(_MAX_CELLS, 64 * len(lo)):
        raise ValueError(f"lo, hi: the faces of these {len(lo)} boxes make a grid of "
                         f"{'x'.join(map(str, shape))} cells, too many; expected the boxes "
                         f"of a brick grid (BrickStore.brick_boxes())")
    first = np.stack([np.searchsorted(edges[a], lo[:, a]) for a in range(3)], axis=1)
    last = np.stack([np.searchsorted(edges[a], hi[:, a]) for a in range(3)], axis=1)
    cells = np.zeros(shape)
    span = last - first
    one = np.all(span == 1, axis=1)  # a brick grid: every box is one cell
    np.add.at(cells, tuple(first[one].T), weight[one])
    for k in np.flatnonzero(~one & np.all(span > 0, axis=1)):
        (a0, b0, c0), (a1, b1, c1) = first[k], last[k]
        cells[a0:a1, b0:b1, c0:c1] += weight[k]
    return edges, cells


def _weighted_lengths(origins, dirs, edges, cells) -> np.ndarray:
    """``Σ_cells cells · length inside the cell`` (world units) of each ray
    ``origins + t · dirs, t >= 0`` ``(N, 3)`` through the grid of
    :func:`_cell_grid`: a 3-D DDA of all rays at once, one step (the next
    face crossed) per iteration, finished rays leaving the arrays. Every
    value is computed per ray with correctly rounded operations, in the
    same order whatever the other rays, so it is reproducible bit for bit."""
    n = len(origins)
    out = np.zeros(n)
    o = [np.ascontiguousarray(origins[:, a]) for a in range(3)]
    d = [np.ascontiguousarray(dirs[:, a]) for a in range(3)]
    # The grid's box: t from the last entry to the first exit over the slabs.
    t0, t1 = np.zeros(n), np.full(n, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for e, oa, da in zip(edges, o, d, strict=True):
            ta, tb = (e[0] - oa) / da, (e[-1] - oa) / da
            flat = da == 0
            # A ray parallel to the slab is inside it everywhere or nowhere.
            inside = (e[0] <= oa) & (oa <= e[-1])
            near = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
            far = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
            np.maximum(t0, near, out=t0)
            np.minimum(t1, far, out=t1)
    ids = np.flatnonzero(t0 < t1)
    if ids.size == 0:
        return out
    t, t_exit = t0[ids], t1[ids]
    o = [oa[ids] for oa in o]
    d = [da[ids] for da in d]
    # Per axis: the cell at the entry point (the one the ray goes on into
    # where it starts on a face), the step and the t of the next face.
    cell, step, up, t_next = [], [], [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for e, oa, da in zip(edges, o, d, strict=True):
            p = oa + t * da
            right = np.searchsorted(e, p, side="right") - 1
            left = np.searchsorted(e, p, side="left") - 1
            i = np.clip(np.where(da < 0, left, right), 0, len(e) - 2)
            u = (da > 0).astype(np.intp)
            cell.append(i)
            step.append(np.sign(da).astype(np.intp))
            up.append(u)
            t_next.append(np.where(da == 0, np.inf, (e[i + u] - oa) / da))
    nx, ny, nz = cells.shape
    flat_cells = cells.ravel()
    acc = np.zeros(ids.size)
    for _ in range(nx + ny + nz + 1):
        tn = np.minimum(np.minimum(t_next[0], t_next[1]), t_next[2])
        end = np.minimum(tn, t_exit)
        acc += flat_cells[(cell[0] * ny + cell[1]) * nz + cell[2]] * np.maximum(end - t, 0.0)
        t = np.maximum(t, end)
        # Step along the axis whose face comes first (x, then y, on ties).
        sx = (t_next[0] <= t_next[1]) & (t_next[0] <= t_next[2])
        sy = ~sx & (t_next[1] <= t_next[2])
        gone = tn >= t_exit
        for a, m in enumerate((sx, sy, ~(sx | sy))):
            k = np.flatnonzero(m & ~gone)
            i = cell[a][k] + step[a][k]
            out_of_grid = (i < 0) | (i >= cells.shape[a])
            gone[k[out_of_grid]] = True
            k, i = k[~out_of_grid], i[~out_of_grid]
            cell[a][k] = i
            t_next[a][k] = (edges[a][i + up[a][k]] - o[a][k]) / d[a][k]
        if gone.any():
            out[ids[gone]] = acc[gone]
            keep = ~gone
            if not keep.any():
                break
            ids, t, t_exit, acc = ids[keep], t[keep], t_exit[keep], acc[keep]
            o, d = [v[keep] for v in o], [v[keep] for v in d]
            cell, step, up = [v[keep] for v in cell], [v[keep] for v in step], [v[keep] for v in up]
            t_next = [v[keep] for v in t_next]
    else:
        raise AssertionError("pixel_cost: a ray did not leave the grid")  # pragma: no cover
    speed = np.sqrt(dirs[:, 0] * dirs[:, 0] + dirs[:, 1] * dirs[:, 1] + dirs[:, 2] * dirs[:, 2])
    return out * speed


def _quantized(cost, name="cost") -> np.ndarray:
    c = np.asarray(cost, np.float64)
    if c.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D cost image, got shape {c.shape}")
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError(f"{name}: expected finite costs >= 0")
    q = np.rint(c / QUANTUM)
    if q.sum() > _MAX_TOTAL:
        raise ValueError(f"{name}: the total cost {c.sum():.4g} is too large to sum exactly "
                         f"(at most {_MAX_TOTAL * QUANTUM:.4g}); scale it down")
    return q.astype(np.int64)


def summed_area(cost) -> np.ndarray:
    """The summed-area table of a cost image as integers (``QUANTUM`` units):
    ``S[y, x] = Σ cost[:y+1, :x+1]``. What a rank holds for
    :func:`split_distributed`."""
    return _quantized(cost).cumsum(axis=0).cumsum(axis=1)


def layout(n: int) -> tuple[int, tuple[int, ...]]:
    """The two-level grid for ``n`` units: ``(rows, columns per row)``,
    ``round(sqrt(n))`` rows, the first rows taking one more column where
    ``n`` is not a multiple (5 → rows of 3 and 2, Fig. 6.6)."""
    k = int(n)
    if k != n or k < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    rows = max(1, round(math.sqrt(k)))
    base, extra = divmod(k, rows)
    return rows, tuple(base + 1 if r < extra else base for r in range(rows))


def _cuts(prefix: list[int], parts: list[int]) -> list[int]:
    """Integer split positions of a line of pixels with cost prefix sums
    ``prefix`` (``prefix[0] = 0``) into pieces of cost ∝ ``parts``: the cut
    goes to the pixel boundary nearest the ideal real-valued split (ties to
    the upper one), then is moved just enough that no piece is empty.
    Python integers: exact whatever the magnitudes."""
    size, total, n = len(prefix) - 1, prefix[-1], sum(parts)
    if total == 0:
        # Nothing costs anything: split by length.
        prefix, total = list(range(size + 1)), size
    cuts, acc = [], 0
    for j, p in enumerate(parts[:-1]):
        acc += p
        target = total * acc  # the ideal split is where n * prefix = target
        k = max(0, min(size - 1, _bisect_right(prefix, target, n) - 1))
        # The ideal split lies in pixel k: cut before or after it, whichever is nearer.
        cut = k + 1 if 2 * (target - n * prefix[k]) >= n * (prefix[k + 1] - prefix[k]) else k
        lowest = (cuts[-1] if cuts else 0) + 1
        cuts.append(min(max(cut, lowest), size - (len(parts) - 1 - j)))
    return cuts


def _bisect_right(prefix, target, n):
    lo, hi = 0, len(prefix)
    while lo < hi:
        mid = (lo + hi) // 2
        if n * prefix[mid] <= target:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _check_fits(shape, n):
    rows, cols = layout(n)
    if shape[0] < rows or shape[1] < max(cols):
        raise ValueError(f"cost: a {shape[1]}x{shape[0]} cost image (width x height) cannot be "
                         f"split into {rows} rows of up to {max(cols)} non-empty regions; "
                         f"use a smaller scale or fewer ranks")
    return rows, cols


def _regions(hcuts, vcuts, shape):
    h, w = shape
    ys = [0, *hcuts, h]
    out = []
    for r, cuts in enumerate(vcuts):
        xs = [0, *cuts, w]
        out += [(xs[c], ys[r], xs[c + 1], ys[r + 1]) for c in range(len(xs) - 1)]
    return out


def split(cost, n: int) -> list[tuple[int, int, int, int]]:
    """The cost-based partition of a whole cost image into ``n`` regions
    ``(x0, y0, x1, y1)`` (cost-image pixels, row-major, covering it exactly
    once, none empty): horizontal lines give each row strip of
    :func:`layout` a cost ∝ its number of columns, then vertical lines split
    each strip into equal costs. The serial reference of
    :func:`split_distributed`."""
    q = _quantized(cost)
    rows, cols = _check_fits(q.shape, n)
    row_prefix = [0, *np.cumsum(q.sum(axis=1)).tolist()]
    hcuts = _cuts(row_prefix, list(cols))
    ys = [0, *hcuts, q.shape[0]]
    vcuts = []
    for r, c in enumerate(cols):
        col_prefix = [0, *np.cumsum(q[ys[r]:ys[r + 1]].sum(axis=0)).tolist()]
        vcuts.append(_cuts(col_prefix, [1] * c))
    return _regions(hcuts, vcuts, q.shape)


def split_distributed(comm, my_region, my_sat, shape, n: int):
    """:func:`split` with the staged communication of Fig. 6.6, where each
    rank of ``comm`` holds only ``my_sat = summed_area(cost[y0:y1, x0:x1])``
    over its own ``my_region = (x0, y0, x1, y1)`` (cost-image pixels; the
    regions of all ranks cover the ``shape = (height, width)`` cost image
    exactly once, e.g. the previous frame's partition; empty ones allowed).
    Stage 1 gathers each rank's right-most SAT column (its per-row costs) and
    gives the horizontal lines; stage 2 gathers each rank's SAT rows at those
    lines within its region and gives the vertical lines. Every rank returns
    ``(regions, bytes_sent)``: the same ``n`` regions as ``split`` on the
    whole image, and the bytes this rank contributed."""
    h, w = (int(v) for v in shape)
    x0, y0, x1, y1 = (int(v) for v in my_region)
    sat = np.asarray(my_sat)
    if sat.dtype != np.int64 or sat.shape != (max(y1 - y0, 0), max(x1 - x0, 0)):
        raise ValueError(f"my_sat: expected the int64 summed_area of my_region {my_region!r}, "
                         f"shape {(max(y1 - y0, 0), max(x1 - x0, 0))}, got {sat.dtype} "
                         f"{sat.shape}")
    rows, cols = _check_fits((h, w), n)

    # Stage 1: the per-row costs of every region.
    empty = sat.size == 0
    right = sat[:, -1] if not empty else np.zeros(0, np.int64)
    sent = right.nbytes + 4 * 8
    gathered = comm.allgather(((x0, y0, x1, y1), right))
    _check_cover([g[0] for g in gathered], (h, w))
    row_cost = np.zeros(h, np.int64)
    for (_, ry0, _, ry1), col in gathered:
        if ry1 > ry0 and len(col):
            row_cost[ry0:ry1] += np.diff(col, prepend=0)
    hcuts = _cuts([0, *np.cumsum(row_cost).tolist()], list(cols))
    ys = [0, *hcuts, h]

    # Stage 2: each rank's SAT rows at the strip boundaries inside its region
    # (its bottom row included): column costs of every strip.
    lines = sorted({y for y in ys[1:] if y0 < y < y1} | {y1}) if not empty else []
    mine = sat[[y - 1 - y0 for y in lines]] if lines else np.zeros((0, 0), np.int64)
    sent += mine.nbytes
    gathered2 = comm.allgather((lines, mine))
    vcuts = []
    for r, c in enumerate(cols):
        ya, yb = ys[r], ys[r + 1]
        col_cost = np.zeros(w, np.int64)
        for ((rx0, ry0, rx1, ry1), _), (rlines, rrows) in zip(gathered, gathered2, strict=True):
            top, bottom = max(ya, ry0), min(yb, ry1)
            if bottom <= top:
                continue
            # SAT row at a line y is the cost of rows ry0..y-1; the region's top is 0.
            at = {y: rrows[i] for i, y in enumerate(rlines)}
            upper = at[top] if top > ry0 else 0
            col_cost[rx0:rx1] += np.diff(at[bottom] - upper, prepend=0)
        vcuts.append(_cuts([0, *np.cumsum(col_cost).tolist()], [1] * c))
    return _regions(hcuts, vcuts, (h, w)), sent


def _check_cover(regions, shape):
    h, w = shape
    count = np.zeros((h, w), np.int32)
    for x0, y0, x1, y1 in regions:
        if x1 > x0 and y1 > y0:
            if not (0 <= x0 and 0 <= y0 and x1 <= w and y1 <= h):
                raise ValueError(f"my_region: {(x0, y0, x1, y1)} is outside the {w}x{h} "
                                 f"cost image")
            count[y0:y1, x0:x1] += 1
    if np.any(count != 1):
        raise ValueError("my_region: the ranks' regions must cover the cost image exactly "
                         "once (the previous frame's partition)")


def scale_regions(regions, scale: int, width: int, height: int):
    """Regions of the cost image (``1/scale`` resolution) as pixel regions of
    the ``width × height`` image, the last row and column clipped to it."""
    s = int(scale)
    if s != scale or s < 1:
        raise ValueError(f"scale: expected a positive integer, got {scale!r}")
    w, h = _check_size(width, height)
    return [(min(x0 * s, w), min(y0 * s, h), min(x1 * s, w), min(y1 * s, h))
            for x0, y0, x1, y1 in regions]


def _rows_of(regions, width, height):
    """The two-level layout of ``regions``: a list of row strips, each a list
    of indices, checked to be the grid of :func:`layout` covering the image."""
    rows, cols = layout(len(regions))
    out, i, y = [], 0, 0
    for c in cols:
        idx = list(range(i, i + c))
        ys = {(regions[k][1], regions[k][3]) for k in idx}
        xs = [0] + [regions[k][2] for k in idx]
        if (len(ys) != 1 or next(iter(ys))[0] != y
                or [regions[k][0] for k in idx] != xs[:-1] or xs[-1] != width):
            raise ValueError(f"regions: expected the row-major two-level partition of a "
                             f"{width}x{height} image ({cols} columns per row), got {regions}")
        y = next(iter(ys))[1]
        out.append(idx)
        i += c
    if y != height:
        raise ValueError(f"regions: the rows end at y = {y}, not at the height {height}")
    return out


def _cuts_by_share(shares, size):
    """Integer cuts of ``[0, size)`` into pieces ∝ ``shares`` (positive), none empty."""
    edges = np.cumsum(shares)[:-1] / np.sum(shares) * size
    cuts, lowest = [], 1
    for j, e in enumerate(edges):
        cut = min(max(int(round(e)), lowest), size - (len(shares) - 1 - j))
        cuts.append(cut)
        lowest = cut + 1
    return cuts


def performance_split(regions, times, width: int, height: int):
    """The performance-based heuristic (ch. 6.6.2): from the previous frame's
    pixel ``regions`` (the two-level layout) and each unit's render ``times``
    (seconds), take ``area / time`` as the unit's speed and resize row heights
    and column widths so that every unit's expected time is the same, keeping
    the layout. Returns the new regions, covering the image exactly once."""
    w, h = _check_size(width, height)
    regions = [tuple(int(v) for v in r) for r in regions]
    t = np.asarray(times, np.float64)
    if t.shape != (len(regions),) or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise ValueError(f"times: expected {len(regions)} positive seconds, one per region")
    rows = _rows_of(regions, w, h)
    _check_fits((h, w), len(regions))
    area = np.array([(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in regions], np.float64)
    speed = area / t
    # Equal time T for all: a unit gets area T·speed, a row strip T·Σ speed.
    hcuts = _cuts_by_share([speed[idx].sum() for idx in rows], h)
    vcuts = [_cuts_by_share(speed[idx], w) for idx in rows]
    return _regions(hcuts, vcuts, (h, w))


def imbalance(values) -> float:
    """The load imbalance of one frame: slowest minus fastest unit."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        raise ValueError("values: expected at least one render time")
    return float(v.max() - v.min())


def imbalance_summary(times) -> tuple[float, float]:
    """Table 6.2's figure: ``(mean, std)`` over frames of :func:`imbalance`,
    from ``times`` ``(frames, units)``."""
    t = np.asarray(times, np.float64)
    if t.ndim != 2 or t.size == 0:
        raise ValueError(f"times: expected an array (frames, units), got shape {t.shape}")
    d = t.max(axis=1) - t.min(axis=1)
    return float(d.mean()), float(d.std())
