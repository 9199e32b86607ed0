"""The three linked slice views (axial, coronal, sagittal) through a point,
coloured by the transfer function's colour map as the volume shows it, with a
crosshair at the point: PNG images for the page."""

from __future__ import annotations

import base64
import io

import numpy as np

from ..image import linear_to_srgb
from . import lazy

#: Name → (the array axis the slice is normal to, its rows axis, its columns axis).
VIEWS = {"axial": (0, 1, 2), "coronal": (1, 0, 2), "sagittal": (2, 0, 1)}


def slice_rgb(volume, tf, point, view: str) -> np.ndarray:
    """8-bit sRGB ``(rows, cols, 3)`` of the slice ``view`` through
    ``point`` (voxel indices ``(x, y, z)``), rows running upwards (+y or
    +z at the top), crosshair at the point."""
    if view not in VIEWS:
        raise ValueError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
    shape = volume.shape
    normal, _, _ = VIEWS[view]
    zyx = [int(np.clip(round(point[2 - k]), 0, shape[k] - 1)) for k in range(3)]
    # (one plane: a lazy bricked volume is not read whole)
    sl = lazy.plane(volume, normal, zyx[normal]).astype(np.float64)
    rgb, sigma = tf.resolve(volume).evaluate(sl)
    # Brightness from the extinction (the opacity of a slab 1/16 of the
    # volume thick): values the transfer function hides stay dark here too.
    lit = rgb * (1 - np.exp(-sigma * volume.extent / 16))[..., None]
    px = np.round(linear_to_srgb(np.clip(lit, 0, 1)) * 255).astype(np.uint8)[::-1]
    rows, cols = [k for k in range(3) if k != normal]
    r = shape[rows] - 1 - zyx[rows]
    c = zyx[cols]
    px[r, :] = (px[r, :] // 2) + np.array([127, 100, 0], np.uint8)
    px[:, c] = (px[:, c] // 2) + np.array([127, 100, 0], np.uint8)
    return px


def data_url(rgb: np.ndarray, scale: int = 1) -> str:
    from PIL import Image

    im = Image.fromarray(rgb)
    if scale > 1:
        im = im.resize((im.width * scale, im.height * scale), Image.NEAREST)
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()
