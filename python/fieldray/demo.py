"""The demo gallery (``fieldray demo``): the built-in data sets rendered to a
folder with an index page, and the thesis figures it includes (Fig. 4.1: the
illumination models; Figs. 5.10 and 5.8: interval volumes; ch. 3's scenes,
small). A script calls :func:`build`; the strip functions return the
figures as arrays."""

from __future__ import annotations

import html
import os
import time

import numpy as np

from . import datasets
from ._checks import size2
from .volume import Volume

BACKGROUND = (0.02, 0.02, 0.03, 1.0)

DEMO = [
    # (file, title, dataset, n, preset, value window (TransferFunction.window), azimuth,
    #  elevation, zoom, options)
    ("marschner_lobb.png", "Marschner–Lobb (128³), isosurface 0.5 (the interval model's, "
     "ch. 5), shaded", "marschner_lobb", 128, "isosurface", "full", 30, 30, 1.15,
     {"shading": True}),
    ("marschner_lobb_bands.png", "Marschner–Lobb (64³), three bands, shaded", "marschner_lobb",
     64, "bands", "full", 30, 30, 1.0, {"shading": True}),
    ("hydrogen.png", "Hydrogen 3d orbital (128³)", "hydrogen", 128, "fire", "full", 20, 15, 2.2,
     {}),
    # The density is mostly low (bonds) with peaks at the atoms: the window
    # 0 .. 0.45 puts the bonds in the cool half and the atoms in the warm one
    # (over the full range, nearly all of it is the map's grey middle).
    ("bucky_ball.png", "C60 electron density (64³), shaded, values 0 .. 0.45", "bucky_ball", 64,
     "cool-warm", (0.0, 0.45), 35, 25, 1.6, {"shading": True}),
    ("turbulent_shell.png", "Turbulent shell (128³), shaded", "turbulent_shell", 128, "fire",
     "full", 40, 20, 1.7, {"shading": True, "jitter": True}),
]



def build(outdir="fieldray-demo", size=(512, 512), progress=None) -> list:
    """Render the gallery into ``outdir`` (created if needed): the images of
    :data:`DEMO`, ``illumination.png`` (Fig. 4.1), ``interval.png`` (Fig.
    5.10), ``cells.png`` (Fig. 5.8) and ``index.html`` showing them with
    captions and timings. ``size`` is each image's (or strip tile's)
    ``(width, height)`` or ``'WxH'``. ``progress(done, total, name)``, if
    given, is called after each figure. Every file is written atomically.
    Returns the paths written (``index.html`` last)."""
    from .camera import Camera
    from .image import save_image
    from .io import atomic_output
    from .render import Renderer
    from .transfer import TransferFunction

    w, h = size2(size, "size")
    outdir = os.fspath(outdir)
    os.makedirs(outdir, exist_ok=True)
    total = len(DEMO) + 3
    rows, written = [], []

    def wrote(img, fname, title, preset, seconds):
        path = os.path.join(outdir, fname)
        save_image(img, path)
        written.append(path)
        rows.append((fname, title, preset, seconds))

    done = [0]

    def step(name):
        done[0] += 1
        if progress is not None:
            progress(done[0], total, name)

    for fname, title, ds, n, preset, window, az, el, zoom, opts in DEMO:
        t0 = time.perf_counter()
        vol = datasets.BUILTIN[ds](n)
        tf = TransferFunction.preset(preset).with_window(window)
        r = Renderer(vol, tf, background=BACKGROUND, **opts)
        img = r.render(Camera.orbit(vol, azimuth=az, elevation=el, zoom=zoom), (w, h))
        wrote(img, fname, title, preset, time.perf_counter() - t0)
        step(fname)
    # Fig. 4.1: the same field under the four optical models.
    t0 = time.perf_counter()
    wrote(illumination_strip(w, h), "illumination.png", "Turbulent shell (128³) with a point "
          "light at the centre: emission–absorption | ambient occlusion | single scattering "
          "(g = 0.6) | ambient volume scattering (g = 0.6, r = 8, highlights)", "fire",
          time.perf_counter() - t0)
    step("illumination.png")
    # Figs. 5.10 and 5.8: scale-invariant isosurfaces and interval volumes.
    t0 = time.perf_counter()
    fig510, fig58 = interval_strips(w, h)
    dt = (time.perf_counter() - t0) / 2
    wrote(fig510, "interval.png", "Bucky ball (96³), one isosurface: a DVR peak (opacity "
          "varies with the viewing angle) | a thin interval volume | a sharp isosurface "
          "(scale-invariant opacity)", "custom", dt)
    wrote(fig58, "cells.png", "Two cells with isosurfaces and an interval: no reconstruction "
          "(cracks) | cubic reconstruction, DVR interval (too opaque) | interval model",
          "custom", dt)
    step("interval.png, cells.png")
    # Ch. 3: the refractive radiative transfer examples, small.
    t0 = time.perf_counter()
    wrote(rrte_strip(max(8, w // 3), max(8, h // 3)), "rrte.png", "Refractive radiative "
          "transfer (ch. 3), small: " + " | ".join(RRTE), "photon mapping",
          time.perf_counter() - t0)
    step("rrte.png")
    items = "\n".join(
        f'<figure><img src="{html.escape(f)}" width="{w}" height="{h}">'
        f"<figcaption>{html.escape(t)} — preset <code>{html.escape(p)}</code>, "
        f"{s:.2f} s</figcaption></figure>" for f, t, p, s in rows)
    index = os.path.join(outdir, "index.html")
    with atomic_output(index) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(f"""<!doctype html><meta charset="utf-8"><title>fieldray demo</title>
<style>body{{font-family:sans-serif;background:#111;color:#ddd}}figure{{display:inline-block;
margin:8px}}code{{color:#fc8}}</style><h1>fieldray demo</h1>
<p>Ray casting of the built-in data sets: emission–absorption (thesis ch. 2.2.4,
2.3.2), the illumination models of ch. 4 (illumination.png), the interval
volumes of ch. 5 (interval.png, cells.png) and photon mapping with curved light
paths, ch. 3 (rrte.png; <code>fieldray rrte example:NAME</code> renders each
at full size).</p>
{items}
""")
    written.append(index)
    return written


ILLUMINATION = [
    # (label, options) of the Fig. 4.1 strip
    ("emission-absorption", {"model": "ea"}),
    ("ambient occlusion", {"model": "ao", "radius": 8, "shading": True}),
    ("single scattering", {"model": "shadow", "g": 0.6}),
    ("ambient scattering", {"model": "ambient", "g": 0.6, "radius": 8, "shading": True}),
]


def label_font(height: int):
    """Pillow's scalable default font at about 1/20 of the tile height (at
    least 12 px), so labels stay legible and keep their spaces at any demo
    size; the fixed bitmap font where Pillow has no FreeType."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(12, round(height / 20)))
    except (TypeError, ValueError, OSError):
        return ImageFont.load_default()


def labelled_strip(tiles) -> np.ndarray:
    """``[(rgba image, label), ...]`` side by side, each labelled in its
    corner: an opaque linear RGBA array (for :func:`fieldray.save_image`)."""
    from PIL import Image, ImageDraw

    from .image import srgb_to_linear, to_srgb8

    out = []
    for img, label in tiles:
        im = Image.fromarray(to_srgb8(img)).convert("RGB")
        font = label_font(im.height)
        pad = max(8, im.height // 60)
        ImageDraw.Draw(im).text((pad, pad), label, font=font, fill=(230, 230, 230))
        out.append(np.asarray(im).astype(np.float32) / 255.0)
    # Back to linear (opaque), so save_image's sRGB encoding restores these pixels.
    rgb = srgb_to_linear(np.concatenate(out, axis=1))
    return np.concatenate([rgb, np.ones_like(rgb[..., :1])], -1).astype(np.float32)


def illumination_strip(w: int, h: int, n: int = 128) -> np.ndarray:
    """The four optical models side by side (thesis Fig. 4.1) on the turbulent
    shell, lit by a point light at its centre; a labelled RGBA array."""
    from .camera import Camera
    from .image import tone_map
    from .render import PointLight, Renderer

    vol = datasets.turbulent_shell(n)
    light = PointLight(vol.center, 1.0)
    r = Renderer(vol, "fire", background=BACKGROUND, lights=[light])
    cam = Camera.orbit(vol, azimuth=40, elevation=20, zoom=1.7)
    tiles = []
    for label, opts in ILLUMINATION:
        if opts["model"] in ("shadow", "ambient"):  # as `fieldray render --tone auto`
            # The curve on the volume's light, then over the background as
            # it is (the same background in every tile).
            img = r.render(cam, (w, h), background=(0, 0, 0, 0), **opts)
            a = img[..., 3:4]
            lit = tone_map(img[..., :3] / np.maximum(a, 1e-12), "filmic") * a
            img = np.concatenate([lit + (1 - a) * np.asarray(BACKGROUND[:3]),
                                  np.ones_like(a)], -1).astype(np.float32)
        else:
            img = r.render(cam, (w, h), **opts)
        tiles.append((img, label))
    return labelled_strip(tiles)


#: The ch. 3 example scenes of the demo (``fieldray.rrte.examples()``).
RRTE = ["sugar-laser", "cocktail", "glass-spheres", "mirage", "mixing-cup", "nebula-echo"]


def rrte_strip(w: int, h: int) -> np.ndarray:
    """The refractive radiative transfer examples (:data:`RRTE`) at ``w × h``
    each, their photons scaled down with their pixels (at least 20 000),
    each exposed to its 99.5th percentile; a transient scene shows its
    brightest frame. A labelled RGBA array."""
    from . import rrte

    tiles = []
    for name in RRTE:
        s = rrte.Scene.example(name)
        sw, sh = s.size
        s.photons = max(20_000, int(s.photons * w * h / (sw * sh)))
        s.size = (w, h)
        img = s.render()
        if s.times is not None:
            img = img[int(np.argmax(img.reshape(len(img), -1).sum(1)))]
        peak = float(np.percentile(img, 99.5)) if img.max() > 0 else 1.0
        v = np.clip(img / max(peak, 1e-30) * 0.9, 0, 1).astype(np.float32)
        v = v if v.ndim == 3 else np.repeat(v[..., None], 3, -1)
        tiles.append((np.concatenate([v, np.ones_like(v[..., :1])], -1), name))
    return labelled_strip(tiles)


def interval_strips(w: int, h: int, n: int = 96) -> tuple:
    """Fig. 5.10 (the bucky ball's isosurface as a DVR peak, a thin interval
    volume, a sharp isosurface) and Fig. 5.8 (two cells: no reconstruction,
    cubic reconstruction with the green interval as DVR, the interval model);
    two labelled RGBA arrays."""
    from .camera import Camera
    from .render import Renderer
    from .transfer import TransferFunction

    bg = BACKGROUND
    vol = datasets.bucky_ball(n)
    orange, s0 = (1.0, 0.45, 0.1), 0.35

    def clear():
        return TransferFunction.from_points([(0, 0, 0, 0, 0), (1, 0, 0, 0, 0)], normalized=True)

    peak = TransferFunction.from_points(
        [(0, 0, 0, 0, 0), (s0 - 0.02, *orange, 0), (s0, *orange, 60.0), (s0 + 0.02, *orange, 0),
         (1, 0, 0, 0, 0)], normalized=True)
    cam = Camera.orbit(vol, azimuth=30, elevation=20, zoom=1.6)
    fig510 = labelled_strip([
        (Renderer(vol, peak, background=bg, shading=True).render(cam, (w, h)),
         "standard DVR (peak)"),
        (Renderer(vol, clear().add_interval(s0 - 0.01, s0 + 0.01, orange, 0.7), background=bg,
                  model="interval").render(cam, (w, h)), "thin interval volume"),
        (Renderer(vol, clear().add_isosurface(s0, orange, 0.5), background=bg,
                  model="interval", shading=True).render(cam, (w, h)), "sharp isosurface"),
    ])
    # Two cells, signal extrema inside them.
    v = np.zeros((2, 2, 3), np.float32)
    v[0] = [[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]
    v[1] = [[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
    cells = Volume(v)
    red, blue, green = (1.0, 0.25, 0.2), (0.25, 0.45, 1.0), (0.3, 1.0, 0.4)

    def two(dvr_green: bool):
        pts = [(0, 0, 0, 0, 0), (1, 0, 0, 0, 0)]
        if dvr_green:
            pts = [(0, 0, 0, 0, 0), (0.44, *green, 0), (0.45, *green, 6), (0.55, *green, 6),
                   (0.56, *green, 0), (1, 0, 0, 0, 0)]
        tf = TransferFunction.from_points(pts).add_isosurface(0.3, blue, 0.6)
        tf.add_isosurface(0.7, red, 0.6)
        return tf if dvr_green else tf.add_interval(0.45, 0.55, green, 1.0)

    cam2 = Camera((1.0, 0.5, 0.5) + np.array([3.0, -5.0, 4.0]), (1.0, 0.5, 0.5),
                  orthographic=True, ortho_height=2.4)
    kw = dict(background=bg, model="interval", shading=True)
    fig58 = labelled_strip([
        (Renderer(cells, two(True), reconstruction="none", **kw).render(cam2, (w, h)),
         "DVR, no reconstruction"),
        (Renderer(cells, two(True), reconstruction="cubic", **kw).render(cam2, (w, h)),
         "DVR, cubic reconstruction"),
        (Renderer(cells, two(False), reconstruction="cubic", **kw).render(cam2, (w, h)),
         "interval volume, cubic"),
    ])
    return fig510, fig58
