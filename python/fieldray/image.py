"""Image output. Renders are linear, premultiplied RGBA floats; PNG/JPEG/TIFF
are written as sRGB-encoded 8-bit, EXR stays linear float (DESIGN.md)."""

from __future__ import annotations

import os

import numpy as np

from .io import atomic_output


def _check_image(img, name: str = "img") -> np.ndarray:
    a = np.asarray(img, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name}: expected an (height, width, 3 or 4) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values")
    return a


def srgb_to_linear(x) -> np.ndarray:
    """sRGB-encoded values in [0, 1] → linear."""
    x = np.asarray(x)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


#: Tone curves for 8-bit output, from linear light to [0, 1]: ``clip``
#: (none: values above 1 saturate), ``reinhard`` (x / (1 + x)) and ``filmic``
#: (Narkowicz's fit of the ACES film curve: a toe, a linear middle and a
#: shoulder that rolls highlights off instead of clipping them).
TONES = ("clip", "reinhard", "filmic")


def tone_map(x, tone: str = "clip") -> np.ndarray:
    """Linear values → display values in [0, 1] through a tone curve
    (:data:`TONES`)."""
    x = np.maximum(np.asarray(x, dtype=np.float32), 0.0)
    if tone == "clip":
        return np.minimum(x, 1.0)
    if tone == "reinhard":
        return x / (1.0 + x)
    if tone == "filmic":
        return np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    raise ValueError(f"tone: expected one of {', '.join(TONES)}, got {tone!r}")


def to_srgb8(img, tone: str = "clip") -> np.ndarray:
    """Linear premultiplied RGBA → sRGB 8-bit straight-alpha RGBA (or RGB if
    the image is opaque everywhere), the colour through the tone curve
    ``tone`` (:data:`TONES`; the default clips at 1). The colour conversion
    is the core's, the one the viewer streams its frames through."""
    from . import _native

    if tone not in TONES:
        raise ValueError(f"tone: expected one of {', '.join(TONES)}, got {tone!r}")
    a = _check_image(img)
    opaque = a.shape[2] == 3
    rgba = np.concatenate([a, np.ones_like(a[..., :1])], axis=2) if opaque else a
    rgb = _native.srgb8(np.ascontiguousarray(rgba, dtype=np.float32), tone)
    if opaque:
        return rgb
    alpha = np.clip(a[..., 3:4], 0.0, 1.0)
    if np.all(alpha >= 1 - 1 / 512):
        return rgb
    return np.concatenate([rgb, np.round(alpha * 255).astype(np.uint8)], axis=2)


#: The still formats :func:`save_image` writes (animations: :func:`save_animation`).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")


def save_image(img, path, tone: str = "clip") -> None:
    """Write a render: ``.png``, ``.jpg``/``.jpeg``, ``.tif``/``.tiff`` (sRGB
    8-bit, through the tone curve ``tone``, :data:`TONES`) or ``.exr``
    (linear float, premultiplied, no tone curve). Written atomically."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    a = _check_image(img)
    tone_map(0.0, tone)  # an unknown curve is an error before anything is written
    if ext not in IMAGE_EXTENSIONS:
        raise ValueError(f"path: unknown image extension {ext!r}; expected .png, .jpg, "
                         f".tif or .exr")
    with atomic_output(path) as tmp:
        if ext == ".exr":
            import OpenEXR

            if a.shape[2] == 3:
                a = np.concatenate([a, np.ones_like(a[..., :1])], axis=2)
            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            with OpenEXR.File(header, {"RGBA": np.ascontiguousarray(a)}) as f:
                f.write(tmp)
        else:
            from PIL import Image

            px = to_srgb8(a, tone)
            if ext in (".jpg", ".jpeg") and px.shape[2] == 4:
                # JPEG has no alpha: composite over black (premultiplied already is).
                px = np.round(linear_to_srgb(tone_map(a[..., :3], tone)) * 255).astype(np.uint8)
            Image.fromarray(px).save(tmp, format={".png": "PNG", ".jpg": "JPEG",
                                                  ".jpeg": "JPEG", ".tif": "TIFF",
                                                  ".tiff": "TIFF"}[ext])


def write_video(frames, path, fps: float = 15.0) -> None:
    """8-bit RGB frames ``(h, w, 3)`` as an H.264 ``.mp4`` at ``path``
    (imageio's ffmpeg; odd sides padded by repeating the last row/column, as
    the common yuv420p needs even ones). Not atomic: callers that write a
    user's file wrap it in :func:`fieldray.io.atomic_output`."""
    import imageio.v2 as imageio

    with imageio.get_writer(path, format="FFMPEG", fps=fps, macro_block_size=1,
                            codec="libx264", pixelformat="yuv420p") as writer:
        for px in frames:
            h, w = px.shape[:2]
            writer.append_data(np.pad(px, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge"))


def save_animation(frames, path, fps: float = 15.0, background=(0, 0, 0),
                   tone: str = "clip") -> None:
    """Write frames (linear premultiplied RGBA) as an animated ``.gif`` or
    an ``.mp4`` video (H.264 through imageio's ffmpeg), composited over
    ``background`` (sRGB 0–255), through the tone curve ``tone``
    (:data:`TONES`)."""
    from PIL import Image

    path = os.fspath(path)
    video = path.lower().endswith(".mp4")
    if not (video or path.lower().endswith(".gif")):
        raise ValueError(f"path: expected a .gif or .mp4 file, got {path!r}")
    tone_map(0.0, tone)
    frames = list(frames)
    if not frames:
        raise ValueError("frames: expected at least one frame")
    images = []
    bg = np.asarray(background, dtype=np.float32) / 255.0
    for n, f in enumerate(frames):
        a = _check_image(f, f"frames[{n}]")
        rgb = a[..., :3]
        if a.shape[2] == 4:
            bg_lin = srgb_to_linear(bg)
            rgb = rgb + (1 - a[..., 3:4]) * bg_lin
        px = np.round(linear_to_srgb(tone_map(rgb, tone)) * 255).astype(np.uint8)
        images.append(px if video else
                      Image.fromarray(px).quantize(colors=255, method=Image.Quantize.MEDIANCUT))
    if video:
        with atomic_output(path) as tmp:
            write_video(images, tmp, fps)
        return
    with atomic_output(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=max(int(round(1000 / fps)), 20), loop=0)
