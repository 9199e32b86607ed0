"""Volume files, read and written through the field's own libraries:
NRRD (pynrrd; ``.nrrd`` and ``.nhdr`` with detached data, raw or gzip),
NIfTI (nibabel; ``.nii``, ``.nii.gz``; both oriented on load, the source
affine kept for ``save``: see :func:`load`), FITS cubes (astropy; ``.fits``,
``.fit``, ``.fits.gz``), NumPy (``.npy``; ``.npz`` with spacing and origin),
headerless raw (``.raw`` with hints) and Zarr (``.zarr``: fieldray's bricked
stores, :mod:`fieldray.bricks`, read lazily; plain and OME-Zarr arrays of
other tools, read whole). Spacing and origin are
carried through; a file that fails to parse is never half-loaded, and a file
is written completely or not at all (:func:`atomic_output`, which every writer
of the package goes through)."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings

import numpy as np

from .volume import Volume


class FormatError(OSError, ValueError):
    """A file exists but cannot be read as the format its extension names."""


class ObliqueAffineWarning(UserWarning):
    """A NIfTI affine or NRRD ``space directions`` rotate the grid (not a
    permutation or flip of axes): the samples are kept on an axis-aligned grid
    (voxel size and translation), not resampled."""


def _warn_oblique(path: str) -> None:
    # Reported as "fieldray.load:0" (the message names the data file): one
    # clear line, with no source line of fieldray or of the caller under it
    # (and linecache never reads the data file looking for one).
    warnings.warn_explicit(
        f"{path}: oblique affine (rotated, not a permutation or flip of axes); "
        "not resampled: kept on an axis-aligned grid with the voxel size and translation",
        ObliqueAffineWarning, "fieldray.load", 0, module="fieldray.io")


#: Labels (negative end, positive end) of the world axes of a file's space.
_SPACE_LABELS = {
    "RAS": (("L", "R"), ("P", "A"), ("I", "S")),
    "LPS": (("R", "L"), ("A", "P"), ("I", "S")),
    "LAS": (("R", "L"), ("P", "A"), ("I", "S")),
}
_NRRD_SPACES = {"right-anterior-superior": "RAS", "ras": "RAS",
                "left-posterior-superior": "LPS", "lps": "LPS",
                "left-anterior-superior": "LAS", "las": "LAS"}
_NRRD_SPACE_NAMES = {"RAS": "right-anterior-superior", "LPS": "left-posterior-superior",
                     "LAS": "left-anterior-superior"}


def _is_oblique(lin: np.ndarray) -> bool:
    """True unless every column of ``lin`` points along one world axis."""
    cols = lin / np.linalg.norm(lin, axis=0)
    return bool(np.any(np.abs(cols).max(axis=0) < 1 - 1e-6))


def _orient(data_ijk: np.ndarray, affine: np.ndarray, path: str, space, hints: dict) -> Volume:
    """A Volume from samples ``data_ijk`` in the file's axis order (x
    fastest, indexed ``[i, j, k]``) with voxel-to-world ``affine``: permuted
    and flipped (losslessly) so that the grid axes run along +x, +y, +z of the
    file's world with positive spacing; an oblique affine is not resampled."""
    import nibabel.orientations as nio

    affine = np.asarray(affine, dtype=np.float64)
    lin = affine[:3, :3]
    norms = np.linalg.norm(lin, axis=0)
    if not np.all(np.isfinite(affine)) or np.any(norms == 0):
        raise FormatError(f"{path}: degenerate voxel-to-world affine {affine[:3].tolist()}")
    labels = _SPACE_LABELS.get(space)
    axes = nio.aff2axcodes(affine, labels) if labels else None
    if _is_oblique(lin):
        _warn_oblique(path)
        vol = _volume(data_ijk.T, path, tuple(float(n) for n in norms),
                      tuple(float(v) for v in affine[:3, 3]), hints)
        return vol._with_source(affine, [[0, 1], [1, 1], [2, 1]], space, axes, oblique=True)
    ornt = nio.io_orientation(affine)
    data = nio.apply_orientation(data_ijk, ornt)
    grid = affine @ nio.inv_ornt_aff(ornt, data_ijk.shape)
    vol = _volume(np.ascontiguousarray(data.T), path, tuple(float(v) for v in np.diag(grid)[:3]),
                  tuple(float(v) for v in grid[:3, 3]), hints)
    return vol._with_source(affine, ornt, space, axes)


def _source_layout(volume: Volume):
    """``(samples [i, j, k] in the source file's layout, source affine)`` when
    ``volume`` still is the grid loaded from that file, else None."""
    import nibabel.orientations as nio

    src = volume.source_affine
    if src is None:
        return None
    ornt = volume.orientation
    back = nio.ornt_transform([[0, 1], [1, 1], [2, 1]], ornt)
    data = nio.apply_orientation(np.asarray(volume.array).T, back)
    grid = src @ nio.inv_ornt_aff(ornt, data.shape)
    if volume.oblique:
        ok = np.allclose(np.linalg.norm(src[:3, :3], axis=0), volume.spacing) \
            and np.allclose(src[:3, 3], volume.origin)
    else:
        ok = np.allclose(grid, volume.affine, rtol=1e-6, atol=1e-9)
    return (data, src) if ok else None


FITS_EXTENSIONS = (".fits", ".fit", ".fits.gz")
_EXTENSIONS = (".nrrd", ".nhdr", ".nii", ".nii.gz", *FITS_EXTENSIONS, ".npy", ".npz", ".raw",
               ".zarr")


def _kind(path: str) -> str:
    low = path.lower().rstrip("/" + os.sep)  # a .zarr folder may be named with a slash
    for ext in sorted(_EXTENSIONS, key=len, reverse=True):
        if low.endswith(ext):
            return ext
    raise ValueError(f"path: unknown volume extension in {os.path.basename(path)!r}; "
                     f"expected one of {', '.join(_EXTENSIONS)}")


def load(path, **hints) -> Volume:
    """Read a volume, choosing the format from the extension.

    ``hints`` fill in what a format lacks: ``spacing`` and ``origin`` (any
    format without them; they override nothing a header states unless given),
    and for ``.raw`` files ``shape=(nz, ny, nx)``, ``dtype``, ``byteorder``
    (``'little'``/``'big'``) and ``offset`` (header bytes to skip). Raw files
    named like ``name_256x256x128_uint8.raw`` (x × y × z) need no hints.

    NIfTI affines and NRRD ``space directions`` that permute or flip the
    axes are applied losslessly: the samples are transposed and flipped so
    that the grid runs along +x, +y, +z of the file's world (NIfTI: RAS+, +x
    from the patient's left to right; NRRD: its ``space``, e.g. LPS) with
    positive spacing and the origin at the first sample. The file's affine
    and the transform stay on the Volume (``source_affine``,
    ``orientation``) and :func:`save` to NIfTI/NRRD writes them back. An
    oblique (rotating) affine is not resampled: one
    :class:`ObliqueAffineWarning`, and the voxel size and translation only.

    A bricked ``.zarr`` store (:func:`fieldray.bricks.write_bricked`) loads
    lazily: shape, spacing, origin, :attr:`~Volume.range` and
    :attr:`~Volume.robust_range` come from its metadata, the samples are read
    (from the bricks) when ``volume.array`` is first touched, and
    ``volume.bricks`` is its :class:`~fieldray.bricks.BrickStore`. Other Zarr
    arrays (a root array, or an OME-Zarr group: its first ``multiscales``
    level, with spacing and origin from its ``scale`` and ``translation``)
    are read whole.
    """
    path = os.fspath(path)
    kind = _kind(path)
    reader = {".nrrd": _load_nrrd, ".nhdr": _load_nrrd, ".nii": _load_nifti,
              ".nii.gz": _load_nifti, ".fits": _load_fits, ".fit": _load_fits,
              ".fits.gz": _load_fits, ".npy": _load_npy, ".npz": _load_npz,
              ".raw": _load_raw, ".zarr": _load_zarr}[kind]
    allowed = {"spacing", "origin"} | ({"shape", "dtype", "byteorder", "offset"}
                                       if kind == ".raw" else set())
    unknown = set(hints) - allowed
    if unknown:
        raise TypeError(f"load: unknown hint(s) {sorted(unknown)} for {kind} files; "
                        f"expected {sorted(allowed)}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"path: no such file {path!r}")
    return reader(path, **hints)


def save(volume, path, **options) -> None:
    """Write ``volume`` (a :class:`Volume` or array) in the format of the
    extension. NRRD takes ``encoding='raw'|'gzip'`` (default gzip); FITS takes
    ``header=`` (an astropy Header, e.g. the observation's WCS, kept as is);
    ``.zarr`` writes a bricked store (:func:`fieldray.bricks.write_bricked`,
    brick 128, whose options it takes; an existing store is replaced, as
    other formats replace a file)."""
    if not isinstance(volume, Volume):
        volume = Volume(volume)
    path = os.fspath(path)
    kind = _kind(path)
    if kind == ".zarr":  # a folder, written atomically by write_bricked itself
        from .bricks import write_bricked

        write_bricked(volume, path, **{"overwrite": True, **options})
        return
    writer = {".nrrd": _save_nrrd, ".nhdr": _save_nrrd, ".nii": _save_nifti,
              ".nii.gz": _save_nifti, ".fits": _save_fits, ".fit": _save_fits,
              ".fits.gz": _save_fits, ".npy": _save_npy, ".npz": _save_npz,
              ".raw": _save_raw}[kind]
    with atomic_output(path) as tmp:
        writer(volume, tmp, **options)


def check_folder(path, name: str = "path") -> str:
    """The folder ``path`` will be written in, which must exist: checked
    before long work, so that the work does not fail at its end."""
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{name}: directory {folder!r} does not exist")
    return folder


@contextlib.contextmanager
def atomic_output(path):
    """Write ``path`` completely or not at all: ``with atomic_output(path) as
    tmp:`` yields a path of the same name in a fresh scratch folder beside
    ``path`` (same file system; libraries that pick the format by extension,
    or write detached parts next to it, work unchanged). When the block ends
    normally every file written there is moved into place with
    :func:`os.replace`, the named file last (so an ``.nhdr`` header never
    names data that is not there yet); when it raises (an error, Ctrl-C),
    everything written is removed and an existing file under the final name
    is left as it was. Readers never see a half-written file.

    Files moved into place get the mode other tools give a new file,
    ``0o666 & ~umask`` (folders ``0o777 & ~umask``), whatever the library
    that wrote them chose (``mkstemp`` and some writers create ``0o600``)."""
    path = os.fspath(path)
    target_dir = check_folder(path)
    name = os.path.basename(path)
    scratch = tempfile.mkdtemp(dir=target_dir, prefix=".fieldray-")
    try:
        yield os.path.join(scratch, name)
        file_mode, dir_mode = 0o666 & ~_umask(), 0o777 & ~_umask()
        for part in sorted(os.listdir(scratch), key=lambda n: n == name):
            src = os.path.join(scratch, part)
            if not os.path.islink(src):
                os.chmod(src, dir_mode if os.path.isdir(src) else file_mode)
            os.replace(os.path.join(scratch, part), os.path.join(target_dir, part))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _umask() -> int:
    """The process umask, read without changing it where the system allows
    (``os.umask`` can only be read by setting it, which races with threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _volume(array, path: str, spacing, origin, hints: dict) -> Volume:
    spacing = hints.get("spacing", spacing)
    origin = hints.get("origin", origin)
    try:
        return Volume(array, spacing=spacing, origin=origin)
    except ValueError as e:
        raise FormatError(f"{path}: {e}") from None


# -- NRRD -------------------------------------------------------------------

def _load_nrrd(path: str, **hints) -> Volume:
    import nrrd

    try:
        data, header = nrrd.read(path, index_order="C")
    except Exception as e:  # pynrrd raises many types for broken files
        raise FormatError(f"{path}: not a readable NRRD file ({type(e).__name__}: {e})") from e
    if data.ndim != 3:
        raise FormatError(f"{path}: expected a 3-D scalar NRRD, got dimension {data.ndim}")
    spacing, origin = (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)
    if "space origin" in header:
        origin = tuple(float(v) for v in header["space origin"])
    dirs = header.get("space directions")
    if dirs is not None:
        dirs = np.asarray(dirs, dtype=np.float64)
        rows = [r for r in dirs if np.all(np.isfinite(r))]
        if len(rows) == 3 and len(rows[0]) == 3:
            # Row n of "space directions" is the world step of file axis n
            # (x fastest); the file's samples in [i, j, k] order are data.T.
            affine = np.eye(4)
            affine[:3, :3] = np.asarray(rows).T
            affine[:3, 3] = origin
            space = header.get("space")
            space = _NRRD_SPACES.get(str(space).lower()) if space is not None else None
            return _orient(data.T, affine, path, space, hints)
    elif "spacings" in header:
        spacing = tuple(float(v) for v in header["spacings"])
    return _volume(data, path, spacing, origin, hints)


def _save_nrrd(volume: Volume, path: str, encoding: str = "gzip") -> None:
    import nrrd

    if encoding not in ("raw", "gzip"):
        raise ValueError(f"encoding: expected 'raw' or 'gzip', got {encoding!r}")
    source = _source_layout(volume)
    if source is not None:
        # Back in the source's layout, with its space directions and origin.
        data, affine = source
        data = np.ascontiguousarray(data.T)
    else:
        data, affine = np.asarray(volume.array), volume.affine
    header = {
        "space dimension": 3,
        "space directions": affine[:3, :3].T.copy(),
        "space origin": affine[:3, 3].copy(),
        "encoding": encoding,
        "kinds": ["domain", "domain", "domain"],
    }
    if volume.source_space in _NRRD_SPACE_NAMES:
        del header["space dimension"]
        header["space"] = _NRRD_SPACE_NAMES[volume.source_space]
    nrrd.write(path, data, header, index_order="C",
               detached_header=path.lower().endswith(".nhdr"))


# -- NIfTI ------------------------------------------------------------------

def _load_nifti(path: str, **hints) -> Volume:
    import nibabel as nib

    try:
        img = nib.load(path)
        data = np.asarray(img.dataobj)
    except Exception as e:
        raise FormatError(f"{path}: not a readable NIfTI file ({type(e).__name__}: {e})") from e
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise FormatError(f"{path}: expected a 3-D scalar image, got shape {data.shape}")
    # NIfTI's world is RAS+ (+x towards the patient's right); data is [i, j, k].
    return _orient(data, img.affine, path, "RAS", hints)


_TO_RAS = {"RAS": np.eye(4), "LPS": np.diag([-1.0, -1.0, 1.0, 1.0]),
           "LAS": np.diag([-1.0, 1.0, 1.0, 1.0])}


def _save_nifti(volume: Volume, path: str) -> None:
    import nibabel as nib

    source = _source_layout(volume)
    if source is not None:
        data, affine = source  # the source's layout and voxel-to-world mapping
    else:
        data, affine = np.asarray(volume.array).T, volume.affine
    if volume.source_space in _TO_RAS:  # NIfTI's world is RAS+
        affine = _TO_RAS[volume.source_space] @ affine
    img = nib.Nifti1Image(data, affine)
    img.header.set_xyzt_units("mm")
    nib.save(img, path)


# -- NumPy ------------------------------------------------------------------

def _load_npy(path: str, **hints) -> Volume:
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:
        raise FormatError(f"{path}: not a readable .npy file ({type(e).__name__}: {e})") from e
    return _volume(data, path, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), hints)


def _save_npy(volume: Volume, path: str) -> None:
    if volume.spacing != (1.0, 1.0, 1.0) or volume.origin != (0.0, 0.0, 0.0):
        warnings.warn(".npy files store no spacing or origin; use .npz, .nrrd or .nii to "
                      "keep them", stacklevel=3)
    with open(path, "wb") as f:
        np.save(f, volume.array)


# -- FITS -------------------------------------------------------------------

def read_fits(path: str, ndims: tuple, what: str):
    """``(data as float32, header)`` of the first HDU whose data has one of
    ``ndims`` dimensions (``what`` names it in the error)."""
    from astropy.io import fits

    try:
        with fits.open(path) as hdul:
            hdu = next((h for h in hdul if h.data is not None and h.data.ndim in ndims), None)
            if hdu is None:
                raise FormatError(f"{path}: no {what} in the FITS file")
            return np.array(hdu.data, dtype=np.float32), hdu.header.copy()
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: not a readable FITS file ({type(e).__name__}: {e})") from e


def _load_fits(path: str, **hints) -> Volume:
    data, head = read_fits(path, (3,), "3-D data cube")
    spacing = tuple(abs(float(head.get(f"CDELT{i}", 1.0))) or 1.0 for i in (1, 2, 3))
    return _volume(data, path, spacing, (0.0, 0.0, 0.0), hints)


def _save_fits(volume: Volume, path: str, header=None) -> None:
    from astropy.io import fits

    head = fits.Header() if header is None else header.copy()
    hdu = fits.PrimaryHDU(np.asarray(volume.array), header=head)
    for i, s in enumerate(volume.spacing, start=1):
        hdu.header.setdefault(f"CDELT{i}", float(s))
    hdu.writeto(path)


def _load_npz(path: str, **hints) -> Volume:
    try:
        with np.load(path, allow_pickle=False) as z:
            if "data" not in z:
                raise KeyError("no 'data' array")
            data = z["data"]
            spacing = tuple(z["spacing"]) if "spacing" in z else (1.0, 1.0, 1.0)
            origin = tuple(z["origin"]) if "origin" in z else (0.0, 0.0, 0.0)
    except Exception as e:
        raise FormatError(f"{path}: not a readable fieldray .npz file "
                          f"({type(e).__name__}: {e})") from e
    return _volume(data, path, spacing, origin, hints)


def _save_npz(volume: Volume, path: str) -> None:
    with open(path, "wb") as f:
        np.savez_compressed(f, data=volume.array, spacing=np.asarray(volume.spacing),
                            origin=np.asarray(volume.origin))


# -- raw --------------------------------------------------------------------

_RAW_NAME = re.compile(r"(\d+)x(\d+)x(\d+)_(u?int\d+|float\d+)", re.IGNORECASE)


def raw_layout(path: str, shape=None, dtype=None, byteorder: str = "little",
               offset: int = 0):
    """``(shape, dtype with its byte order, offset)`` of a headerless raw
    file, from the hints or a name like ``name_256x256x128_uint8.raw``,
    checked against the file's size (what :func:`load` and
    :func:`fieldray.bricks.write_bricked`, through ``np.memmap``, read)."""
    if shape is None or dtype is None:
        m = _RAW_NAME.search(os.path.basename(path))
        if m is None:
            raise ValueError(f"{path}: raw files need shape=(nz, ny, nx) and dtype= hints "
                             "(or a name like 'data_256x256x128_uint8.raw', x × y × z)")
        nx, ny, nz = (int(v) for v in m.groups()[:3])
        shape = shape if shape is not None else (nz, ny, nx)
        dtype = dtype if dtype is not None else m.group(4).lower()
    try:
        shape = tuple(int(s) for s in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape: expected (nz, ny, nx), got {shape!r}") from None
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"shape: expected three positive sizes (nz, ny, nx), got {shape}")
    if byteorder not in ("little", "big"):
        raise ValueError(f"byteorder: expected 'little' or 'big', got {byteorder!r}")
    try:
        dt = np.dtype(dtype).newbyteorder("<" if byteorder == "little" else ">")
    except TypeError:
        raise ValueError(f"dtype: expected a numpy dtype name, got {dtype!r}") from None
    offset = int(offset)
    expected = int(np.prod(shape)) * dt.itemsize + offset
    actual = os.path.getsize(path)
    if actual != expected:
        raise ValueError(f"{path}: size is {actual} bytes, but shape {shape} of {dt.name} "
                         f"with offset {offset} needs {expected} bytes")
    return shape, dt, offset


def _load_raw(path: str, shape=None, dtype=None, byteorder: str = "little", offset: int = 0,
              **hints) -> Volume:
    shape, dt, offset = raw_layout(path, shape, dtype, byteorder, offset)
    data = np.fromfile(path, dtype=dt, offset=offset).reshape(shape)
    if not dt.isnative:
        data = data.astype(dt.newbyteorder("="))
    return _volume(data, path, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), hints)


def _save_raw(volume: Volume, path: str) -> None:
    with open(path, "wb") as f:
        np.asarray(volume.array).astype(volume.dtype.newbyteorder("<"), copy=False).tofile(f)


# -- Zarr -------------------------------------------------------------------

def _load_zarr(path: str, **hints) -> Volume:
    from .bricks import BrickStore, is_bricked
    from .resources import check_memory

    if is_bricked(path):
        store = BrickStore(path)
        if hints:  # the hints win, as for other formats (the store keeps its own)
            return store.lazy_volume(hints.get("spacing"), hints.get("origin"))
        return store.volume
    arr, spacing, origin = open_zarr_array(path)
    check_memory(float(np.prod(arr.shape)) * np.dtype(arr.dtype).itemsize, "path",
                 f"the {arr.shape} array of {path}")
    try:
        data = np.asarray(arr[0:arr.shape[0]])
    except Exception as e:
        raise FormatError(f"{path}: not a readable Zarr array ({type(e).__name__}: {e})") from e
    return _volume(data, path, spacing, origin, hints)


class _Leading:
    """A Zarr array with leading axes of size 1 (OME's t, c) seen as 3-D:
    ``a[z0:z1]`` reads rows of the last three axes."""

    def __init__(self, arr, lead: int):
        self._arr, self._lead = arr, lead
        self.shape, self.dtype = tuple(arr.shape[lead:]), arr.dtype

    def __getitem__(self, rows):
        return self._arr[(0,) * self._lead + (rows,)]


def open_zarr_array(path: str):
    """``(array, spacing, origin)`` of a Zarr store that is not a bricked
    fieldray store: a root array (spacing 1, origin 0), or a group with OME
    ``multiscales`` metadata (0.4 or 0.5: its first level, and the ``scale``
    and ``translation`` of that level and of the multiscale) or an array
    ``"0"``. ``array[z0:z1]`` reads rows; nothing else is read here."""
    import zarr

    try:
        node = zarr.open(path, mode="r")
    except Exception as e:
        raise FormatError(f"{path}: not a readable Zarr store ({type(e).__name__}: {e})") \
            from e
    spacing, origin = (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)
    if isinstance(node, zarr.Array):
        arr, axes = node, None
    else:
        attrs = dict(node.attrs)
        ms = (attrs.get("ome") or {}).get("multiscales") or attrs.get("multiscales")
        try:
            if ms:
                m = ms[0]
                level = m["datasets"][0]
                arr, axes = node[level["path"]], m.get("axes")
                scale, shift = _ome_transform(level.get("coordinateTransformations", []),
                                              m.get("coordinateTransformations", []),
                                              arr.ndim)
                spacing, origin = tuple(scale[-3:][::-1]), tuple(shift[-3:][::-1])
            elif "0" in node:
                arr, axes = node["0"], None
            else:
                raise KeyError("no array '0' and no OME multiscales metadata")
        except (KeyError, TypeError, IndexError, ValueError) as e:
            raise FormatError(f"{path}: not a readable OME-Zarr group "
                              f"({type(e).__name__}: {e})") from None
    lead = arr.ndim - 3
    if lead < 0 or any(n != 1 for n in arr.shape[:lead]):
        raise FormatError(f"{path}: expected a 3-D array [z, y, x] (leading axes of size 1 "
                          f"allowed), got shape {arr.shape}")
    if axes:
        names = [a.get("name") if isinstance(a, dict) else a for a in axes][lead:]
        if set(names) == {"x", "y", "z"} and names != ["z", "y", "x"]:
            raise FormatError(f"{path}: expected the spatial axes in the order z, y, x, "
                              f"got {names}")
    return (arr if lead == 0 else _Leading(arr, lead)), spacing, origin


def _ome_transform(level: list, multiscale: list, ndim: int):
    """Per-axis ``(scale, translation)`` of an OME level: its own
    transformations, then those of the multiscale."""
    scale, shift = np.ones(ndim), np.zeros(ndim)
    for t in list(level) + list(multiscale):
        if t.get("type") == "scale":
            s = np.asarray(t["scale"], dtype=np.float64)
            scale, shift = scale * s, shift * s
        elif t.get("type") == "translation":
            shift = shift + np.asarray(t["translation"], dtype=np.float64)
    return [float(v) for v in scale], [float(v) for v in shift]
