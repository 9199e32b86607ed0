"""Bricked volumes in Zarr (thesis ch. 6.4.1): a volume cut into a uniform
grid of bricks, each readable and renderable on its own, with a bit mask of
the values it holds so that bricks a transfer function makes transparent
are culled without reading them.

Layout of a store (a Zarr v3 folder, written by :func:`write_bricked`):

- root attribute ``"fieldray"``: ``{"version": 1, "shape": [nz, ny, nx],
  "dtype", "spacing": [sx, sy, sz], "origin": [ox, oy, oz], "brick": B,
  "apron": A, "bricks": [nbz, nby, nbx], "bins", "value_range": [lo, hi],
  "robust_range": [lo, hi]}``;
- ``bricks``: ``(nbz, nby, nbx, S, S, S)`` with ``S = B + 1 + 2A``, one
  zstd-compressed chunk per brick. Brick ``b`` (per axis) covers the cells
  ``[b·B, (b+1)·B)``, i.e. voxels ``b·B … b·B + B`` (one voxel shared with
  the next brick, so trilinear interpolation needs no other brick), plus an
  apron of ``A`` voxels on each side (central-difference gradients at its
  border, and with ``A = 2`` the second value pre-integration needs).
  ``nb = ceil((n - 1) / B)`` (cells, not voxels); voxels outside the volume
  repeat the nearest edge voxel;
- ``minmax``: ``(nbz, nby, nbx, 2)`` float64, min and max of each brick's
  voxels ``b·B … b·B + B`` (clipped to the volume);
- ``masks``: ``(nbz, nby, nbx, bins // 8)`` uint8, bit ``i`` (byte ``i //
  8``, bit ``i % 8``) set iff a value that trilinear interpolation reaches
  inside the brick's cells falls in bin ``i`` of ``value_range`` split into
  ``bins`` equal bins (the last bin includes ``hi``);
- ``0`` (unless ``plain=False``): the plain volume ``[z, y, x]`` in chunks of
  ``B³``, with OME-Zarr 0.5 ``multiscales`` metadata (``scale`` (sz, sy, sx),
  ``translation`` (oz, oy, ox)), so that napari, neuroglancer and other
  Zarr readers open the store.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile

import numpy as np

from ._checks import vec3
from .io import FormatError
from .resources import check_memory
from .volume import NATIVE_DTYPES, Volume

FORMAT_VERSION = 1

#: The renderer's coarsest table of the transfer function (the pre-integration
#: table, ``PreintTable::DEFAULT_SIZE`` in crates/fieldray/src/transfer.rs; the
#: step table has 4096 entries): it interpolates between entries, so a value
#: within one entry of non-zero extinction can get some. Culling widens each
#: bin by that much to stay conservative.
_TF_TABLE = 256

#: Voxels per robust-range subsample, as :attr:`fieldray.Volume.robust_range`.
_ROBUST_SAMPLES = 2_000_000


# -- what write_bricked reads ----------------------------------------------------------

def _stored_dtype(dtype) -> np.dtype:
    """The element type a volume of ``dtype`` is kept in (as :class:`Volume`
    does: uint8, uint16, float32 as they are, other numbers as float32)."""
    dt = np.dtype(dtype)
    if dt == np.bool_ or not (np.issubdtype(dt, np.integer) or np.issubdtype(dt, np.floating)):
        raise TypeError(f"source: expected numeric samples, got dtype {dt}")
    native = dt.newbyteorder("=")
    return native if native in NATIVE_DTYPES else np.dtype(np.float32)


class SlabSource:
    """Rows of a volume, read a slab at a time: what :func:`write_bricked`
    reads. ``slab(z0, z1)`` is rows ``z0 .. z1 - 1`` as a C-ordered array of
    :attr:`dtype` (the stored type), checked (shape, finite values).
    :meth:`open` makes one from anything ``write_bricked`` takes."""

    def __init__(self, read, shape, dtype, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0),
                 name: str = "source"):
        try:
            shape = tuple(int(n) for n in shape)
        except (TypeError, ValueError):
            raise TypeError(f"shape: expected (nz, ny, nx), got {shape!r}") from None
        if len(shape) != 3 or min(shape) < 2:
            raise ValueError(f"shape: expected three sizes >= 2 (nz, ny, nx), got {shape}")
        self._read = read
        self.shape = shape
        self.source_dtype = np.dtype(dtype)
        self.dtype = _stored_dtype(dtype)
        self.spacing = vec3(spacing, "spacing", positive=True)
        self.origin = vec3(origin, "origin")
        self.name = name

    @classmethod
    def open(cls, source, *, shape=None, dtype=None, spacing=None, origin=None,
             byteorder: str = "little", offset: int = 0) -> SlabSource:
        """A :class:`SlabSource` for ``source``: a :class:`Volume`, an array
        (``np.memmap`` and Zarr arrays are read a slab at a time), a
        :class:`BrickStore`, a callable ``f(z0, z1)`` (with ``shape`` and
        ``dtype``, given here or as its attributes, like
        :class:`fieldray.datasets.SlabField`), or a path: ``.raw`` (with the
        hints of :func:`fieldray.load`) and ``.npy`` are memory-mapped, a
        ``.zarr`` store is read in slabs, any other format
        :func:`fieldray.load` reads is loaded whole. ``spacing`` and
        ``origin``, when given, replace the source's."""
        def geometry(sp, org):
            return (sp if spacing is None else spacing), (org if origin is None else origin)

        if isinstance(source, SlabSource):
            return source
        if isinstance(source, BrickStore):
            return cls(source._assemble, source.shape, source.dtype,
                       *geometry(source.spacing, source.origin), name=source.path)
        if isinstance(source, Volume):
            if not source.loaded and source.bricks is not None:  # not densified for this
                sp, org = geometry(source.spacing, source.origin)
                return cls.open(source.bricks, spacing=sp, origin=org)
            return cls(_rows(source.array), source.shape, source.dtype,
                       *geometry(source.spacing, source.origin))
        if isinstance(source, (str, os.PathLike)):
            return cls._open_path(os.fspath(source), shape, dtype, spacing, origin, byteorder,
                                  offset)
        if callable(source):
            shape = getattr(source, "shape", None) if shape is None else shape
            dtype = getattr(source, "dtype", None) if dtype is None else dtype
            if shape is None or dtype is None:
                raise TypeError("source: a slab generator f(z0, z1) needs shape=(nz, ny, nx) "
                                "and dtype=")
            return cls(source, shape, dtype, *geometry(getattr(source, "spacing", (1.0,) * 3),
                                                       getattr(source, "origin", (0.0,) * 3)))
        if hasattr(source, "shape") and hasattr(source, "dtype") and \
                hasattr(source, "__getitem__"):
            if len(source.shape) != 3:
                raise ValueError(f"source: expected a 3-D array [z, y, x], got shape "
                                 f"{tuple(source.shape)}")
            return cls(_rows(source), source.shape, source.dtype,
                       *geometry((1.0, 1.0, 1.0), (0.0, 0.0, 0.0)))
        raise TypeError(f"source: expected a Volume, an array, a BrickStore, a slab "
                        f"generator f(z0, z1) or a path, got {type(source).__name__}")

    @classmethod
    def _open_path(cls, path, shape, dtype, spacing, origin, byteorder, offset):
        from . import io

        if not os.path.exists(path):
            raise FileNotFoundError(f"path: no such file {path!r}")
        kind = io._kind(path)
        raw_hints = {"shape": shape, "dtype": dtype, "byteorder": byteorder != "little" or None,
                     "offset": offset or None}
        given = sorted(k for k, v in raw_hints.items() if v is not None)
        if kind != ".raw" and given:
            raise TypeError(f"source: hint(s) {given} are for .raw files, not {kind}")
        sp = (1.0, 1.0, 1.0) if spacing is None else spacing
        org = (0.0, 0.0, 0.0) if origin is None else origin
        if kind == ".raw":  # mapped, never read whole
            shape, dt, offset = io.raw_layout(path, shape, dtype, byteorder, offset)
            mm = np.memmap(path, dtype=dt, mode="r", offset=offset, shape=shape)
            return cls(_rows(mm), shape, dt, sp, org, name=path)
        if kind == ".npy":
            try:
                mm = np.load(path, mmap_mode="r", allow_pickle=False)
            except Exception as e:
                raise FormatError(f"{path}: not a readable .npy file ({type(e).__name__}: "
                                  f"{e})") from e
            if mm.ndim != 3:
                raise ValueError(f"{path}: expected a 3-D array [z, y, x], got shape {mm.shape}")
            return cls(_rows(mm), mm.shape, mm.dtype, sp, org, name=path)
        if kind == ".zarr":
            if is_bricked(path):
                return cls.open(BrickStore(path), spacing=spacing, origin=origin)
            arr, zsp, zorg = io.open_zarr_array(path)
            return cls(_rows(arr), arr.shape, arr.dtype, zsp if spacing is None else spacing,
                       zorg if origin is None else origin, name=path)
        hints = {k: v for k, v in (("spacing", spacing), ("origin", origin)) if v is not None}
        return cls.open(io.load(path, **hints))

    def slab(self, z0: int, z1: int) -> np.ndarray:
        a = np.asarray(self._read(z0, z1))
        nz, ny, nx = self.shape
        if a.shape != (z1 - z0, ny, nx):
            raise ValueError(f"{self.name}: rows {z0}:{z1} have shape {a.shape}, expected "
                             f"{(z1 - z0, ny, nx)}")
        if a.dtype != self.dtype:
            with np.errstate(over="ignore"):
                converted = a.astype(self.dtype)
            if np.issubdtype(a.dtype, np.floating) and np.isfinite(a).all() \
                    and not np.isfinite(converted).all():
                raise ValueError(f"{self.name}: values overflow float32 in rows {z0}:{z1}")
            a = converted
        if a.dtype == np.float32:
            bad = ~np.isfinite(a)
            if bad.any():
                k, j, i = (int(v) for v in np.argwhere(bad)[0])
                raise ValueError(f"{self.name}: expected finite values, found {int(bad.sum())} "
                                 f"NaN or infinite samples in rows {z0}:{z1} (first at "
                                 f"[z, y, x] = {(z0 + k, j, i)})")
        return np.ascontiguousarray(a)


def _rows(a):
    """``read(z0, z1)`` of an array-like indexed [z, y, x] (only those rows
    are read from a memmap or a Zarr array)."""
    return lambda z0, z1: np.asarray(a[z0:z1])


# -- writing ----------------------------------------------------------------------------

def _check_args(brick, apron, bins) -> tuple[int, int, int]:
    if not isinstance(brick, (int, np.integer)) or isinstance(brick, bool) or brick < 2:
        raise ValueError(f"brick: expected an integer >= 2 (cells per brick side), got "
                         f"{brick!r}")
    if not isinstance(apron, (int, np.integer)) or isinstance(apron, bool) or apron not in (1, 2):
        raise ValueError(f"apron: expected 1 (gradients) or 2 (gradients and "
                         f"pre-integration), got {apron!r}")
    if not isinstance(bins, (int, np.integer)) or isinstance(bins, bool) or bins < 8 \
            or bins % 8:
        raise ValueError(f"bins: expected a positive multiple of 8, got {bins!r}")
    return int(brick), int(apron), int(bins)


def is_bricked(path) -> bool:
    """Whether ``path`` is a Zarr store written by :func:`write_bricked`."""
    import json

    try:
        with open(os.path.join(os.fspath(path), "zarr.json")) as f:
            return "fieldray" in json.load(f).get("attributes", {})
    except (OSError, ValueError, AttributeError):
        return False


def _is_zarr(path: str) -> bool:
    return os.path.isdir(path) and any(
        os.path.exists(os.path.join(path, n)) for n in ("zarr.json", ".zgroup", ".zarray"))


@contextlib.contextmanager
def _atomic_folder(path: str):
    """Write the folder ``path`` completely or not at all (as
    :func:`fieldray.io.atomic_output` does for files, which cannot replace a
    folder): yields a path in a scratch folder beside ``path``; when the
    block ends normally it is renamed into place (an existing ``path`` moved
    aside first and removed after), when it raises (an error, Ctrl-C) all of
    it is removed and ``path`` is left as it was."""
    target_dir = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(target_dir):
        raise FileNotFoundError(f"path: directory {target_dir!r} does not exist")
    name = os.path.basename(os.path.abspath(path))
    scratch = tempfile.mkdtemp(dir=target_dir, prefix=".fieldray-")
    try:
        tmp = os.path.join(scratch, name)
        yield tmp
        old = None
        if os.path.lexists(path):
            old = os.path.join(scratch, name + ".old")
            os.rename(path, old)
        try:
            os.rename(tmp, path)
        except BaseException:
            if old is not None:
                os.rename(old, path)
            raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def write_bricked(source, path, brick: int = 128, apron: int = 1, bins: int = 64,
                  plain: bool = True, progress=None, *, overwrite: bool = False, shape=None,
                  dtype=None, spacing=None, origin=None, byteorder: str = "little",
                  offset: int = 0) -> BrickStore:
    """Write ``source`` as a bricked Zarr store at ``path`` (the layout: see
    the module) and return it opened (:class:`BrickStore`).

    ``source``: anything :meth:`SlabSource.open` takes (a Volume, an array
    or ``np.memmap`` with ``spacing``/``origin``, a file path, a ``.raw``
    file with ``shape``/``dtype``/``byteorder``/``offset`` hints, a slab
    generator ``f(z0, z1) -> [z1 - z0, ny, nx]`` with ``shape``/``dtype``).
    It is read one brick layer of rows (plus the apron) at a time, so memory
    stays at a few layers whatever the volume's size. ``brick``: cells per
    brick side; ``apron``: 1 or 2 voxels; ``bins``: bits of the value mask (a
    multiple of 8); ``plain``: also write the plain array ``0`` with OME
    metadata. ``progress(done, total)`` is called after each brick layer,
    once when it is written and once when it is classified (total = 2·nbz).

    The store is written to a scratch folder beside ``path`` and renamed into
    place: an error or Ctrl-C leaves nothing. An existing ``path`` is a
    ``FileExistsError`` unless ``overwrite`` (which replaces files and Zarr
    stores, never other folders)."""
    brick, apron, bins = _check_args(brick, apron, bins)
    path = os.fspath(path).rstrip("/" + os.sep) or os.fspath(path)
    if os.path.lexists(path):
        if not overwrite:
            raise FileExistsError(f"path: {path!r} exists; pass overwrite=True "
                                  f"(--overwrite) to replace it")
        if os.path.isdir(path) and not _is_zarr(path):
            raise FileExistsError(f"path: {path!r} is a folder but not a Zarr store; "
                                  f"not replacing it")
    src = SlabSource.open(source, shape=shape, dtype=dtype, spacing=spacing, origin=origin,
                          byteorder=byteorder, offset=offset)
    nb = tuple(-(-(n - 1) // brick) for n in src.shape)
    side = brick + 1 + 2 * apron
    # A slab of rows (and its converted copy), plus a few rows of bricks.
    layer = float(side) * (nb[1] * brick + side) * (nb[2] * brick + side)
    check_memory(2.5 * layer * max(src.dtype.itemsize, src.source_dtype.itemsize), "brick",
                 f"a layer of {nb[1]}x{nb[2]} bricks of {side}^3 voxels")
    with _atomic_folder(path) as tmp:
        _write(src, tmp, brick, apron, bins, plain, progress)
    return BrickStore(path)


def _write(src: SlabSource, path: str, B: int, A: int, bins: int, plain: bool, progress):
    import zarr

    nz, ny, nx = src.shape
    nbz, nby, nbx = nb = tuple(-(-(n - 1) // B) for n in src.shape)
    S = B + 1 + 2 * A
    zstd = zarr.codecs.ZstdCodec(level=3)
    root = zarr.open_group(path, mode="w", zarr_format=3)
    # Every brick is written, even one of zeros (zarr skips chunks equal to the
    # fill value by default), so that a missing chunk is always an error.
    bricks = root.create_array("bricks", shape=(*nb, S, S, S), chunks=(1, 1, 1, S, S, S),
                               dtype=src.dtype, compressors=zstd, fill_value=0,
                               dimension_names=("bz", "by", "bx", "z", "y", "x"),
                               config={"write_empty_chunks": True})
    level0 = None
    if plain:
        level0 = root.create_array("0", shape=src.shape, chunks=(B, B, B), dtype=src.dtype,
                                   compressors=zstd, fill_value=0,
                                   dimension_names=("z", "y", "x"))
    total = 2 * nbz
    lo, hi = math.inf, -math.inf
    # The robust range from the samples Volume.robust_range takes (every
    # step-th voxel in C order), gathered layer by layer.
    plane = ny * nx
    step = max(1, nz * plane // _ROBUST_SAMPLES)
    sample = np.empty(-(-nz * plane // step), src.dtype)
    for bz in range(nbz):
        k0, k1 = bz * B - A, bz * B + B + A          # the layer's rows, apron included
        z0, z1 = max(k0, 0), min(k1, nz - 1)           # ... clipped to the volume
        slab = src.slab(z0, z1 + 1)
        # Rows this layer owns (each row once over all layers): range, robust
        # subsample (the same samples Volume.robust_range takes), plain array.
        r0, r1 = bz * B, (nz if bz == nbz - 1 else (bz + 1) * B)
        own = slab[r0 - z0:r1 - z0]
        lo, hi = min(lo, float(own.min())), max(hi, float(own.max()))
        s0, s1 = -(-r0 * plane // step), -(-r1 * plane // step)
        sample[s0:s1] = own.ravel()[s0 * step - r0 * plane::step]
        kz = np.clip(np.arange(k0, k1 + 1), 0, nz - 1) - z0  # edge replication in z
        for by in range(nby):
            if level0 is not None:  # a row of chunks at a time: bounded buffers
                y0, y1 = by * B, (ny if by == nby - 1 else (by + 1) * B)
                level0[r0:r1, y0:y1] = own[:, y0:y1]
            jy = np.clip(np.arange(by * B - A, by * B + B + A + 1), 0, ny - 1)
            rows = np.pad(slab[np.ix_(kz, jy)], ((0, 0), (0, 0), (A, nbx * B + A - (nx - 1))),
                          mode="edge")
            # Windows of S voxels every B in x: (S, S, nbx, S), a view; as bricks.
            windows = np.lib.stride_tricks.sliding_window_view(rows, S, axis=2)[:, :, ::B]
            bricks[bz, by] = windows.transpose(2, 0, 1, 3)
        del slab, own
        if progress is not None:
            progress(bz + 1, total)
    rlo, rhi = (float(v) for v in np.percentile(sample, (0.1, 99.9), overwrite_input=True))
    robust = (rlo, rhi) if rhi > rlo else (lo, hi)
    del sample

    # Second pass, over the bricks as stored: min/max and value masks.
    edges = _edges(lo, hi, bins)
    to_bin = _binner(src.dtype, edges)
    minmax = np.empty((*nb, 2), np.float64)
    masks = np.empty((*nb, bins // 8), np.uint8)
    for bz in range(nbz):
        for by in range(nby):
            row = bricks[bz, by]
            for bx in range(nbx):
                inner = _inner(row[bx], (bz, by, bx), src.shape, B, A)
                minmax[bz, by, bx] = inner.min(), inner.max()
                masks[bz, by, bx] = _mask(inner, to_bin, bins)
        if progress is not None:
            progress(nbz + bz + 1, total)
    root.create_array("minmax", data=minmax, chunks=minmax.shape, compressors=zstd,
                      dimension_names=("bz", "by", "bx", "minmax"))
    root.create_array("masks", data=masks, chunks=masks.shape, compressors=zstd,
                      dimension_names=("bz", "by", "bx", "bytes"))
    sx, sy, sz = src.spacing
    ox, oy, oz = src.origin
    root.attrs["fieldray"] = {
        "version": FORMAT_VERSION, "shape": list(src.shape), "dtype": src.dtype.name,
        "spacing": [sx, sy, sz], "origin": [ox, oy, oz], "brick": B, "apron": A,
        "bricks": list(nb), "bins": bins, "value_range": [lo, hi],
        "robust_range": list(robust)}
    if plain:
        root.attrs["ome"] = {"version": "0.5", "multiscales": [{
            "name": os.path.basename(path),
            "axes": [{"name": a, "type": "space"} for a in ("z", "y", "x")],
            "datasets": [{"path": "0", "coordinateTransformations": [
                {"type": "scale", "scale": [sz, sy, sx]},
                {"type": "translation", "translation": [oz, oy, ox]}]}]}]}


def _voxel_range(index, shape, B: int):
    """Inclusive voxel index range ``(lo, hi)`` per axis (z, y, x) of the
    corners of a brick's cells, clipped to the volume."""
    lo = tuple(b * B for b in index)
    hi = tuple(min(b * B + B, n - 1) for b, n in zip(index, shape, strict=True))
    return lo, hi


def _inner(brick: np.ndarray, index, shape, B: int, A: int) -> np.ndarray:
    """The brick's own voxels (no apron, nothing outside the volume)."""
    lo, hi = _voxel_range(index, shape, B)
    return brick[tuple(slice(A, A + i1 - i0 + 1) for i0, i1 in zip(lo, hi, strict=True))]


def _edges(lo: float, hi: float, bins: int) -> np.ndarray:
    """The ``bins + 1`` bin edges over the value range (of width 1 for a
    constant volume, as TransferFunction.resolve widens it)."""
    return np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)


def _binner(dtype: np.dtype, edges: np.ndarray):
    """``values -> bin index`` (bin ``i`` = ``[edges[i], edges[i+1])``, the
    last one closed); integer types through a table of all their values."""
    bins = len(edges) - 1

    def index(v):
        return np.clip(np.searchsorted(edges, v, side="right") - 1, 0, bins - 1)

    if dtype.kind == "u":
        table = index(np.arange(np.iinfo(dtype).max + 1)).astype(np.intp)
        return lambda v: table[v]
    return index


def _mask(v: np.ndarray, to_bin, bins: int) -> np.ndarray:
    """Bit mask of the bins that trilinear interpolation reaches in the cells
    of ``v``: inside a cell it spans exactly [min, max] of the 8 corners, so
    each cell covers bins bin(min) .. bin(max); the union over the cells is a
    difference array summed up."""
    lo, hi = v, v
    for axis in range(3):  # min/max over the 8 corners, one axis at a time
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        lo = np.minimum(lo[tuple(a)], lo[tuple(b)])
        hi = np.maximum(hi[tuple(a)], hi[tuple(b)])
    starts = np.bincount(to_bin(lo).ravel(), minlength=bins + 1)
    ends = np.bincount(to_bin(hi).ravel() + 1, minlength=bins + 1)
    covered = np.cumsum(starts - ends)[:bins] > 0
    return np.packbits(covered, bitorder="little")


# -- reading ----------------------------------------------------------------------------

class BrickStore:
    """A bricked store opened for reading: its metadata, ``minmax`` and
    ``masks`` are read on open, a brick's samples only by :meth:`read`
    (counted in :attr:`reads` and :attr:`bytes_read`).

    Index order follows the arrays: ``(bz, by, bx)``; positions and boxes
    are world ``(x, y, z)``."""

    def __init__(self, path):
        import zarr

        self.path = os.fspath(path).rstrip("/" + os.sep) or os.fspath(path)
        if not os.path.isdir(self.path):
            raise FileNotFoundError(f"path: no such Zarr store {self.path!r}")
        try:
            root = zarr.open_group(self.path, mode="r")
            meta = dict(root.attrs["fieldray"])
            self._bricks = root["bricks"]
            minmax = np.asarray(root["minmax"][...], dtype=np.float64)
            masks = np.asarray(root["masks"][...], dtype=np.uint8)
        except Exception as e:
            raise FormatError(f"{self.path}: not a readable fieldray bricked store "
                              f"({type(e).__name__}: {e})") from None
        if meta.get("version") != FORMAT_VERSION:
            raise FormatError(f"{self.path}: bricked store version {meta.get('version')!r}, "
                              f"this fieldray reads version {FORMAT_VERSION}")
        try:
            self._shape = tuple(int(n) for n in meta["shape"])
            self._dtype = np.dtype(meta["dtype"])
            self._spacing = vec3(meta["spacing"], "spacing", positive=True)
            self._origin = vec3(meta["origin"], "origin")
            self._brick, self._apron = int(meta["brick"]), int(meta["apron"])
            self._nb = tuple(int(n) for n in meta["bricks"])
            self._bins = int(meta["bins"])
            self._range = tuple(float(v) for v in meta["value_range"])
            self._robust = tuple(float(v) for v in meta.get("robust_range", self._range))
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(f"{self.path}: bad 'fieldray' metadata ({e})") from None
        s = self.side
        expect = {"bricks": (self._bricks.shape, (*self._nb, s, s, s)),
                  "minmax": (minmax.shape, (*self._nb, 2)),
                  "masks": (masks.shape, (*self._nb, self._bins // 8)),
                  "brick grid": (self._nb, tuple(-(-(n - 1) // self._brick)
                                                 for n in self._shape))}
        for what, (got, want) in expect.items():
            if tuple(got) != tuple(want):
                raise FormatError(f"{self.path}: {what} has shape {tuple(got)}, the metadata "
                                  f"says {tuple(want)}")
        if self._bricks.dtype != self._dtype:
            raise FormatError(f"{self.path}: bricks are {self._bricks.dtype}, the metadata "
                              f"says {self._dtype}")
        # The codecs write_bricked uses: such chunks are decoded directly.
        codecs = [c.to_dict() for c in self._bricks.metadata.codecs]
        self._direct = ([c.get("name") for c in codecs] == ["bytes", "zstd"]
                        and codecs[0].get("configuration", {}).get("endian", "little")
                        == "little")
        minmax.flags.writeable = False
        masks.flags.writeable = False
        self._minmax, self._masks = minmax, masks
        self.reads = 0
        self.bytes_read = 0
        self._volume = None

    # -- metadata ---------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        """The volume's ``(nz, ny, nx)``."""
        return self._shape

    @property
    def dtype(self) -> np.dtype:
        return self._dtype

    @property
    def spacing(self) -> tuple[float, float, float]:
        return self._spacing

    @property
    def origin(self) -> tuple[float, float, float]:
        return self._origin

    @property
    def brick(self) -> int:
        """Cells per brick side ``B``."""
        return self._brick

    @property
    def apron(self) -> int:
        return self._apron

    @property
    def side(self) -> int:
        """Voxels per stored brick side, ``B + 1 + 2·apron``."""
        return self._brick + 1 + 2 * self._apron

    @property
    def nbricks(self) -> tuple[int, int, int]:
        """``(nbz, nby, nbx)``."""
        return self._nb

    @property
    def bins(self) -> int:
        return self._bins

    @property
    def value_range(self) -> tuple[float, float]:
        """``(min, max)`` of all samples."""
        return self._range

    @property
    def robust_range(self) -> tuple[float, float]:
        """What :attr:`fieldray.Volume.robust_range` gives for the volume."""
        return self._robust

    @property
    def minmax(self) -> np.ndarray:
        """``(nbz, nby, nbx, 2)``: min and max of each brick's voxels."""
        return self._minmax

    @property
    def masks(self) -> np.ndarray:
        """``(nbz, nby, nbx, bins // 8)`` uint8 bit masks of reachable values."""
        return self._masks

    @property
    def nbytes_brick(self) -> int:
        """Bytes of one brick in memory (``side³ · itemsize``)."""
        return self.side ** 3 * self._dtype.itemsize

    @property
    def nbytes_disk(self) -> int:
        """Bytes the store's files take (compressed)."""
        return sum(os.path.getsize(os.path.join(d, f))
                   for d, _, files in os.walk(self.path) for f in files)

    @property
    def bounds(self):
        """``((x0, y0, z0), (x1, y1, z1))`` in world units, as Volume.bounds."""
        nz, ny, nx = self._shape
        lo = self._origin
        hi = tuple(o + (n - 1) * s for o, n, s in zip(lo, (nx, ny, nz), self._spacing,
                                                      strict=True))
        return lo, hi

    def bin_edges(self) -> np.ndarray:
        """The ``bins + 1`` edges of the mask's bins over :attr:`value_range`."""
        return _edges(*self._range, self._bins)

    # -- geometry of the bricks -------------------------------------------------------
    def _index(self, bz, by, bx) -> tuple[int, int, int]:
        out = []
        for name, v, n in zip(("bz", "by", "bx"), (bz, by, bx), self._nb, strict=True):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 0 <= v < n:
                raise ValueError(f"{name}: expected a brick index in 0 .. {n - 1}, got {v!r}")
            out.append(int(v))
        return tuple(out)

    def brick_voxels(self, bz, by, bx):
        """``((i0, j0, k0), (i1, j1, k1))``: the inclusive voxel index range
        (x, y, z) of the corners of the brick's cells, clipped to the volume."""
        lo, hi = _voxel_range(self._index(bz, by, bx), self._shape, self._brick)
        return lo[::-1], hi[::-1]

    def brick_boxes(self):
        """``(lo, hi)``: world-space corners ``(x, y, z)`` of every brick's
        cells, arrays of shape ``(nbz, nby, nbx, 3)``."""
        B = self._brick
        lo = np.empty((*self._nb, 3))
        hi = np.empty((*self._nb, 3))
        for axis, (nb, n) in enumerate(zip(self._nb, self._shape, strict=True)):
            i0 = np.arange(nb) * B
            i1 = np.minimum(i0 + B, n - 1)
            xyz = 2 - axis  # array axis z, y, x -> world component
            view = [None, None, None]
            view[axis] = slice(None)
            s, o = self._spacing[xyz], self._origin[xyz]
            lo[..., xyz] = (o + i0 * s)[tuple(view)]
            hi[..., xyz] = (o + i1 * s)[tuple(view)]
        return lo, hi

    # -- samples ----------------------------------------------------------------------
    def read(self, bz, by, bx) -> np.ndarray:
        """The brick's ``(side, side, side)`` samples ``[z, y, x]``, apron
        included (voxel ``b·B − apron`` first along each axis). A chunk that
        is missing from the store is an ``OSError``, one that does not decode
        a :class:`~fieldray.io.FormatError`, both naming the store and the
        brick."""
        index = self._index(bz, by, bx)
        key = self._bricks.metadata.encode_chunk_key((*index, 0, 0, 0))
        file = os.path.join(self.path, "bricks", *key.split("/"))
        # Zarr answers a missing chunk with fill values; a store written by
        # write_bricked has every chunk, so one that is not there is damage.
        try:
            size = os.path.getsize(file)
        except OSError:
            raise OSError(f"{self.path}: brick (bz, by, bx) = {index} is missing (no chunk "
                          f"file bricks/{key})") from None
        try:
            data = self._decode(file) if self._direct else np.asarray(self._bricks[index])
        except Exception as e:
            raise FormatError(f"{self.path}: brick (bz, by, bx) = {index} is corrupt: its chunk "
                              f"bricks/{key} does not decode ({type(e).__name__}: {e})") from None
        if data.shape != (self.side,) * 3 or data.dtype != self._dtype:
            raise FormatError(f"{self.path}: brick (bz, by, bx) = {index} has shape "
                              f"{data.shape} and dtype {data.dtype}")
        self.reads += 1
        self.bytes_read += size
        return data

    def _decode(self, file: str) -> np.ndarray:
        """A chunk of this store's own codecs (little-endian bytes, zstd) read
        and decoded directly: zarr's per-chunk machinery costs more than the
        decompression for bricks of this size."""
        from numcodecs import Zstd

        with open(file, "rb") as f:
            raw = Zstd().decode(f.read())
        return np.frombuffer(raw, dtype=self._dtype.newbyteorder("<")).reshape(
            (self.side,) * 3).astype(self._dtype, copy=False)

    def _assemble(self, z0: int, z1: int) -> np.ndarray:
        """Rows ``z0 .. z1 - 1`` of the dense volume, from the bricks."""
        nz, ny, nx = self._shape
        B, A = self._brick, self._apron
        out = np.empty((z1 - z0, ny, nx), self._dtype)
        last = self._nb[0] - 1
        for bz in range(min(z0 // B, last), min((z1 - 1) // B, last) + 1):
            k0, k1 = bz * B, min(bz * B + B, nz - 1)
            a, b = max(k0, z0), min(k1 + 1, z1)  # the rows this layer gives
            if a >= b:
                continue
            for by in range(self._nb[1]):
                for bx in range(self._nb[2]):
                    (_, j0, i0), (_, j1, i1) = _voxel_range((bz, by, bx), self._shape, B)
                    brick = self.read(bz, by, bx)
                    out[a - z0:b - z0, j0:j1 + 1, i0:i1 + 1] = \
                        brick[A + a - k0:A + b - k0, A:A + j1 - j0 + 1, A:A + i1 - i0 + 1]
        return out

    def _dense(self) -> np.ndarray:
        nz, ny, nx = self._shape
        check_memory(float(nz) * ny * nx * self._dtype.itemsize + 2 * self.nbytes_brick,
                     self.path, f"the dense {self._shape} volume")
        return self._assemble(0, nz)

    def to_volume(self) -> Volume:
        """The whole volume, assembled from the bricks (checked against the
        available memory first)."""
        return Volume(self._dense(), spacing=self._spacing, origin=self._origin)

    def lazy_volume(self, spacing=None, origin=None) -> Volume:
        """A :meth:`fieldray.Volume.lazy` volume of the store: geometry and
        ranges from the metadata, samples assembled from the bricks when its
        ``array`` is first touched, this store as its ``bricks``."""
        return Volume.lazy(self._dense, self._shape, self._dtype,
                           self._spacing if spacing is None else spacing,
                           self._origin if origin is None else origin,
                           value_range=self._range, robust_range=self._robust, bricks=self)

    @property
    def volume(self) -> Volume:
        """The store as one lazy :class:`Volume` (what :func:`fieldray.load`
        returns; the same object each time, so its samples are read once)."""
        if self._volume is None:
            self._volume = self.lazy_volume()
        return self._volume

    # -- culling ----------------------------------------------------------------------
    def visible_bins(self, tf) -> np.ndarray:
        """``(bins,)`` bool: True where a value in the bin (closed at both
        ends, and widened by one entry of the renderer's coarsest transfer
        function table, which interpolates) has non-zero extinction, or lies
        in one of its interval volumes or isosurfaces. ``tf`` (a
        TransferFunction, preset name or JSON path) is resolved to this
        store's values as rendering resolves it."""
        from .transfer import TransferFunction

        tf = TransferFunction.coerce(tf).resolve(self.volume)
        pts = tf.points
        edges = self.bin_edges()
        a, b = edges[:-1], edges[1:]
        # Snap outwards to the table grid over the TF's domain, one entry beyond
        # (the width as the core computes it).
        dlo, dhi = tf.domain
        cell = max(dhi - dlo, 1e-6 * max(abs(dlo), 1.0)) / (_TF_TABLE - 1)
        a = np.minimum(a, dlo + (np.floor((a - dlo) / cell) - 1) * cell)
        b = np.maximum(b, dlo + (np.ceil((b - dlo) / cell) + 1) * cell)
        # sigma_t is piecewise linear: its maximum over [a, b] is at an end or
        # at a control point inside.
        _, ends = tf.evaluate(np.stack([a, b]))
        seen = (ends > 0).any(axis=0)
        s, sigma = pts[:, 0], pts[:, 4]
        seen |= ((s[None] >= a[:, None]) & (s[None] <= b[:, None]) & (sigma[None] > 0)).any(1)
        for lo, hi, *_, opacity in tf.intervals:
            if opacity > 0:
                seen |= (lo <= b) & (hi >= a)
        return seen

    def visible(self, tf) -> np.ndarray:
        """``(nbz, nby, nbx)`` bool: False for the bricks that contribute
        nothing to any rendering with ``tf`` (none of the values they reach
        has extinction, see :meth:`visible_bins`); conservative, so True
        does not promise a visible contribution."""
        bits = np.unpackbits(self._masks, axis=-1, bitorder="little")[..., :self._bins]
        return (bits.astype(bool) & self.visible_bins(tf)).any(axis=-1)

    def __repr__(self) -> str:
        return (f"BrickStore({self.path!r}, shape={self._shape}, dtype={self._dtype}, "
                f"brick={self._brick}, apron={self._apron}, bricks={self._nb})")


def as_store(source, brick: int = 128, **options) -> BrickStore:
    """A :class:`BrickStore` for ``source``: itself; the store of a path to
    a bricked ``.zarr`` folder or of a volume loaded from one
    (:attr:`fieldray.Volume.bricks`); anything else :func:`write_bricked`
    takes is bricked (``brick``, ``options``) into a temporary folder that is
    removed when the returned store is garbage-collected (or at exit)."""
    import weakref

    if isinstance(source, BrickStore):
        return source
    if isinstance(source, Volume) and source.bricks is not None:
        return source.bricks
    if isinstance(source, (str, os.PathLike)) and is_bricked(source):
        return BrickStore(source)
    scratch = tempfile.mkdtemp(prefix="fieldray-bricks-")
    try:
        store = write_bricked(source, os.path.join(scratch, "volume.zarr"), brick,
                              **{"plain": False, **options})
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    weakref.finalize(store, shutil.rmtree, scratch, True)
    return store
