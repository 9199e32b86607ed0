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

import numpy as np

from . import tomo
from ._checks import number
from .io import FITS_EXTENSIONS, FormatError, read_fits

IMAGE_EXTENSIONS = (*FITS_EXTENSIONS, ".png", ".jpg", ".jpeg", ".tif", ".tiff")


def load_image(path):
    """``(image, header)``: a float32 ``(h, w)`` or ``(h, w, 3)`` image (row 0
    at the top) and the FITS header (``None`` for other formats). FITS data
    are taken as they are (linear); 8/16-bit images as their pixel values. An
    alpha channel (a PNG with a transparent sky) is coverage: the colour is
    multiplied by it, so transparent pixels are empty sky (zero)."""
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

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I", "F"):
                data = np.asarray(im, dtype=np.float32)
            elif "A" in im.getbands() or "transparency" in im.info:
                rgba = np.asarray(im.convert("RGBA"), dtype=np.float32) / 255.0
                data = rgba[..., :3] * rgba[..., 3:]
                if np.allclose(data[..., 0], data[..., 1]) and \
                        np.allclose(data[..., 1], data[..., 2]):
                    data = data[..., 0]
            else:
                data = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
                if np.allclose(data[..., 0], data[..., 1]) and \
                        np.allclose(data[..., 1], data[..., 2]):
                    data = data[..., 0]
    except OSError as e:
        raise FormatError(f"{path}: not a readable image ({e})") from e
    return np.ascontiguousarray(data), None


def prepare_image(image, background="auto", star_mask: float | None = None,
                  dilate: int = 2) -> np.ndarray:
    """Subtract the background (``"auto"``: the median of the image's border;
    a number; ``None``, ``"none"`` or ``"transparent"``: the sky is already
    zero, as where a PNG's alpha is 0, and nothing is subtracted) and
    optionally remove stars: pixels brighter than
    ``star_mask`` times the 99th percentile of a 5 × 5 median-filtered copy,
    dilated by ``dilate`` pixels, are replaced by that median. Clipped at 0."""
    from scipy import ndimage

    if isinstance(background, str) and background.lower() in ("none", "transparent"):
        background = None
    elif isinstance(background, str) and background != "auto":
        raise ValueError(f"background: expected 'auto', 'none', 'transparent' or a number, "
                         f"got {background!r}")
    img = np.asarray(image, dtype=np.float32)
    if img.ndim not in (2, 3) or min(img.shape[:2]) < 2:
        raise ValueError(f"image: expected (h, w) or (h, w, 3) with h, w >= 2, got {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ValueError("image: NaN or infinite pixels; mask or fill them first")
    planes = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    out = []
    for p in planes:
        if background == "auto":
            border = np.concatenate([p[0], p[-1], p[:, 0], p[:, -1]])
            p = p - float(np.median(border))
        elif background is not None:
            p = p - number(background, "background")
        if star_mask is not None:
            smooth = ndimage.median_filter(p, size=5)
            limit = number(star_mask, "star_mask", 0.0, lo_open=True) * \
                max(float(np.percentile(smooth, 99)), 1e-12)
            mask = ndimage.binary_dilation(p > limit, iterations=max(int(dilate), 0)) \
                if dilate > 0 else p > limit
            p = np.where(mask, smooth, p)
        out.append(np.maximum(p, 0).astype(np.float32))
    res = out[0] if img.ndim == 2 else np.stack(out, -1)
    if not np.any(res > 0):
        raise ValueError("image: nothing left above the background (all pixels zero)")
    return res


def views_for(symmetry: str, n: int, axis_angle: float = 0.0, jitter: float = 0.0,
              seed: int = 0) -> list:
    """The virtual cameras of Section 7.3 (view 0 = the Earth view)."""
    if symmetry == "spherical":
        return tomo.spherical_views(n, seed=seed)
    if symmetry == "axial":
        return tomo.axial_views(n, axis_angle=axis_angle, jitter=jitter, seed=seed)
    raise ValueError(f"symmetry: expected 'spherical' or 'axial', got {symmetry!r}")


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


def reconstruct_nebula(image, symmetry: str = "axial", views: int = 64, size: int | None = None,
                       gamma=0.0, constrain_front: bool = False, inner: int = 4,
                       iterations: int = 100, axis_angle: float = 0.0, jitter: float = 0.0,
                       seed: int = 0, callback=None, x0=None, checkpoint=None,
                       resume: bool = False, checkpoint_every: int | None = None):
    """Reconstruct a volume ``[z, y, x]`` (``[z, y, x, 3]`` for an RGB image)
    from one prepared image. ``gamma``: a number, a per-voxel array, or
    ``"radial:K"`` for :func:`fieldray.tomo.radial_gamma`. ``callback(channel,
    iteration, x, info)`` may return False to stop; ``x0`` (a volume) starts
    from a guess; ``iterations`` is a number, or one per channel. Returns
    ``(volume, [ReconstructionInfo per channel])``.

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
    that aligned frame."""
    img = np.asarray(image, dtype=np.float32)
    size = int(size or max(img.shape[:2]))
    if size < 4:
        raise ValueError(f"size: expected at least 4 voxels, got {size}")
    img = resample(img, size)
    # A tilted axis (no jitter): turn the image so that the axis is vertical,
    # solve on the axis-aligned grid (the slice fast path), turn the model
    # back. Corners of the image outside the inscribed circle are lost.
    turn = symmetry == "axial" and not jitter and float(axis_angle) % 90 != 0
    if turn:
        from scipy import ndimage

        img = np.clip(ndimage.rotate(img, float(axis_angle), reshape=False, order=1), 0, None)
    proj = tomo.Projector((size, size, size),
                          views_for(symmetry, views, 0.0 if turn else axis_angle, jitter, seed),
                          (size, size))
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
    states = read_checkpoint(checkpoint, len(planes)) if resume else {}
    starts = [None] * len(planes) if x0 is None else \
        ([x0] if np.ndim(x0) == 3 else [x0[..., c] for c in range(x0.shape[-1])])
    its = list(iterations) if np.ndim(iterations) else [int(iterations)] * len(planes)
    if len(its) != len(planes):
        raise ValueError(f"iterations: expected a number or {len(planes)} (one per channel), "
                         f"got {len(its)}")
    # The same constant for every channel, and on resume the one the run used.
    lip = states[min(states)].info.lipschitz if states else tomo.lipschitz_constant(proj)

    def save(c, state):
        states[c] = state
        write_checkpoint(checkpoint, states, len(planes))

    vols, infos = [], []
    for c, (p, start, n_it) in enumerate(zip(planes, starts, its, strict=False)):
        cb = None if callback is None else (lambda i, x, info, c=c: callback(c, i, x, info))
        x, info = tomo.reconstruct(p, proj, gamma=gamma, iterations=n_it,
                                   constrain_view=0 if constrain_front else None,
                                   inner=inner if constrain_front else 0, callback=cb,
                                   x0=start, lipschitz=lip, resume=states.get(c),
                                   checkpoint=None if checkpoint is None else
                                   (lambda state, c=c: save(c, state)),
                                   checkpoint_every=checkpoint_every)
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
    return [states[c].iteration if c in states else 0 for c in range(n)]


def orbit_images(volume, frames: int = 36, axis: str = "z") -> list:
    """Emission-only renders (exact line integrals, the model's own image
    formation) of ``volume`` from ``frames`` directions about ``axis``,
    starting at the Earth view; each normalized to the first frame's peak."""
    vol = np.asarray(volume, np.float32)
    planes = [vol] if vol.ndim == 3 else [vol[..., c] for c in range(vol.shape[-1])]
    n = vol.shape[0]
    views = []
    for k in range(frames):
        phi = 2 * np.pi * k / frames
        views.append(((np.sin(phi), np.cos(phi), 0.0), (0.0, 0.0, 1.0)))
    proj = tomo.Projector(vol.shape[:3], views, (n, n))
    imgs = [proj.forward(p) for p in planes]
    stack = imgs[0] if len(imgs) == 1 else np.stack(imgs, -1)
    peak = max(float(stack[0].max()), 1e-30)
    return [np.clip(s / peak, 0, 1) for s in stack]


def save_model(volume, path, header=None) -> None:
    """Write a reconstructed volume: scalar ones through :func:`fieldray.save`
    (NRRD, NIfTI, FITS with the image's header, .npy/.npz), RGB ones
    (``[z, y, x, 3]``) as .npy or a FITS cube with a colour axis."""
    from .io import save
    from .volume import Volume

    vol = np.asarray(volume, np.float32)
    low = os.fspath(path).lower()
    if vol.ndim == 3:
        save(Volume(vol), path, **({"header": header} if low.endswith(FITS_EXTENSIONS)
                                   and header is not None else {}))
        return
    if not low.endswith((".npy", *FITS_EXTENSIONS)):
        raise ValueError(f"-o: an RGB model is written as .npy or .fits, got {path!r}")
    from .io import atomic_output

    with atomic_output(path) as tmp:
        if low.endswith(".npy"):
            with open(tmp, "wb") as f:
                np.save(f, vol)
        else:
            from astropy.io import fits

            fits.PrimaryHDU(np.moveaxis(vol, -1, 0), header=header).writeto(tmp)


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
