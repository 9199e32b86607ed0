"""The scenes of the render regression test: every optical model and every
interval reconstruction, shaded and not, jittered, on small built-in data.

``python tests/render_scenes.py OUT.npz`` renders them with the installed
fieldray; ``tests/data/render_regression.npz`` holds the images of the
renderer before the render core was restructured (made with this script at
commit e108e8f), which ``test_render_regression.py`` compares against."""

from __future__ import annotations

import sys

import numpy as np

import fieldray as fr

SIZE = (40, 32)


def scenes():
    """``{name: (volume, transfer function, camera, options)}``."""
    hyd = fr.datasets.hydrogen(24)
    ml = fr.datasets.marschner_lobb(24, dtype=np.uint8)
    bucky = fr.datasets.bucky_ball(24, dtype=np.uint16)
    lights = [fr.DirectionalLight((1, -1, -1), (1.0, 0.8, 0.6)), fr.PointLight((60, 40, 80), 0.7)]
    ivs = fr.TransferFunction.preset("fire").add_interval(0.35, 0.45, (0.2, 0.9, 0.3), 2.0) \
        .add_isosurface(0.6, (0.9, 0.9, 0.9), 0.5)
    out = {}

    def add(name, vol, tf, **opts):
        cam = fr.Camera.orbit(vol, azimuth=35, elevation=25)
        out[name] = (vol, tf, cam, dict(jitter=True, seed=5, **opts))

    add("ea", hyd, "fire")
    add("ea_u8_shaded", ml, "bands", shading=True, lights=lights[:1])
    add("ea_u16_headlight", bucky, "cool-warm", shading=True, background="black")
    add("ea_preintegrated", hyd, "fire", preintegrated=True)
    add("ea_preintegrated_shaded", ml, "bands", preintegrated=True, shading=True)
    add("shadow", hyd, "fire", model="shadow", lights=lights, g=0.4, cache_scale=1.0)
    add("shadow_shaded", hyd, "fire", model="shadow", lights=lights[:1], shading=True)
    add("ao", hyd, "fire", model="ao", radius=3.0)
    add("ambient", hyd, "fire", model="ambient", radius=3.0, lights=lights, g=0.3)
    add("ambient_highlights_fill", hyd, "fire", model="ambient", radius=3.0, shading=True,
        ao_fill=0.3)
    for rec in ("none", "explicit", "cubic"):
        add(f"interval_{rec}", hyd, ivs, model="interval", reconstruction=rec)
    add("interval_cubic_shaded", hyd, ivs, model="interval", reconstruction="cubic",
        shading=True)
    return out


def render_all() -> dict:
    return {name: fr.render(vol, tf, cam, SIZE, **opts)
            for name, (vol, tf, cam, opts) in scenes().items()}


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], **render_all())
