"""A 256² RGB 'telescope picture' of an axially symmetric nebula, as users
bring them: 8-bit sRGB PNG, a dark sky with noise, point-like stars."""

import numpy as np
from PIL import Image
from test_tomo import bipolar_nebula

from fieldray import tomo
from fieldray.image import linear_to_srgb


def nebula_picture(n: int = 256, stars: int = 40, seed: int = 0):
    """``(srgb_uint8 (n, n, 3), linear float (n, n, 3) without stars or
    noise, star positions)``: the three channels are projections of the
    bipolar nebula at different widths (red lobes, a blue-green ring)."""
    m = 64  # the projection's grid; the picture is upsampled from it
    truth = bipolar_nebula(m)
    p = tomo.Projector(truth.shape, tomo.axial_views(1), (m, m))
    base = p.forward(truth)[0]
    base = base / base.max()
    from scipy import ndimage

    up = ndimage.zoom(base, n / m, order=1)
    ring = ndimage.zoom(p.forward(np.where(np.abs(np.linspace(-1, 1, m))[:, None, None] < 0.2,
                                           truth, 0))[0], n / m, order=1)
    ring = ring / max(ring.max(), 1e-9)
    lin = np.stack([0.8 * up, 0.35 * up + 0.4 * ring, 0.15 * up + 0.6 * ring], -1)
    lin = np.clip(lin * 0.9, 0, None).astype(np.float32)
    rng = np.random.default_rng(seed)
    sky = lin + 0.004 + 0.002 * rng.standard_normal(lin.shape)
    yx = rng.integers(4, n - 4, size=(stars, 2))
    yy, xx = np.mgrid[0:n, 0:n]
    for y, x in yx:
        sky += (0.6 + 0.4 * rng.random()) * \
            np.exp(-((yy - y) ** 2 + (xx - x) ** 2) / (2 * 0.8 ** 2))[..., None]
    px = np.round(linear_to_srgb(np.clip(sky, 0, 1)) * 255).astype(np.uint8)
    return px, lin, yx


def write_nebula_picture(path, n: int = 256, **kw):
    px, lin, yx = nebula_picture(n, **kw)
    Image.fromarray(px).save(path)
    return lin, yx
