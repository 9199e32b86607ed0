"""What sort-first (:mod:`.render`) and sort-last (:mod:`.sortlast`)
rendering share: the value culled bricks are filled with inside a window
and the window's assembly from bricks. (The ranks' agreement on a failure
and on their arguments is :mod:`fieldray.collective`'s, re-exported here.)"""

from __future__ import annotations

import numpy as np

from ..collective import check_same_everywhere, raise_if_any_failed
from ..volume import Volume

__all__ = ["BLOCK", "assemble_window", "box_slices", "check_same_everywhere", "culled_fill",
           "raise_if_any_failed", "voxel_box"]


def box_slices(lo, hi) -> tuple:
    """The slices of the inclusive index box ``lo .. hi`` (z, y, x)."""
    return tuple(slice(int(a), int(b) + 1) for a, b in zip(lo, hi, strict=True))


def culled_fill(store, tf, visible: np.ndarray):
    """The value culled bricks are filled with inside a window, and the
    culled bricks that must be read all the same: ``(fill, unsafe)``.

    A window's rays sample culled bricks (they contribute nothing), and
    trilinear samples there mix a filled voxel with the true voxels a
    neighbour's apron brings. Both lie in one interval the transfer
    function makes invisible if the brick's reachable values do: filling
    with a value of that interval keeps every such sample invisible. A
    culled brick whose values span visible ones (values on both sides of
    a visible band, never mixed inside one cell) is read when a window
    needs it.

    ``store``: a :class:`fieldray.bricks.BrickStore`; ``tf`` resolved to
    it; ``visible``: ``store.visible(tf)``."""
    s = store
    vis_bins = s.visible_bins(tf)
    edges = s.bin_edges()
    lo = float(edges[0])
    # The invisible intervals (runs of invisible bins).
    runs, b = [], 0
    while b < s.bins:
        if vis_bins[b]:
            b += 1
            continue
        e = b
        while e < s.bins and not vis_bins[e]:
            e += 1
        runs.append((b, e))
        b = e
    masks = np.unpackbits(s.masks, axis=-1, bitorder="little")[..., :s.bins].astype(bool)
    first = np.where(masks.any(-1), masks.argmax(-1), 0)
    last = np.where(masks.any(-1), s.bins - 1 - masks[..., ::-1].argmax(-1), 0)
    culled = ~visible
    run_of = np.full(first.shape, -1)
    for i, (a, e) in enumerate(runs):
        run_of[(first >= a) & (last < e)] = i
    if not runs or not culled.any():
        return (lo, np.zeros_like(culled))
    # The run that holds most culled bricks gives the fill; the others
    # are read when a window needs them.
    counts = np.bincount(run_of[culled & (run_of >= 0)], minlength=len(runs))
    best = int(np.argmax(counts))
    # The smallest value a culled brick of the run holds lies in the run
    # (and is representable in the store's type).
    fill = float(s.minmax[..., 0][culled & (run_of == best)].min())
    unsafe = culled & (run_of != best)
    return fill, unsafe


#: The render core's empty-space block (`MinMaxGrid::DEFAULT_BLOCK`).
BLOCK = 8


def voxel_box(store, bricks: np.ndarray):
    """The voxels ``v0 .. v1`` (inclusive, ``(z, y, x)``) of the box of the
    ``bricks`` (bool over the brick grid, some true) with their apron,
    starting on a whole number of the core's 8-voxel blocks (so that a
    window walks the whole volume's blocks, bit for bit)."""
    idx = np.argwhere(bricks)
    b_lo, b_hi = idx.min(0), idx.max(0)  # brick indices (z, y, x), inclusive
    B, A = store.brick, store.apron
    v0 = np.maximum((b_lo * B - A) // BLOCK * BLOCK, 0)
    v1 = np.minimum(b_hi * B + B + A, np.array(store.shape) - 1)
    return v0, v1


def assemble_window(store, get, need: np.ndarray, v0, v1, fill: float) -> Volume:
    """The window of voxels ``v0 .. v1`` (inclusive, ``(z, y, x)``) of the
    store's volume as a :class:`Volume` placed in the volume's world frame:
    the bricks ``need`` marks (bool over the brick grid) copied from
    ``get((bz, by, bx))`` (a brick's ``(side,) * 3`` samples, apron
    included), every other voxel ``fill``."""
    s = store
    v0, v1 = np.asarray(v0), np.asarray(v1)
    B, A = s.brick, s.apron
    win = np.full(tuple(v1 - v0 + 1), fill, dtype=s.dtype)
    for bz, by, bx in np.argwhere(need):
        data = get((int(bz), int(by), int(bx)))
        # The brick's voxels b·B − A … b·B + B + A, clipped to the window.
        start = np.array([bz, by, bx]) * B - A
        a0 = np.maximum(start, v0)
        a1 = np.minimum(start + data.shape[0] - 1, v1)
        if (a1 < a0).any():
            continue
        win[box_slices(a0 - v0, a1 - v0)] = data[box_slices(a0 - start, a1 - start)]
    sx, sy, sz = s.spacing
    ox, oy, oz = s.origin
    origin = (ox + v0[2] * sx, oy + v0[1] * sy, oz + v0[0] * sz)
    if np.isfinite(s.minmax).all() and np.isfinite(fill):
        # Finite bricks (their min and max say so): no second pass over them.
        return Volume._of_checked(win, s.spacing, origin)
    return Volume(win, s.spacing, origin)
