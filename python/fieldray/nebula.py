"""Nebula reconstruction from one telescope image (thesis ch. 7): the image
is assumed to be an emission-only projection of a volume with spherical or
axial symmetry; virtual cameras around that symmetry see the same image, and
:func:`fieldray.tomo.reconstruct` finds the sparsest non-negative volume that
explains all of them (optionally reproducing the Earth view exactly).

Geometry: the Earth view looks along +y with +z up, so image columns are x
and image rows are z (row 0 at the top); the volume is ``[z, y, x]`` of
``size`` voxels per side, one voxel per (resampled) pixel.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from . import tomo
from ._checks import count, number
from .io import FITS_EXTENSIONS, FormatError, read_fits

IMAGE_EXTENSIONS = (*FITS_EXTENSIONS, ".png", ".jpg", ".jpeg", ".tif", ".tiff")


def image_encoding(path) -> str:
    """How :func:`load_image` reads ``path``'s pixel values: ``"srgb"`` for
    8-bit images (PNG, JPEG, TIFF: display-encoded, decoded to linear light
    on input) and 16-bit PNG, ``"linear"`` for FITS and for 16-bit or
    floating-point TIFF (the outputs of astronomical pipelines)."""
    path = os.fspath(path)
    low = path.lower()
    if low.endswith(FITS_EXTENSIONS):
        return "linear"
    from PIL import Image

    try:
        with Image.open(path) as im:
            deep = im.mode in ("I;16", "I;16B", "I;16L", "I", "F")
    except OSError as e:
        raise FormatError(f"{path}: not a readable image ({e})") from e
    return "linear" if deep and low.endswith((".tif", ".tiff")) else "srgb"


def load_image(path, encoding: str = "auto"):
    """``(image, header)``: a float32 ``(h, w)`` or ``(h, w, 3)`` image of
    linear intensities (row 0 at the top) and the FITS header (``None`` for
    other formats). ``encoding``: ``"auto"`` (:func:`image_encoding`),
    ``"srgb"`` (decode the sRGB curve) or ``"linear"`` (values as they are).
    An alpha channel (a PNG with a transparent sky) is coverage: the colour
    is multiplied by it, so transparent pixels are empty sky (zero)."""
    if encoding not in ("auto", "srgb", "linear"):
        raise ValueError(f"encoding: expected 'auto', 'srgb' or 'linear', got {encoding!r}")
    path = os.fspath(path)
    low = path.lower()
    if not low.endswith(IMAGE_EXTENSIONS):
        raise ValueError(f"IMAGE: expected one of {', '.join(IMAGE_EXTENSIONS)}, got "
                         f"{os.path.basename(path)!r}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"IMAGE: no such file {path!r}")
    if low.endswith(FITS_EXTENSIONS):
        data, header = read_fits(path, (2, 3), "image")
        if data.ndim == 3:  # (channels, h, w) in FITS order
            if data.shape[0] != 3:
                raise FormatError(f"{path}: expected a 2-D image or 3 colour planes, got "
                                  f"shape {data.shape}")
            data = np.moveaxis(data, 0, -1)
        # FITS rows run bottom-up.
        return np.ascontiguousarray(data[::-1]), header
    from PIL import Image

    from .image import srgb_to_linear

    srgb = (image_encoding(path) if encoding == "auto" else encoding) == "srgb"
    try:
        with Image.open(path) as im:
            im.load()
            alpha = None
            if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                data = np.asarray(im, dtype=np.float32)
                if srgb:  # 16-bit display-encoded: 0..65535
                    data = data / 65535.0
            elif "A" in im.getbands() or "transparency" in im.info:
                rgba = np.asarray(im.convert("RGBA"), dtype=np.float32) / 255.0
                data, alpha = rgba[..., :3], rgba[..., 3:]
            else:
                data = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    except OSError as e:
        raise FormatError(f"{path}: not a readable image ({e})") from e
    if srgb:
        data = srgb_to_linear(np.clip(data, 0, 1)).astype(np.float32)
    if alpha is not None:  # coverage multiplies linear light
        data = data * alpha
    if data.ndim == 3 and np.allclose(data[..., 0], data[..., 1]) and \
            np.allclose(data[..., 1], data[..., 2]):
        data = data[..., 0]
    return np.ascontiguousarray(data, dtype=np.float32), None


def prepare_image(image, background="auto", star_mask: float | None = None,
                  dilate: int = 2) -> np.ndarray:
    """Subtract the background (``"auto"``: the median of the image's border;
    a number; ``None``, ``"none"`` or ``"transparent"``: the sky is already
    zero, as where a PNG's alpha is 0, and nothing is subtracted) and
    optionally remove stars (point sources, which no symmetric volume
    explains: they become streaks and rings in the other views). A star is a
    pixel whose brightness (the sum of the channels) stands out of its
    5 × 5 median by more than ``star_mask`` robust standard deviations of
    that difference (the noise) and by more than half the median itself (a
    peak the nebula's own filaments, wider than a few pixels, do not make);
    the stars,
    dilated by ``dilate`` pixels, are replaced by the mean of the pixels
    around them that are not stars. ``star_mask=None`` keeps every pixel.
    NaN or infinite pixels (a FITS file's blanks) are filled the same way,
    with a warning. Clipped at 0."""

    if isinstance(background, str) and background.lower() in ("none", "transparent"):
        background = None
    elif isinstance(background, str) and background != "auto":
        raise ValueError(f"background: expected 'auto', 'none', 'transparent' or a number, "
                         f"got {background!r}")
    img = np.asarray(image, dtype=np.float32)
    if img.ndim not in (2, 3) or min(img.shape[:2]) < 2:
        raise ValueError(f"image: expected (h, w) or (h, w, 3) with h, w >= 2, got {img.shape}")
    planes = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    # Blank pixels (NaN in FITS): filled from the pixels around them, as stars
    # are, so that they neither stop the run nor leave dark holes.
    blank = ~np.all(np.isfinite(img), axis=-1) if img.ndim == 3 else ~np.isfinite(img)
    if blank.all():
        raise ValueError("image: no finite pixels (all NaN or infinite)")
    if blank.any():
        import warnings

        warnings.warn(f"image: {int(blank.sum())} NaN or infinite pixels (blanks) filled "
                      f"from the pixels around them", stacklevel=2)
        planes = [fill_masked(p, blank) for p in planes]
    out = []
    for p in planes:
        if background == "auto":
            border = np.concatenate([p[0], p[-1], p[:, 0], p[:, -1]])
            p = p - float(np.median(border))
        elif background is not None:
            p = p - number(background, "background")
        out.append(p)
    if star_mask is not None:  # found in the sum of the channels: stars are white-ish
        stars = star_pixels(np.sum(out, axis=0), star_mask, dilate)
        out = [fill_masked(p, stars) for p in out]
    out = [np.maximum(p, 0).astype(np.float32) for p in out]
    res = out[0] if img.ndim == 2 else np.stack(out, -1)
    if not np.any(res > 0):
        raise ValueError("image: nothing left above the background (all pixels zero)")
    return res


def star_pixels(p, k: float = 5.0, dilate: int = 2) -> np.ndarray:
    """The boolean mask of stars in one plane (see :func:`prepare_image`)."""
    from scipy import ndimage

    k = number(k, "star_mask", 0.0, lo_open=True)
    local = ndimage.median_filter(p, size=5, mode="nearest")
    d = p - local
    noise = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    stars = (d > k * max(noise, 1e-12 * max(float(np.abs(p).max()), 1e-30))) & \
        (d > 0.5 * np.maximum(local, 0))
    if dilate > 0 and stars.any():
        stars = ndimage.binary_dilation(stars, iterations=int(dilate))
    return stars


def fill_masked(p, mask) -> np.ndarray:
    """``p`` with the pixels under ``mask`` replaced by the mean of the
    unmasked pixels in a 9 × 9 window (normalized convolution), the window
    doubled where a masked area is wider than that."""
    from scipy import ndimage

    if not mask.any():
        return p
    keep = (~mask).astype(np.float64)
    out = p.astype(np.float64).copy()
    todo = mask.copy()
    size = 9
    while todo.any() and size <= 2 * max(p.shape):
        num = ndimage.uniform_filter(np.where(mask, 0.0, out), size, mode="nearest")
        den = ndimage.uniform_filter(keep, size, mode="nearest")
        ok = todo & (den > 1e-6)
        out[ok] = num[ok] / den[ok]
        todo &= ~ok
        size *= 2
    return out.astype(np.float32)


def views_for(symmetry: str, n: int, axis_angle: float = 0.0, jitter: float = 0.0,
              seed: int = 0, inclination: float = 0.0) -> list:
    """The virtual cameras of Section 7.3 (view 0 = the Earth view)."""
    if symmetry == "spherical":
        return tomo.spherical_views(n, seed=seed)
    if symmetry == "axial":
        return tomo.axial_views(n, axis_angle=axis_angle, jitter=jitter, seed=seed,
                                inclination=inclination)
    raise ValueError(f"symmetry: expected 'spherical' or 'axial', got {symmetry!r}")


def _turned(symmetry: str, axis_angle: float, jitter: float, inclination: float) -> bool:
    """Whether the solve runs on a grid turned to a tilted in-plane axis."""
    return symmetry == "axial" and not jitter and not inclination and float(axis_angle) % 90 != 0


@dataclass
class Plan:
    """What a reconstruction will cost (see :func:`plan`)."""

    size: int
    seconds: float
    solver: str          # "slices" (the fast path), "3D" or "3D (GPU)"
    pass_seconds: float  # one forward + adjoint projection at ``size``
    vector_seconds: float  # FISTA's vector passes of one iteration at ``size``
    memory: float        # bytes, about
    auto: bool           # size chosen from the time budget
    side: int            # the image's larger side

    def describe(self, views: int, iterations: int, channels: int) -> str:
        from .progress import duration

        how = ""
        if self.auto:
            how = " (the image's side" if self.size == self.side else \
                " (less than the image's side, to fit the time budget"
            how += "; --size to choose)"
        per = f" x {channels} channels" if channels > 1 else ""
        return (f"{self.size}^3 voxels{how}, {views} views, {iterations} iterations{per}, "
                f"{self.solver} projector: about {duration(self.seconds)}")


def _memory(size: int, views: int, channels: int = 1) -> float:
    # FISTA's volumes (x, x_prev, y, the gradient and two temporaries) and
    # its image stacks (A x, A y, the data and a residual), float32, for
    # every channel (an RGB image's channels are reconstructed together).
    return 4.0 * channels * (6 * float(size) ** 3 + 4 * float(views) * size * size)


def plan(image_shape, symmetry: str = "axial", views: int = 64, iterations: int = 100,
         size: int | None = None, budget: float = 300.0, axis_angle: float = 0.0,
         jitter: float = 0.0, inclination: float = 0.0, constrain_front: bool = False,
         inner: int = 4, seed: int = 0, device: str = "cpu") -> Plan:
    """The cost of :func:`reconstruct_nebula` on an image of ``image_shape``
    (``(h, w)`` or ``(h, w, 3)``): one projection pass is timed on a small
    grid (a fraction of a second) and scaled with the voxels and views (the
    work of both projectors grows as size³ × views), times the passes of the
    Lipschitz estimate and of every iteration and channel. With ``size=None``
    the size is chosen: the image's side, or the largest side whose estimate
    fits 80 % of ``budget`` seconds (at least 16). An estimate, not a promise: it is
    printed so that a run that will take long says so at once.

    The model: 11 projection passes for the Lipschitz constant, then per
    iteration and channel one pass (more with ``constrain_front``) and
    FISTA's vector passes over the volume and the images, each timed on the
    small grid and scaled by its element count."""
    import time

    shape = tuple(int(v) for v in image_shape)
    if len(shape) not in (2, 3) or min(shape[:2]) < 2:
        raise ValueError(f"image_shape: expected (h, w) or (h, w, 3), got {image_shape!r}")
    channels = 1 if len(shape) == 2 else shape[2]
    side = max(shape[:2])
    budget = number(budget, "budget", 0.0, lo_open=True)
    turn = _turned(symmetry, axis_angle, jitter, inclination)
    cal_views = views_for(symmetry, views, 0.0 if turn else axis_angle, jitter, seed,
                          inclination)
    probe = tomo.Projector((8,) * 3, cal_views, (8, 8), device=device)
    solver = "slices" if probe.slice_axis and probe.device != "gpu" else "3D"
    if probe.device == "gpu":
        solver = "3D (GPU)"
    # Timed where the fixed costs no longer dominate and the caches no longer
    # hold the arrays: up to 256^3 for the slices (a fraction of a second),
    # 64^3 and 8 views for the 3D projector (whose work is per view).
    s0 = min(side if size is None else int(size), 256 if solver == "slices" else 64)
    if solver != "slices":
        cal_views = cal_views[:8]
    op = tomo._operator(tomo.Projector((s0,) * 3, cal_views, (s0, s0), device=probe.device),
                        None)
    x = op.volume_in(np.ones((s0,) * 3, np.float32))
    best = np.inf
    for _ in range(2):
        t = time.perf_counter()
        op.adjoint(op.forward(x))
        best = min(best, time.perf_counter() - t)
    per_voxel_view = best / (s0 ** 3 * len(cal_views))
    # FISTA's vector passes per iteration: about three over the volume and
    # three over the image stack (timed as the momentum kernel's per element).
    from . import _native

    a, b, c = (np.ones(s0 ** 3, np.float32) for _ in range(3))
    t = time.perf_counter()
    _native.fista_momentum(a, b, c, 0.5)
    per_element = (time.perf_counter() - t) / s0 ** 3
    iterations_done = channels * int(iterations)
    factor = 1.0 + (0.15 * inner if constrain_front else 0)

    def pass_seconds(n):
        return per_voxel_view * float(n) ** 3 * views

    def vector_seconds(n):
        return per_element * 3 * (float(n) ** 3 + views * float(n) ** 2)

    def seconds(n):
        return 11 * pass_seconds(n) + iterations_done * (factor * pass_seconds(n)
                                                         + vector_seconds(n))

    auto = size is None
    if auto:
        # 80 % of the budget: the estimate leaves out set-up and the preview,
        # and runs measured up to 20 % over it.
        aim = 0.8 * budget
        n = side
        while n > 16 and seconds(n) > aim:  # (about cubic: few steps)
            n = max(16, min(n - 1, int(n * (aim / seconds(n)) ** (1 / 3))))
        size = min(n, side)
    size = int(size)
    return Plan(size=size, seconds=seconds(size), solver=solver,
                pass_seconds=pass_seconds(size), vector_seconds=vector_seconds(size),
                memory=_memory(size, views, channels), auto=auto,
                side=side)


def resample(image, size: int) -> np.ndarray:
    """The image scaled to ``size × size`` pixels (bilinear; a non-square
    image is padded with zeros to a square first, centred)."""
    from scipy import ndimage

    h, w = image.shape[:2]
    m = max(h, w)
    pad = [((m - h) // 2, m - h - (m - h) // 2), ((m - w) // 2, m - w - (m - w) // 2)]
    if image.ndim == 3:
        pad.append((0, 0))
    sq = np.pad(image, pad)
    if m == size:
        return sq.astype(np.float32)
    f = size / m
    zoom = (f, f) + ((1,) if image.ndim == 3 else ())
    return np.clip(ndimage.zoom(sq, zoom, order=1), 0, None).astype(np.float32)


def _warn_off_centre(img, upright: bool) -> None:
    """Warn when the light's centroid lies off the image centre, through
    which the symmetry's axis or centre passes (``img``: the image as
    solved; ``upright``: an axial symmetry whose axis runs vertically
    through it): the model would be of another object, with only a high
    residual to show for it."""
    light = np.sum(img, axis=-1) if img.ndim == 3 else img
    light = np.maximum(light, 0)
    total = float(light.sum())
    if total <= 0:
        return
    h, w = light.shape
    cy = (float((light.sum(axis=1) * np.arange(h)).sum()) / total - (h - 1) / 2) / h
    cx = (float((light.sum(axis=0) * np.arange(w)).sum()) / total - (w - 1) / 2) / w
    # Along an upright axis a nebula may be brighter at one end: only the
    # offset across it counts.
    off = abs(cx) if upright else float(np.hypot(cx, cy))
    if off > 0.1:
        import warnings

        warnings.warn(f"image: the light's centroid lies {off:.0%} of the image's size off "
                      f"the image centre{' (across the axis)' if upright else ''}, through "
                      f"which the symmetry passes: crop or pad the image so that the nebula "
                      f"is centred", stacklevel=3)


def reconstruct_nebula(image, symmetry: str = "axial", views: int = 64, size: int | None = None,
                       gamma=0.0, constrain_front: bool = False, inner: int = 4,
                       iterations: int = 100, axis_angle: float = 0.0, jitter: float = 0.0,
                       seed: int = 0, callback=None, x0=None, checkpoint=None,
                       resume: bool = False, checkpoint_every: int | None = None,
                       inclination: float = 0.0, comm=None, device: str = "cpu"):
    """Reconstruct a volume ``[z, y, x]`` (``[z, y, x, 3]`` for an RGB image)
    from one prepared image. ``gamma``: a number, a per-voxel array, or
    ``"radial:K"`` for :func:`fieldray.tomo.radial_gamma`. ``callback(channel,
    iteration, x, info)`` may return False to stop; ``x0`` (a volume) starts
    from a guess; ``iterations`` is a number, or one per channel. Returns
    ``(volume, [ReconstructionInfo per channel])``.

    ``comm`` (an mpi4py communicator, every rank calling alike): the ranks
    reconstruct together (:func:`fieldray.tomo.reconstruct`); rank 0 writes
    the checkpoint.

    ``device`` (``"cpu"``, ``"gpu"``, ``"auto"``): where the projector runs
    (:class:`fieldray.tomo.Projector`; views along one axis keep the CPU's
    slice fast path under ``"auto"``).

    An RGB image with one iteration count is reconstructed in one run, its
    channels sharing every traversal of the projector (the same result as
    channel by channel, which per-channel ``iterations`` or a checkpoint of
    such a run still use).

    Long runs: with ``checkpoint`` (a path, ``.npz``) the state of every
    channel is written there, atomically, when the run is interrupted
    (Ctrl-C or an error, re-raised), every ``checkpoint_every`` iterations
    and when a channel ends; ``resume=True`` continues from that file, with
    ``iterations`` counted from the start, and gives the result of the
    uninterrupted run. The file is left in place at the end (a rerun with
    ``resume=True`` returns at once): delete it once the model is saved.
    ``fieldray nebula`` writes ``OUTPUT.checkpoint.npz`` this way and
    ``--resume`` continues it.

    An axial symmetry axis at an angle (``axis_angle`` not a multiple of 90°,
    no ``jitter``) is solved on a grid aligned with it, so that the slice fast
    path applies: the image is turned to make the axis vertical and the
    model turned back (bilinear resampling; the image corners outside the
    inscribed circle are lost). ``x0`` and the ``x`` the callback sees are in
    that aligned frame. ``inclination`` tilts the axis towards the observer
    (see :func:`fieldray.tomo.axial_views`; the 3D projector, slower).

    ``size=None`` is the image's larger side; :func:`plan` estimates the
    time of a run beforehand and chooses a size within a time budget."""
    img = np.asarray(image, dtype=np.float32)
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"image: expected (h, w) or (h, w, 3), got shape {img.shape} (an "
                         f"alpha channel: load_image multiplies it in)")
    size = count(size or max(img.shape[:2]), "size")
    if size < 4:
        raise ValueError(f"size: expected at least 4 voxels, got {size}")
    views = count(views, "views", 1)
    from .resources import check_memory

    check_memory(_memory(size, views, 1 if img.ndim == 2 else img.shape[2]), "size",
                 f"a {size}^3 reconstruction with {views} views")
    img = resample(img, size)
    # A tilted axis (no jitter): turn the image so that the axis is vertical,
    # solve on the axis-aligned grid (the slice fast path), turn the model
    # back. Corners of the image outside the inscribed circle are lost.
    turn = _turned(symmetry, axis_angle, jitter, inclination)
    if turn:
        from scipy import ndimage

        img = np.clip(ndimage.rotate(img, float(axis_angle), reshape=False, order=1), 0, None)
    _warn_off_centre(img, symmetry == "axial" and not inclination and
                     (turn or float(axis_angle) % 360 == 0))
    proj = tomo.Projector((size, size, size),
                          views_for(symmetry, views, 0.0 if turn else axis_angle, jitter, seed,
                                    inclination),
                          (size, size), device=device)
    if isinstance(gamma, str):
        if not gamma.startswith("radial:"):
            raise ValueError(f"gamma: expected a number or 'radial:K', got {gamma!r}")
        gamma = tomo.radial_gamma(proj.volume_shape, float(gamma.split(":", 1)[1]))
    elif turn and np.ndim(gamma) == 3:
        gamma = np.clip(ndimage.rotate(np.asarray(gamma, np.float32), -float(axis_angle),
                                       axes=(0, 2), reshape=False, order=1), 0, None)
    planes = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    if resume and checkpoint is None:
        raise ValueError("resume: needs checkpoint= (the file to continue from)")
    if resume and x0 is not None:
        raise ValueError("x0, resume: give one start, not both")
    if checkpoint is not None and (comm is None or comm.Get_rank() == 0):
        from .io import check_folder

        check_folder(checkpoint, "checkpoint")  # (now, not at the first save)
    states = read_checkpoint(checkpoint, len(planes)) if resume else {}
    starts = [None] * len(planes) if x0 is None else \
        ([x0] if np.ndim(x0) == 3 else [x0[..., c] for c in range(x0.shape[-1])])
    its = list(iterations) if np.ndim(iterations) else [int(iterations)] * len(planes)
    if len(its) != len(planes):
        raise ValueError(f"iterations: expected a number or {len(planes)} (one per channel), "
                         f"got {len(its)}")
    # The same constant for every channel, and on resume the one the run used.
    lip = states[min(states)].info.lipschitz if states else \
        tomo.lipschitz_constant(proj, comm=comm)

    def save(c, state):
        states[c] = state
        if comm is None or comm.Get_rank() == 0:
            write_checkpoint(checkpoint, states, len(planes))

    if len(planes) > 1 and len(set(its)) == 1 and all(s.x.ndim == 4 for s in states.values()):
        # Every channel in one traversal per projection (one FISTA run on the
        # colour volume, the same iterates as channel by channel). A
        # checkpoint of such a run holds one state, as channel 0's.
        def joint_cb(i, x, infos):
            go = [callback(c, i, x[..., c], infos[c]) is not False for c in range(len(planes))]
            return all(go)

        x, infos = tomo.reconstruct(
            img, proj, gamma=gamma, iterations=its[0],
            constrain_view=0 if constrain_front else None, inner=inner if constrain_front else 0,
            callback=None if callback is None else joint_cb,
            x0=None if x0 is None else np.asarray(x0, np.float32), lipschitz=lip,
            resume=states.get(0), checkpoint=None if checkpoint is None else
            (lambda state: save(0, state)), checkpoint_every=checkpoint_every, comm=comm)
        if turn:
            x = np.clip(ndimage.rotate(x, float(axis_angle), axes=(0, 2), reshape=False,
                                       order=1), 0, None).astype(np.float32)
        return x, infos
    vols, infos = [], []
    for c, (p, start, n_it) in enumerate(zip(planes, starts, its, strict=False)):
        cb = None if callback is None else (lambda i, x, info, c=c: callback(c, i, x, info))
        x, info = tomo.reconstruct(p, proj, gamma=gamma, iterations=n_it,
                                   constrain_view=0 if constrain_front else None,
                                   inner=inner if constrain_front else 0, callback=cb,
                                   x0=start, lipschitz=lip, resume=states.get(c),
                                   checkpoint=None if checkpoint is None else
                                   (lambda state, c=c: save(c, state)),
                                   checkpoint_every=checkpoint_every, comm=comm)
        if turn:
            x = np.clip(ndimage.rotate(x, float(axis_angle), axes=(0, 2), reshape=False,
                                       order=1), 0, None).astype(np.float32)
        vols.append(x)
        infos.append(info)
    vol = vols[0] if len(vols) == 1 else np.stack(vols, -1)
    return vol, infos


_CHECKPOINT_FORMAT = "fieldray-nebula-checkpoint/1"


def write_checkpoint(path, states: dict, channels: int) -> None:
    """Write the :class:`fieldray.tomo.FistaState` of each started channel
    (``{channel: state}``) to ``path`` (``.npz``), atomically: an interrupted
    write leaves the previous checkpoint as it was."""
    from .io import atomic_output

    arrays = {"format": np.asarray(_CHECKPOINT_FORMAT), "channels": np.asarray(channels),
              "done": np.asarray(checkpoint_done(states, channels))}
    for c, state in states.items():
        arrays.update(state.to_arrays(f"c{c}_"))
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def read_checkpoint(path, channels: int | None = None) -> dict:
    """``{channel: FistaState}`` from a file of :func:`write_checkpoint`;
    ``channels``, if given, is checked against the file's."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"resume: no checkpoint {path!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != _CHECKPOINT_FORMAT:
                raise FormatError(f"{path}: not a fieldray nebula checkpoint (or one of an "
                                  f"older version); start again without resuming")
            n = int(z["channels"])
            if channels is not None and n != channels:
                raise ValueError(f"resume: the checkpoint {path!r} has {n} channel(s), the "
                                 f"image {channels}")
            return {c: tomo.FistaState.from_arrays(z, f"c{c}_", source=path)
                    for c in range(n) if f"c{c}_iteration" in z}
    except (FormatError, ValueError):
        raise
    except Exception as e:  # a broken zip
        raise FormatError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") \
            from e


def checkpoint_done(states, channels: int | None = None) -> list:
    """Iterations done per channel: of ``states`` (``{channel: state}``) or
    of the checkpoint file at ``states`` (a path), without loading volumes."""
    if isinstance(states, (str, os.PathLike)):
        with np.load(os.fspath(states), allow_pickle=False) as z:
            if "done" not in z:
                raise FormatError(f"{os.fspath(states)}: not a fieldray nebula checkpoint")
            return [int(d) for d in z["done"]]
    n = channels if channels is not None else max(states, default=-1) + 1
    if 0 in states and states[0].x.ndim == 4:  # every channel in one run
        return [states[0].iteration] * max(n, states[0].x.shape[-1])
    return [states[c].iteration if c in states else 0 for c in range(n)]


def preview_axis(symmetry: str, axis_angle: float = 0.0):
    """The axis a preview orbits about: for axial symmetry the in-plane
    direction perpendicular to the symmetry axis (an orbit about the axis
    itself shows the same picture in every frame), else the image's up."""
    if symmetry != "axial":
        return (0.0, 0.0, 1.0)
    a = np.radians(float(axis_angle))
    return (float(np.cos(a)), 0.0, float(-np.sin(a)))


def orbit_images(volume, frames: int = 36, axis=(0.0, 0.0, 1.0)) -> list:
    """Emission-only renders (exact line integrals, the model's own image
    formation) of ``volume`` from ``frames`` directions about ``axis`` (a
    world direction; x = image right, z = image up, y = the Earth view's
    line of sight), starting at the Earth view; all normalized to the
    brightest frame's peak (one exposure, so that the orbit shows how the
    brightness changes, and no frame clips: a bipolar nebula seen pole-on
    outshines its Earth view)."""
    vol = np.asarray(volume, np.float32)
    n = vol.shape[0]
    ax = tomo._unit(axis, "axis")
    d0, up0 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    views = []
    for k in range(frames):
        phi = 2 * np.pi * k / frames
        views.append((tuple(tomo._rotate(d0, ax, phi)), tuple(tomo._rotate(up0, ax, phi))))
    proj = tomo.Projector(vol.shape[:3], views, (n, n))
    stack = proj.forward(vol)  # an RGB model's channels in one traversal
    peak = max(float(stack.max()), 1e-30)
    return [np.clip(s / peak, 0, 1) for s in stack]


#: Model formats: scalar models through :func:`fieldray.save`, RGB ones as
#: .npy or a FITS cube with a colour axis.
MODEL_EXTENSIONS = (".nrrd", ".nhdr", ".nii", ".nii.gz", *FITS_EXTENSIONS, ".npy", ".npz")
RGB_MODEL_EXTENSIONS = (".npy", *FITS_EXTENSIONS)


def check_outputs(output, channels: int, preview=None, log=None) -> None:
    """Everything about the files a run will write, checked before it starts
    (so that a wrong extension or folder does not surface after the solve):
    ``-o`` by the model's channels, ``--preview`` (.gif) and ``--log``
    (.csv or .json), and that their folders exist and are writable."""
    from .image import IMAGE_EXTENSIONS

    def folder_ok(path, flag):
        d = os.path.dirname(os.path.abspath(os.fspath(path)))
        if not os.path.isdir(d):
            raise FileNotFoundError(f"{flag}: no such folder {d!r}")
        if not os.access(d, os.W_OK):
            raise PermissionError(f"{flag}: the folder {d!r} is not writable")

    low = os.fspath(output).lower()
    exts = MODEL_EXTENSIONS if channels == 1 else RGB_MODEL_EXTENSIONS
    if not low.endswith(exts):
        what = "a model" if channels == 1 else f"an RGB model ({channels} channels)"
        raise ValueError(f"-o/--output: {what} is written as {' '.join(exts)}; got {output!r}")
    folder_ok(output, "-o/--output")
    if preview is not None:
        if not os.fspath(preview).lower().endswith(".gif"):
            raise ValueError(f"--preview: the orbit animation is a .gif, got {preview!r} "
                             f"(stills: render the model with 'fieldray render', "
                             f"{' '.join(IMAGE_EXTENSIONS)})")
        folder_ok(preview, "--preview")
    if log is not None:
        if not os.fspath(log).lower().endswith((".csv", ".json")):
            raise ValueError(f"--log: expected a .csv or .json path, got {log!r}")
        folder_ok(log, "--log")


def model_header(header, shape):
    """A FITS header for a model of ``shape`` (``[z, y, x]`` or ``[z, y, x,
    3]``) from the 2-D image's: its descriptive cards (object, telescope,
    date, units…) without the sky coordinates, which do not apply to a
    cube whose third axis is depth, and a linear 3-D WCS in voxels (the
    spacing fieldray reads back: 1): axis 1 x (image right), 2 y (depth,
    the Earth view's line of sight), 3 z (image up), 4 the colour."""
    from astropy.io import fits

    out = fits.Header()
    if header is not None:
        import warnings

        try:
            from astropy.wcs import WCS

            with warnings.catch_warnings():  # astropy's notes on partial WCS: moot here
                warnings.simplefilter("ignore")
                wcs_keys = set(WCS(header).to_header(relax=True).keys())
        except Exception:  # an unreadable WCS: drop what looks like one
            wcs_keys = set()
        wcs_prefixes = ("CTYPE", "CRPIX", "CRVAL", "CDELT", "CUNIT", "CROTA", "CD1_", "CD2_",
                        "PC1_", "PC2_", "PV", "WCSAXES", "LONPOLE", "LATPOLE", "RADESYS",
                        "EQUINOX", "A_", "B_", "AP_", "BP_", "NAXIS", "SIMPLE", "BITPIX",
                        "EXTEND", "BSCALE", "BZERO", "DATAMIN", "DATAMAX")
        for card in header.cards:
            k = card.keyword
            if not k or k in wcs_keys or k.startswith(wcs_prefixes) or k in ("COMMENT", ""):
                continue
            if k == "HISTORY":
                out.add_history(card.value)
            else:
                out[k] = (card.value, card.comment)
    names = ("X", "Y", "Z", "RGB")
    comments = ("image right, voxels", "depth (line of sight), voxels", "image up, voxels",
                "colour channel")
    for i in range(1, len(shape) + 1):
        out[f"CTYPE{i}"] = (names[i - 1], comments[i - 1])
        out[f"CDELT{i}"] = 1.0
        out[f"CRPIX{i}"] = 1.0
        out[f"CRVAL{i}"] = 0.0
    out.add_history("fieldray nebula: a 3-D model from one 2-D image (thesis ch. 7); the "
                    "image's sky WCS was dropped")
    return out


def save_model(volume, path, header=None) -> None:
    """Write a reconstructed volume: scalar ones through :func:`fieldray.save`
    (NRRD, NIfTI, FITS, .npy/.npz), RGB ones (``[z, y, x, 3]``) as .npy or a
    FITS cube with a colour axis. FITS gets :func:`model_header` of the
    image's ``header``."""
    from .io import save
    from .volume import Volume

    vol = np.asarray(volume, np.float32)
    low = os.fspath(path).lower()
    check_outputs(path, 1 if vol.ndim == 3 else vol.shape[-1])
    fits_out = low.endswith(FITS_EXTENSIONS)
    if vol.ndim == 3:
        save(Volume(vol), path, **({"header": model_header(header, vol.shape)}
                                   if fits_out else {}))
        return
    from .io import atomic_output

    with atomic_output(path) as tmp:
        if low.endswith(".npy"):
            with open(tmp, "wb") as f:
                np.save(f, vol)
        else:
            from astropy.io import fits

            fits.PrimaryHDU(np.moveaxis(vol, -1, 0),
                            header=model_header(header, vol.shape)).writeto(tmp)


def write_log(infos, path) -> None:
    """The convergence records as CSV (one row per channel and iteration) or,
    for a ``.json`` path, JSON (one object per channel with a list per
    record), and a plot next to it (``.png``)."""
    import csv
    import json

    from .io import atomic_output

    path = os.fspath(path)
    keys = ("objective", "residual", "earth_residual", "change")
    if path.lower().endswith(".json"):
        doc = [{"channel": c, "iterations": info.iterations, "lipschitz": info.lipschitz,
                "seconds": info.seconds, "stopped_by": info.reason,
                # NaN (no change before the first step) is not JSON: null.
                **{k: [None if v != v else v for v in getattr(info, k)] for k in keys}}
               for c, info in enumerate(infos)]
        with atomic_output(path) as tmp, open(tmp, "w") as f:
            json.dump(doc, f, indent=1)
    else:
        with atomic_output(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["channel", "iteration", *keys])
            for c, info in enumerate(infos):
                for i, row in enumerate(zip(*(getattr(info, k) for k in keys), strict=False)):
                    w.writerow([c, i, *row])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for c, info in enumerate(infos):
        tag = "" if len(infos) == 1 else f" ({'RGB'[c]})"
        ax.semilogy(info.residual, label="data residual" + tag)
        ax.semilogy(info.earth_residual, "--", label="Earth-view residual" + tag)
    ax.set_xlabel("iteration")
    ax.set_ylabel("relative residual")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        with atomic_output(os.path.splitext(path)[0] + ".png") as tmp:
            fig.savefig(tmp, dpi=120)
    finally:
        plt.close(fig)


def load_model(path) -> np.ndarray | None:
    """An RGB model (``[z, y, x, 3]`` float32) written by :func:`save_model`
    (.npy, or a FITS cube with a colour axis), or ``None`` if ``path`` holds
    something else (a scalar volume, which :func:`fieldray.load` reads)."""
    low = os.fspath(path).lower()
    if low.endswith(".npy"):
        try:
            a = np.load(os.fspath(path), mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError):
            return None
        return np.asarray(a, np.float32) if a.ndim == 4 and a.shape[-1] == 3 else None
    if low.endswith(FITS_EXTENSIONS):
        from astropy.io import fits

        try:
            with fits.open(os.fspath(path)) as hdul:
                for hdu in hdul:
                    if hdu.data is not None and hdu.data.ndim == 4 and hdu.data.shape[0] == 3:
                        return np.ascontiguousarray(np.moveaxis(
                            np.asarray(hdu.data, np.float32), 0, -1))
        except OSError:
            return None
    return None


def emission_image(volume, direction, up=(0.0, 0.0, 1.0), size=(512, 512),
                   zoom: float = 1.0) -> np.ndarray:
    """An emission-only picture of a model (``[z, y, x]`` or ``[z, y, x,
    3]``): the exact line integrals along ``direction`` (x, y, z; parallel
    rays, the model's own image formation, as the telescope saw it), the
    volume's diagonal filling the smaller side at ``zoom`` 1. Linear light,
    ``(h, w)`` or ``(h, w, 3)``, in the model's units times voxels."""
    from ._checks import size2

    vol = np.asarray(volume, np.float32)
    w, h = size2(size)
    d = tomo._unit(direction, "direction")
    u = tomo._up_for(d, up)
    diag = float(np.linalg.norm(vol.shape[:3]))
    pix = diag / min(w, h) / number(zoom, "zoom", 0.0, lo_open=True)
    proj = tomo.Projector(vol.shape[:3], [(tuple(d), tuple(u))], (h, w), pixel_size=pix)
    planes = [vol] if vol.ndim == 3 else [vol[..., c] for c in range(vol.shape[-1])]
    imgs = [proj.forward(p)[0] for p in planes]
    return imgs[0] if len(imgs) == 1 else np.stack(imgs, -1)
