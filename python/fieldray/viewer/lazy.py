"""What the viewer's slices and histogram read of a volume that is not in
memory (a bricked store, :attr:`fieldray.Volume.bricks`, not loaded yet):
one plane, from the store's plain array ``0`` (Zarr slicing) or from the
bricks of that plane; the histogram's subsample, block by block. A volume
in memory is read as before (``volume.array``). Either way the values are
the same: the slices and histograms equal the loaded volume's."""

from __future__ import annotations

import threading
import weakref

import numpy as np

_opened = weakref.WeakKeyDictionary()  # store -> (plain array or None, own BrickStore)
_opening = threading.Lock()
_samples = weakref.WeakKeyDictionary()  # store -> {most: subsample} (read once: it reads it all)


def _lazy(volume) -> bool:
    return not volume.loaded and volume.bricks is not None


def _handles(store):
    """The store's plain array (None without one) and a BrickStore of its
    own (whose reads are not counted in the renderer's), opened once."""
    with _opening:
        got = _opened.get(store)
        if got is None:
            import zarr

            from ..bricks import BrickStore

            plain = None
            try:
                root = zarr.open_group(store.path, mode="r")
                if "0" in root:
                    a = root["0"]
                    if tuple(a.shape) == tuple(store.shape) and a.dtype == store.dtype:
                        plain = a
            except Exception:  # noqa: BLE001 - no plain array: the bricks serve
                plain = None
            got = _opened[store] = (plain, BrickStore(store.path))
        return got


def plane(volume, axis: int, index: int) -> np.ndarray:
    """``np.take(volume.array, index, axis)`` (array axes ``z, y, x``),
    without reading the rest of a lazy bricked volume."""
    if not _lazy(volume):
        return np.take(np.asarray(volume.array), index, axis=axis)
    plain, store = _handles(volume.bricks)
    if not 0 <= index < store.shape[axis]:
        raise IndexError(f"index {index} is out of bounds for axis {axis} of size "
                         f"{store.shape[axis]}")
    if plain is not None:
        key = [slice(None)] * 3
        key[axis] = index
        return np.asarray(plain[tuple(key)])
    from ..bricks import _voxel_range

    B, A = store.brick, store.apron
    b = min(index // B, store.nbricks[axis] - 1)
    others = [k for k in range(3) if k != axis]
    out = np.empty([store.shape[k] for k in others], store.dtype)
    for i in range(store.nbricks[others[0]]):
        for j in range(store.nbricks[others[1]]):
            key = [0, 0, 0]
            key[axis], key[others[0]], key[others[1]] = b, i, j
            lo, hi = _voxel_range(tuple(key), store.shape, B)  # (z, y, x), inclusive
            brick = store.read(*key)  # from voxel lo − apron along each axis
            take = [A + index - lo[k] if k == axis else slice(A, A + hi[k] - lo[k] + 1)
                    for k in range(3)]
            out[lo[others[0]]:hi[others[0]] + 1, lo[others[1]]:hi[others[1]] + 1] = \
                brick[tuple(take)]
    return out


def _blocks(store):
    """``(corner (z, y, x), samples)`` blocks covering every voxel once:
    the plain array's chunks, or the voxels each brick owns."""
    plain, own = _handles(store)
    nz, ny, nx = store.shape
    if plain is not None:
        cz, cy, cx = plain.chunks
        for z in range(0, nz, cz):
            for y in range(0, ny, cy):
                for x in range(0, nx, cx):
                    yield (z, y, x), np.asarray(plain[z:z + cz, y:y + cy, x:x + cx])
        return
    B, A = own.brick, own.apron
    nb = own.nbricks
    for bz in range(nb[0]):
        for by in range(nb[1]):
            for bx in range(nb[2]):
                k = (bz, by, bx)
                lo = [b * B for b in k]
                hi = [n if b == m - 1 else b * B + B  # the last brick owns the end
                      for b, m, n in zip(k, nb, store.shape, strict=True)]
                brick = own.read(*k)
                yield tuple(lo), brick[A:A + hi[0] - lo[0], A:A + hi[1] - lo[1],
                                       A:A + hi[2] - lo[2]]


def subsample(volume, most: int = 4_000_000) -> np.ndarray:
    """``volume.array.ravel()[::step]``, ``step = max(1, size // most)``
    (the histogram's even subsample), in some order, without holding more
    than one block of a lazy bricked volume besides it (whose subsample is
    kept: a histogram again reads nothing)."""
    if not _lazy(volume):
        a = np.asarray(volume.array).ravel()
        return a[::max(1, a.size // most)]
    store = volume.bricks
    with _opening:
        kept = _samples.get(store, {}).get(most)
    if kept is None:
        kept = _subsample(store, most)
        kept.flags.writeable = False
        with _opening:
            _samples.setdefault(store, {})[most] = kept
    return kept


def _subsample(store, most: int) -> np.ndarray:
    nz, ny, nx = store.shape
    step = max(1, nz * ny * nx // most)
    parts = []
    for (z0, y0, x0), block in _blocks(store):
        bz, by, bx = block.shape
        if step == 1:
            parts.append(block.ravel())
            continue
        # Rows (z, y) of the block; in each, the x where the C-order index
        # (z·ny + y)·nx + x is a multiple of step.
        rows = ((np.arange(z0, z0 + bz)[:, None] * ny + np.arange(y0, y0 + by)[None]) * nx)
        first = (-(rows.ravel() + x0)) % step  # offset from x0 of the first one
        k = np.arange(-(-bx // step) + 1) * step
        xs = first[:, None] + k[None]
        r, c = np.nonzero(xs < bx)
        parts.append(block.reshape(-1, bx)[r, xs[r, c]])
    return np.concatenate(parts) if parts else np.zeros(0, store.dtype)
