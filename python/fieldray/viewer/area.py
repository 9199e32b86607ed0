"""What the viewer shows: one volume, its renderer and the view state
(camera, transfer function, model and its options), turned by pointer
events into frames. It is trame-rca's "remote controlled area" (its
``RemoteControlledAreaProtocol``) with :class:`~fieldray.viewer.stream.FrameStream`
as its scheduler."""

from __future__ import annotations

import json
import threading

import numpy as np

from .. import _native
from ..render import MODELS, Renderer
from ..transfer import TransferFunction
from .orbit import Orbit

#: Options of the page that go to Renderer.render as they are.
RENDER_OPTIONS = ("model", "shading", "step", "exposure", "g", "radius", "albedo")
BACKGROUND = (0.02, 0.02, 0.03, 1.0)


def _check_model(model) -> None:
    if model not in ("auto", *MODELS):
        raise ValueError(f"model: expected auto or one of {', '.join(MODELS)}")


def clip_box(box) -> tuple:
    """``((x0, x1), (y0, y1), (z0, z1))`` checked (``None``: the unit box)."""
    try:
        b = tuple((float(lo), float(hi)) for lo, hi in (box or ((0.0, 1.0),) * 3))
    except (TypeError, ValueError):
        raise ValueError(f"clip: expected ((x0, x1), (y0, y1), (z0, z1)), got {box!r:.80}") \
            from None
    if len(b) != 3 or not all(0 <= lo < hi <= 1 for lo, hi in b):
        raise ValueError(f"clip: expected 0 <= lo < hi <= 1 per axis, got {box!r:.80}")
    return b


def light_vector(towards) -> tuple:
    """A unit direction from ``(x, y, z)``, checked."""
    try:
        t = np.asarray([float(c) for c in towards], np.float64)
    except (TypeError, ValueError):
        t = np.zeros(0)
    if t.shape != (3,) or not np.isfinite(t).all() or not t.any():
        raise ValueError(f"light: expected a non-zero (x, y, z), got {towards!r:.80}")
    return tuple(t / np.linalg.norm(t))


class ViewArea:
    """``renderer``: what renders the frames instead of a
    :class:`~fieldray.Renderer` of the whole volume (its ``render(camera,
    size, **options)`` and ``set_transfer_function(tf)``; ``ranks``, how many
    processes it renders with): the viewer under mpiexec
    (:class:`~fieldray.viewer.ranks.RankRenderer`). The whole volume is then
    never read here: drags use only the reduced resolution (no coarse
    level) and the clipping box is refused (:meth:`set_clip`)."""

    def __init__(self, volume, tf="bands", renderer=None, device: str = "cpu", **options):
        self.volume = volume
        #: Where frames are rendered (not part of the saved view).
        self.device = device
        self.lock = threading.Lock()  # the state, between the loop and the render thread
        self.render_lock = threading.Lock()  # a Renderer serves one thread at a time
        self.orbit = Orbit()
        self.tf = TransferFunction.coerce(tf).with_window("robust")
        self.options = {"model": "auto", "shading": False, "step": 0.5, "exposure": 1.0,
                        "g": 0.0, "radius": 8.0, "albedo": 0.9, **options}
        #: False where ``renderer`` renders without the whole volume here.
        self.dense = renderer is None
        self.ranks = 1 if renderer is None else int(getattr(renderer, "ranks", 1))
        if renderer is None:
            self.renderer = Renderer(volume, self.tf, background=BACKGROUND)
        else:
            self.renderer = renderer
            renderer.set_transfer_function(self.tf)
        self.size = (512, 512)
        self.light = None  # towards the light in view space (x right, y up, z to the eye)
        self._coarse = None
        self._coarse_tf = None
        self.clip = None  # ((x0, x1), (y0, y1), (z0, z1)) fractions, or None
        self._clipped = None  # the renderer of the part inside the clip box
        self._clipped_tf = None
        self._drag = None  # (kind, x, y) of the button held
        self._gesture = None  # (zoom, pan) when a touch gesture started
        self.error = None
        self.on_change = None  # called (no arguments) when the state changed

    @property
    def coarse_available(self) -> bool:
        """Whether drags may use the coarse level (:meth:`coarse_renderer`):
        not where that would read the whole volume here."""
        return self.dense

    # -- the area protocol of trame-rca ---------------------------------------------------
    @property
    def img_cols_rows(self):
        rgb = self.frame(1.0)
        return rgb, rgb.shape[1], rgb.shape[0]

    def process_resize_event(self, width: int, height: int) -> None:
        with self.lock:
            self.size = (max(int(width), 8), max(int(height), 8))

    def process_interaction_event(self, event: dict) -> None:
        kind = event.get("type", "")
        x, y = float(event.get("x", 0)), float(event.get("y", 0))
        with self.lock:
            if kind.endswith("ButtonPress"):
                pan = kind.startswith(("Middle", "Right")) or bool(event.get("shiftKey"))
                self._drag = ("pan" if pan else "rotate", x, y)
            elif kind.endswith("ButtonRelease"):
                self._drag = None
            elif kind == "MouseMove" and self._drag is not None:
                mode, x0, y0 = self._drag
                if mode == "rotate":
                    self.orbit.rotate(x - x0, y - y0)
                else:
                    self.orbit.translate(x - x0, y - y0, self.size[1])
                self._drag = (mode, x, y)
            elif kind == "MouseWheel":
                spin = event.get("spinY", event.get("deltaY", 0)) or 0
                self.orbit.dolly(-float(spin))
            # Two-finger touch gestures (one finger drags like the mouse):
            # pinch to zoom, pan to move; factor and translation count from
            # the gesture's start.
            elif kind in ("StartPinch", "StartPan"):
                self._gesture = (self.orbit.zoom, self.orbit.pan)
            elif kind == "Pinch" and self._gesture is not None:
                factor = float(event.get("factor", 1.0) or 1.0)
                self.orbit.zoom = float(np.clip(self._gesture[0] * factor, 0.05, 50.0))
            elif kind == "Pan" and self._gesture is not None:
                tx, ty = (float(t) for t in (event.get("translation") or (0, 0))[:2])
                p0 = self._gesture[1]
                self.orbit.pan = (p0[0] - tx / self.size[1], p0[1] - ty / self.size[1])
            elif kind in ("EndPinch", "EndPan"):
                self._gesture = None
                return
            else:
                return
        self.changed()

    # -- state ----------------------------------------------------------------------------
    def changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def set_options(self, **options) -> None:
        unknown = set(options) - set(RENDER_OPTIONS)
        if unknown:
            raise ValueError(f"unknown view option(s) {', '.join(sorted(unknown))}")
        if "model" in options:
            _check_model(options["model"])
        with self.lock:
            self.options.update(options)
        self.changed()

    def set_light(self, towards) -> None:
        """One directional light, ``towards`` it in view space (x right, y
        up, z towards the viewer), as the page's light sphere gives it;
        ``None``: the model's default lights again."""
        if towards is None:
            with self.lock:
                self.light = None
            self.changed()
            return
        t = light_vector(towards)
        with self.lock:
            self.light = t
        self.changed()

    def set_clip(self, box) -> None:
        """Show only the part of the volume inside ``box`` = ``((x0, x1),
        (y0, y1), (z0, z1))``, fractions of each axis (``None`` or the unit
        box: all of it). The view does not move."""
        b = clip_box(box)
        full = ((0.0, 1.0),) * 3
        self._check_clip(b)
        renderer = None
        if b != full:
            from ..volume import Volume

            a, sp, org = self.volume.array, self.volume.spacing, self.volume.origin
            n = a.shape[::-1]  # x, y, z
            lo = [int(np.floor(f0 * (k - 1))) for (f0, _), k in zip(b, n, strict=True)]
            hi = [max(int(np.ceil(f1 * (k - 1))), i + 1) + 1
                  for (_, f1), k, i in zip(b, n, lo, strict=True)]
            sub = np.ascontiguousarray(a[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]])
            vol = Volume(sub, spacing=sp, origin=tuple(o + i * s for o, i, s in
                                                       zip(org, lo, sp, strict=True)))
            renderer = Renderer(vol, self._fixed_window(self.tf), background=BACKGROUND)
        with self.lock, self.render_lock:
            self.clip, self._clipped, self._clipped_tf = (None if b == full else b), renderer, \
                self.tf
        self.changed()

    def _check_clip(self, b) -> None:
        if b != ((0.0, 1.0),) * 3 and not self.dense:
            raise ValueError(
                f"clip: the clipping box is not available while {self.ranks} rank(s) render "
                f"(mpiexec): it renders a dense cropped copy of the volume, which would read "
                f"the whole volume on rank 0; view it in one process (without mpiexec) to "
                f"clip")

    def tone(self) -> str:
        """The tone curve of `fieldray render --tone auto`."""
        return "filmic" if self.options["model"] in ("shadow", "ambient") else "clip"

    def set_transfer_function(self, tf) -> None:
        tf = TransferFunction.coerce(tf)
        if tf.normalized and tf.window == "full":
            tf = tf.with_window("robust")
        with self.lock, self.render_lock:
            self.tf = tf
            self.renderer.set_transfer_function(tf)
        self.changed()

    def state(self) -> dict:
        """The whole view as JSON-ready data (camera, transfer function,
        options, frame size): what `save` writes and `restore` reads."""
        with self.lock:
            return {"format": "fieldray-view/1", "camera": self.orbit.to_dict(),
                    "tf": self.tf.to_dict(), "options": dict(self.options),
                    "clip": [list(c) for c in self.clip] if self.clip else None,
                    "light": list(self.light) if self.light else None,
                    "size": list(self.size)}

    def restore(self, state) -> None:
        """The view from :meth:`state`'s data (or its JSON text). Checked
        whole before anything changes."""
        if isinstance(state, (str, bytes)):
            try:
                state = json.loads(state)
            except ValueError as e:
                raise ValueError(f"state: not JSON ({e})") from None
        if not isinstance(state, dict) or state.get("format") != "fieldray-view/1":
            raise ValueError("state: expected a fieldray view state (format fieldray-view/1)")
        orbit = Orbit.from_dict(state.get("camera", {}))
        tf = TransferFunction.from_dict(state["tf"], "state: tf") if "tf" in state else None
        opts = state.get("options", {})
        if not isinstance(opts, dict) or set(opts) - set(RENDER_OPTIONS):
            raise ValueError(f"state: options must be a subset of {', '.join(RENDER_OPTIONS)}")
        light = state.get("light")
        light = None if light is None else light_vector(light)
        clip = clip_box(state.get("clip"))
        self._check_clip(clip)
        if "model" in opts:
            _check_model(opts["model"])
        # Everything checked: now the view changes.
        with self.lock:
            self.orbit = orbit
            self.light = light
        if tf is not None:
            self.set_transfer_function(tf)
        self.set_clip(clip)
        self.set_options(**opts)

    # -- frames ---------------------------------------------------------------------------
    def render(self, size, orbit: Orbit | None = None, coarse: bool = False) -> np.ndarray:
        """Linear premultiplied RGBA of the current view (or of ``orbit``'s)
        at ``size``; ``coarse``: from the half-resolution level (see
        :meth:`coarse_renderer`; ignored without one, :attr:`coarse_available`)."""
        with self.lock:
            camera = (orbit or self.orbit).camera(self.volume)
            opts = dict(self.options, device=self.device)
            if self.light is not None:
                opts["lights"] = [self._world_light(camera)]
            tf = self.tf
        with self.render_lock:
            if self._clipped is not None:  # (no coarse level of a clipped part)
                if self._clipped_tf is not tf:
                    self._clipped.set_transfer_function(self._fixed_window(tf))
                    self._clipped_tf = tf
                return self._clipped.render(camera, size, **opts)
            if coarse and self.dense:
                r = self.coarse_renderer()
                if self._coarse_tf is not tf:
                    r.set_transfer_function(self._fixed_window(tf))
                    self._coarse_tf = tf
                # The step is in voxels: half as many of the coarse ones.
                opts["step"] = max(opts["step"] / 2, 1e-3)
                return r.render(camera, size, **opts)
            return self.renderer.render(camera, size, **opts)

    def coarse_renderer(self) -> Renderer:
        """A renderer of the volume at half resolution (2 × 2 × 2 means,
        spacing doubled, the same bounds), built on first use and kept:
        what a drag shows of a volume too large to hold the frame rate."""
        if self._coarse is None:
            from ..volume import Volume

            if not self.dense:
                raise ValueError("coarse: no coarse level while the ranks render (it would "
                                 "read the whole volume on rank 0)")

            a = np.asarray(self.volume.array, np.float32)
            nz, ny, nx = (max(n // 2, 1) for n in a.shape)
            c = a[:2 * nz, :2 * ny, :2 * nx].reshape(nz, 2, ny, 2, nx, 2).mean((1, 3, 5)) \
                if min(a.shape) >= 4 else a
            sp = tuple(s * 2 for s in self.volume.spacing) if c is not a else \
                self.volume.spacing
            org = tuple(o + (s2 - s) / 2 for o, s, s2 in zip(self.volume.origin,
                                                               self.volume.spacing, sp,
                                                               strict=True))
            vol = Volume(c.astype(np.float32), spacing=sp, origin=org)
            self._coarse = Renderer(vol, self._fixed_window(self.tf), background=BACKGROUND)
            self._coarse_tf = self.tf
        return self._coarse

    def _fixed_window(self, tf: TransferFunction) -> TransferFunction:
        """``tf`` over the full volume's values (the coarse level's range
        and percentiles differ a little): the same colours on both."""
        if tf.normalized and isinstance(tf.window, str):
            return tf.with_window(tf.window_of(self.volume))
        return tf

    def _world_light(self, camera):
        from ..render import DirectionalLight

        f = np.subtract(camera.target, camera.eye)
        f /= np.linalg.norm(f)
        right = np.cross(f, camera.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, f)
        x, y, z = self.light
        towards = x * right + y * up - z * f
        return DirectionalLight(tuple(-towards), 1.0)

    def record(self, size, frames: int = 36, fmt: str = "gif") -> bytes:
        """An orbit about the current view's azimuth, ``frames`` frames, as
        GIF or MP4 bytes."""
        import os
        import tempfile

        from ..image import save_animation
        from ..resources import check_memory

        check_memory(float(size[0]) * size[1] * (16 * frames + 24), "size",
                     f"{frames} frames of {size[0]}x{size[1]}")
        with self.lock:
            base = Orbit.from_dict(self.orbit.to_dict())
        imgs = []
        for k in range(frames):
            o = Orbit.from_dict(base.to_dict())
            o.azimuth = (base.azimuth + 360.0 * k / frames) % 360.0
            imgs.append(self.render(size, o))
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, f"orbit.{fmt}")
            save_animation(imgs, path, fps=15, tone=self.tone())
            with open(path, "rb") as f:
                return f.read()

    def frame(self, scale: float = 1.0, coarse: bool = False) -> np.ndarray:
        """8-bit sRGB RGB at ``scale`` of the display size (from the coarse
        level with ``coarse``)."""
        w, h = self.size
        size = (max(int(w * scale), 8), max(int(h * scale), 8))
        # The conversion is the core's (fieldray.image.to_srgb8's arithmetic).
        return _native.srgb8(self.render(size, coarse=coarse), self.tone())

    def report_error(self, e: Exception) -> None:
        self.error = f"{type(e).__name__}: {e}"
        self.changed()
