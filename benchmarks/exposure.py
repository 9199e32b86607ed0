"""How much of a picture clips to white with fieldray's defaults: the share
of covered pixels (alpha > 0.05) with a channel at 255 after the 8-bit
conversion, per tone curve, on the demo's scenes, the illumination models
and a dense MRI-like field (issue 15: ``--model ambient --tf bone
--shading`` on a skull-stripped MRI clipped 42–65 % of the brain).

    python benchmarks/exposure.py [--size 256]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

from machine import describe  # noqa: E402

import fieldray as fr  # noqa: E402
from fieldray import datasets, demo  # noqa: E402
from fieldray.image import to_srgb8  # noqa: E402


def clipped(img, tone: str) -> float:
    cover = img[..., 3] > 0.05
    px = to_srgb8(img, tone)[..., :3]
    return float((px[cover] >= 255).any(-1).mean()) if cover.any() else 0.0


def scenes(size):
    cam = fr.Camera.orbit
    for fname, _title, ds, n, preset, window, az, el, zoom, opts in demo.DEMO:
        vol = datasets.BUILTIN[ds](n)
        tf = fr.TransferFunction.preset(preset).with_window(window)
        yield fname, vol, tf, cam(vol, azimuth=az, elevation=el, zoom=zoom), opts
    shell = datasets.turbulent_shell(128)
    light = fr.PointLight(shell.center, 1.0)
    for label, opts in demo.ILLUMINATION:
        yield (f"illumination: {label}", shell, "fire",
               cam(shell, azimuth=40, elevation=20, zoom=1.7), {**opts, "lights": [light]})
    brain = datasets.head(128, stripped=True)
    for model in ("ea", "shadow", "ao", "ambient"):
        yield (f"stripped head, bone, shaded, {model}", brain,
               fr.TransferFunction.preset("bone").with_window("robust"),
               fr.Camera.view(brain, "left"), {"model": model, "shading": True})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args()
    tones = fr.image.TONES
    print(f"Machine: `{describe()}`. Command: `python benchmarks/exposure.py --size "
          f"{args.size}`.\n")
    print("| scene | " + " | ".join(f"{t} [% clipped]" for t in tones) + " |")
    print("|---|" + "---|" * len(tones))
    for name, vol, tf, camera, opts in scenes(args.size):
        img = fr.render(vol, tf, camera, size=(args.size, args.size),
                        background=demo.BACKGROUND, **opts)
        print(f"| {name} | " + " | ".join(f"{100 * clipped(img, t):.1f}" for t in tones) + " |",
              flush=True)


if __name__ == "__main__":
    main()
