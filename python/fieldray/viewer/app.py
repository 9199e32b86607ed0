"""The viewer's web app on trame: the page (the frame area of trame-rca,
the transfer-function editor of trame-color-opacity-editor, controls of
trame-vuetify, the slice views), its routes (state, transfer function,
screenshot, orbit recording) and the server, bound to 127.0.0.1 behind a
token."""

from __future__ import annotations

import asyncio
import base64
import json
import zlib

import numpy as np
from aiohttp import web

from .._checks import number
from ..render import MODELS
from ..sortfirst.render import SortFirstError
from ..transfer import TransferFunction
from . import slices, tf_editor
from .area import ViewArea
from .server import FRAME_COUNTER, WebApp
from .stream import encode

#: Largest document (state, transfer function) the page may send, bytes.
MAX_DOCUMENT = 1 << 20
#: Largest screenshot or recording side, pixels.
MAX_SIDE = 8192

# Reading a file the user picks, in the page: its text goes to the server,
# never its path.
READ_FILE = "(e) => { const f = e.target.files[0]; if (!f) return; f.text().then((t) => " \
    "trigger('{name}', [t])); e.target.value = ''; }"

# The light's direction by dragging on a sphere: a point on the disc is the
# direction towards the light (x right, y up, z towards the viewer).
LIGHT_SPHERE = """
(e) => { const r = e.currentTarget.getBoundingClientRect();
  let x = 2 * (e.clientX - r.left) / r.width - 1, y = 1 - 2 * (e.clientY - r.top) / r.height;
  const d = Math.hypot(x, y); if (d > 1) { x /= d; y /= d; }
  light = [x, y, Math.sqrt(Math.max(0, 1 - x * x - y * y))]; }
"""


# Over the editor's opacity area (the canvas's 8-pixel padding included).
BANDS_STYLE = "position:absolute;left:0;right:0;top:0;height:113px;pointer-events:none"
BAND_CSS = """
.fieldray-band { position:absolute; top:8px; bottom:8px; background:rgba(255,140,40,0.28);
  border-left:1px solid #f80; border-right:1px solid #f80; pointer-events:none; }
.fieldray-handle { position:absolute; top:0; bottom:0; width:8px; cursor:ew-resize;
  pointer-events:auto; background:linear-gradient(90deg, transparent 3px, #f80 3px,
  #f80 5px, transparent 5px); }
"""
# Dragging one edge ({part}: 0 the low, 1 the high; an isosurface moves both)
# of interval i while the pointer is held (captured by the handle); the
# overlay is the handle's grandparent (templates cannot reach `document`).
BAND_DRAG = (
    "(e) => { if (!e.buttons) return; "
    "const r = e.currentTarget.parentElement.parentElement.getBoundingClientRect(); "
    "const v = Math.min(1, Math.max(0, (e.clientX - r.left - 8) / (r.width - 16))); "
    "intervals = intervals.map((x, j) => { if (j != i) return x; "
    "if (x[0] == x[1]) return [v, v, ...x.slice(2)]; "
    "return {part} == 0 ? [Math.min(v, x[1] - 0.005), x[1], ...x.slice(2)] "
    ": [x[0], Math.max(v, x[0] + 0.005), ...x.slice(2)]; }); }")


class Viewer(WebApp):
    """One volume served to a browser: ``Viewer(volume).serve(port=8080)``."""

    def __init__(self, volume, tf="bands", token: str | None = None, renderer=None,
                 **options):
        super().__init__(ViewArea(volume, tf, renderer=renderer, **options), token)
        self._slice_request = None
        self._build()

    # -- state of the page ----------------------------------------------------------------
    def _tf_state(self, tf: TransferFunction) -> dict:
        color, opacity, ext = tf_editor.to_nodes(tf)
        return {"color_nodes": color, "opacity_nodes": opacity, "extinction_max": ext,
                "intervals": [list(iv) for iv in tf.intervals]}

    def _histogram(self) -> None:
        s = self.server.state
        window = self.area.tf.window_of(self.area.volume)
        s.histogram = tf_editor.histogram(self.area.volume, window, log=bool(s.hist_log))

    def _slice_images(self, point, tf) -> dict:
        scale = max(1, 192 // max(self.area.volume.shape))
        return {f"slice_{view}": slices.data_url(
            slices.slice_rgb(self.area.volume, tf, point, view), scale)
            for view in slices.VIEWS}

    def _slices(self) -> None:
        """The slice images, made on a worker thread once the loop is free
        (after the frame a change asked for has been started), so that they
        never delay it; the newest request wins."""
        s = self.server.state
        point, tf = [float(v) for v in s.slice_point], self.area.tf
        if not self.server.running:  # while the page is built: at once
            s.update(self._slice_images(point, tf))
            return
        self._slice_request = (point, tf)

        async def make():
            await asyncio.sleep(0)
            if self._slice_request != (point, tf):
                return  # a newer one follows
            images = await asyncio.get_running_loop().run_in_executor(
                None, self._slice_images, point, tf)
            if self._slice_request == (point, tf):
                with s:
                    s.update(images)

        asyncio.get_running_loop().create_task(make())

    def _edited_tf(self) -> None:
        """The transfer function from the editor's nodes and the intervals."""
        s = self.server.state
        ivs = [tuple(float(v) for v in iv) for iv in s.intervals]
        tf = tf_editor.from_nodes(s.color_nodes, s.opacity_nodes, s.extinction_max,
                                  name=s.preset, intervals=ivs)
        self.area.set_transfer_function(tf)
        self._slices()

    def _build(self) -> None:
        from trame.ui.vuetify3 import SinglePageWithDrawerLayout
        from trame.widgets import client, html, rca
        from trame.widgets import color_opacity_editor as coe
        from trame.widgets import vuetify3 as v

        server, state, ctrl = self.server, self.server.state, self.server.controller
        opts = self.area.options
        shape = self.area.volume.shape
        state.update({
            "preset": self.area.tf.name or "bands", "presets": TransferFunction.presets(),
            "models": ["auto", *MODELS], "error": "", "hist_log": True,
            "slice_point": [(shape[2] - 1) / 2, (shape[1] - 1) / 2, (shape[0] - 1) / 2],
            "light": None, "token": self.token,  # None: the model's default lights
            "clip_x": [0.0, 1.0], "clip_y": [0.0, 1.0], "clip_z": [0.0, 1.0],
            **{k: opts[k] for k in ("model", "shading", "step", "exposure", "g", "radius",
                                    "albedo")},
            **self._tf_state(self.area.tf)})
        self._histogram()
        self._slices()

        @state.change("model", "shading", "step", "exposure", "g", "radius", "albedo")
        def _options(**kw):
            def options():
                nums = {k: number(kw[k], k) for k in ("step", "exposure", "g", "radius",
                                                      "albedo")}
                self.area.set_options(model=str(kw["model"]), shading=bool(kw["shading"]),
                                      **nums)

            self._apply(options)

        @state.change("light")
        def _light(light, **_):
            self._apply(lambda: self.area.set_light(light))

        @state.change("clip_x", "clip_y", "clip_z")
        def _clip(clip_x, clip_y, clip_z, **_):
            self._apply(lambda: self.area.set_clip((clip_x, clip_y, clip_z)))

        @state.change("preset")
        def _preset(preset, **_):
            if preset not in TransferFunction.presets():
                state.error = f"preset: unknown {preset!r}"
                return
            tf = TransferFunction.preset(preset)
            state.update(self._tf_state(tf))
            self._apply(lambda: (self.area.set_transfer_function(tf), self._histogram(),
                                 self._slices()))

        @state.change("color_nodes", "opacity_nodes", "extinction_max", "intervals")
        def _nodes(**_):
            self._apply(self._edited_tf)

        @state.change("hist_log")
        def _hist(**_):
            self._histogram()

        @state.change("slice_point")
        def _point(**_):
            self._apply(self._slices)

        @ctrl.trigger("load_state")
        def _load_state(text):
            self._apply(lambda: (self.area.restore(text), self._sync_page()))

        @ctrl.trigger("load_tf")
        def _load_tf(text):
            def load():
                tf = TransferFunction.from_dict(json.loads(text), "transfer function")
                state.update(self._tf_state(tf if tf.normalized else tf))
                self.area.set_transfer_function(tf)
                self._slices()
            self._apply(load)

        @ctrl.trigger("add_band")
        def _add_band(kind):
            ivs = [list(iv) for iv in state.intervals]
            lo = 0.5 if kind == "isosurface" else 0.45
            hi = 0.5 if kind == "isosurface" else 0.55
            free = all(hi < a or lo > b for a, b, *_ in ivs)
            if not free:
                state.error = "intervals: the new one would overlap; move the others first"
                return
            ivs.append([lo, hi, 1.0, 0.55, 0.15, 0.8 if kind == "isosurface" else 0.6])
            state.intervals = sorted(ivs)
            if state.model == "ea":
                state.model = "auto"

        @ctrl.trigger("remove_band")
        def _remove_band(i):
            ivs = [list(iv) for iv in state.intervals]
            if 0 <= int(i) < len(ivs):
                del ivs[int(i)]
            state.intervals = ivs

        @ctrl.trigger("slice_click")
        def _slice_click(view, fx, fy):
            normal, rows, cols = slices.VIEWS[str(view)]
            p = [float(v) for v in state.slice_point]  # x, y, z
            n = self.area.volume.shape  # z, y, x
            p[2 - cols] = float(np.clip(fx, 0, 1)) * (n[cols] - 1)
            p[2 - rows] = (1 - float(np.clip(fy, 0, 1))) * (n[rows] - 1)
            state.slice_point = p

        with SinglePageWithDrawerLayout(server) as layout:
            layout.title.set_text("fieldray")
            client.Script(FRAME_COUNTER)
            client.Style(BAND_CSS)
            with layout.toolbar:
                v.VSpacer()
                v.VBtn("screenshot", variant="text", id="screenshot",
                       href=("`/fieldray/screenshot?token=${token}`",), target="_blank")
                v.VBtn("record orbit", variant="text", id="record",
                       href=("`/fieldray/record?token=${token}&frames=36`",), target="_blank")
                v.VBtn("link", variant="text", id="link",
                       href=("`/fieldray/link?token=${token}`",), target="_blank")
                v.VBtn("save view", variant="text", id="save-state",
                       href=("`/fieldray/state?token=${token}&download=1`",), target="_blank")
                with v.VBtn("load view", variant="text", tag="label"):
                    html.Input(type="file", accept=".json", style="display:none",
                               id="load-state", change=READ_FILE.replace("{name}", "load_state"))
            with layout.drawer as drawer:
                drawer.width = 340
                with v.VContainer(classes="pa-2"):
                    v.VSelect(label="transfer function", v_model=("preset",),
                              items=("presets",), density="compact", hide_details=True)
                    with html.Div(style="position:relative"):
                        coe.ColorOpacityEditor(
                            v_model_colorNodes=("color_nodes",),
                            v_model_opacityNodes=("opacity_nodes",),
                            histograms=("histogram",), show_histograms=True,
                            background_shape="histograms", scalar_range=([0, 1],),
                            histograms_range=([0, 1],), id="tf-editor",
                            style="width:100%;height:150px;")
                        # The intervals (bands) and isosurfaces (lines) of ch. 5 drawn
                        # over the histogram, their edges dragged along the value axis.
                        with html.Div(id="bands", style=BANDS_STYLE):
                            with html.Div(v_for="(iv, i) in intervals", key="i"):
                                html.Div(v_if="iv[0] < iv[1]", classes="fieldray-band",
                                         style=("`left:calc(8px + ${iv[0]} * (100% - 16px));"
                                                "width:calc(${iv[1] - iv[0]} * (100% - 16px));`"
                                                ,))
                                for part in (0, 1):
                                    html.Div(
                                        classes="fieldray-handle", __events=[
                                            "pointerdown", "pointermove"],
                                        v_show=f"iv[0] < iv[1] || {part} == 0",
                                        id=(f"`band-${{i}}-{part}`",),
                                        style=(f"`left:calc(8px + ${{iv[{part}]}} * "
                                               f"(100% - 16px) - 4px)`",),
                                        pointerdown="(e) => e.target.setPointerCapture("
                                        "e.pointerId)",
                                        pointermove=BAND_DRAG.replace("{part}", str(part)))
                    with v.VRow(dense=True):
                        v.VSwitch(label="log counts", v_model=("hist_log",), density="compact",
                                  hide_details=True)
                        v.VBtn("save", size="small", variant="text",
                               href=("`/fieldray/tf?token=${token}`",), target="_blank")
                        with v.VBtn("load", size="small", variant="text", tag="label"):
                            html.Input(type="file", accept=".json", style="display:none",
                                       change=READ_FILE.replace("{name}", "load_tf"))
                    v.VSlider(label="extinction", v_model=("extinction_max",), min=0.5,
                              max=400, step=0.5, thumb_label=True, density="compact",
                              hide_details=True)
                    # Interval volumes and isosurfaces (ch. 5) as bands and lines.
                    with html.Div(v_for="(iv, i) in intervals", key="i", classes="d-flex"):
                        v.VRangeSlider(
                            v_if="iv[0] < iv[1]", model_value=("[iv[0], iv[1]]",),
                            update_modelValue="intervals = intervals.map((x, j) => j == i ? "
                            "[$event[0], $event[1], ...x.slice(2)] : x)",
                            min=0, max=1, step=0.005, density="compact", hide_details=True,
                            color="orange", label="interval")
                        v.VSlider(
                            v_else=True, model_value=("iv[0]",),
                            update_modelValue="intervals = intervals.map((x, j) => j == i ? "
                            "[$event, $event, ...x.slice(2)] : x)",
                            min=0, max=1, step=0.005, density="compact", hide_details=True,
                            color="orange", label="isosurface")
                        v.VBtn(icon="mdi-close", size="x-small", variant="text",
                               click="trigger('remove_band', [i])")
                    with v.VRow(dense=True):
                        v.VBtn("+ isosurface", size="small", variant="text",
                               click="trigger('add_band', ['isosurface'])")
                        v.VBtn("+ interval", size="small", variant="text",
                               click="trigger('add_band', ['interval'])")
                    v.VDivider(classes="my-2")
                    v.VSelect(label="model", v_model=("model",), items=("models",),
                              density="compact", hide_details=True, id="model")
                    v.VSwitch(label="shading", v_model=("shading",), density="compact",
                              hide_details=True)
                    v.VSlider(label="step", v_model=("step",), min=0.1, max=2.0, step=0.05,
                              thumb_label=True, density="compact", hide_details=True)
                    v.VSlider(label="exposure", v_model=("exposure",), min=0.1, max=4.0,
                              step=0.05, thumb_label=True, density="compact",
                              hide_details=True)
                    with html.Div(v_show="['shadow', 'ambient', 'ao'].includes(model)"):
                        v.VSlider(label="g", v_model=("g",), min=-0.9, max=0.9, step=0.05,
                                  thumb_label=True, density="compact", hide_details=True)
                        v.VSlider(label="radius", v_model=("radius",), min=1, max=32, step=1,
                                  thumb_label=True, density="compact", hide_details=True)
                        v.VSlider(label="albedo", v_model=("albedo",), min=0, max=1,
                                  step=0.05, thumb_label=True, density="compact",
                                  hide_details=True)
                        html.Div("light: drag on the sphere", classes="text-caption")
                        with html.Div(style="width:96px;height:96px;border-radius:50%;"
                                      "background:radial-gradient(circle at 40% 35%, #ddd,"
                                      " #333);position:relative;cursor:crosshair",
                                      id="light-sphere", __events=["mousedown",
                                                                   "mousemove"],
                                      mousedown=LIGHT_SPHERE,
                                      mousemove="(e) => e.buttons && (" + LIGHT_SPHERE
                                      + ")(e)"):
                            html.Div(style=("`position:absolute;width:10px;height:10px;"
                                            "border-radius:50%;background:#fc0;left:"
                                            "${43 + 43 * (light || [0.4, 0.6])[0]}px;top:"
                                            "${43 - 43 * (light || [0.4, 0.6])[1]}px`",))
                    dense = self.area.dense  # (not while the ranks render: see set_clip)
                    html.Div("clipping box" if dense else "clipping box (in one process "
                             "only)", classes="text-caption mt-2")
                    for axis in "xyz":
                        v.VRangeSlider(v_model=(f"clip_{axis}",), min=0, max=1, step=0.01,
                                       label=axis, density="compact", hide_details=True,
                                       id=f"clip-{axis}", disabled=not dense)
                    html.Div("{{ error }}", v_show="error", style="color:#f66", id="error")
            with layout.content:
                with html.Div(style="display:flex;width:100%;height:100%"):
                    with html.Div(style="flex:3;min-width:0;height:100%"):
                        self.view = rca.RemoteControlledArea(
                            name="view", display="image", id="view",
                            style="width:100%;height:100%;")
                    with html.Div(style="flex:1;min-width:160px;max-width:220px;"
                                  "background:#111;overflow:auto", id="slices"):
                        for name in slices.VIEWS:
                            html.Div(name, style="color:#aaa;font-size:12px;padding:2px")
                            html.Img(src=(f"slice_{name}",), id=f"slice-{name}",
                                     __events=["click"],
                                     style="width:100%;image-rendering:pixelated;cursor:"
                                     "crosshair",
                                     click=f"(e) => {{ const r = e.target."
                                     f"getBoundingClientRect(); trigger('slice_click', "
                                     f"['{name}', (e.clientX - r.left) / r.width, "
                                     f"(e.clientY - r.top) / r.height]); }}")

    def _sync_page(self) -> None:
        s, o = self.server.state, self.area.options
        clip = self.area.clip or ((0.0, 1.0),) * 3
        with s:
            for k in ("model", "shading", "step", "exposure", "g", "radius", "albedo"):
                s[k] = o[k]
            s.update(self._tf_state(self.area.tf))
            s.clip_x, s.clip_y, s.clip_z = (list(c) for c in clip)
            s.light = list(self.area.light) if self.area.light else None

    # -- routes ---------------------------------------------------------------------------
    def routes(self) -> list:
        return [("GET", "/fieldray/state", self._get_state),
                ("POST", "/fieldray/state", self._post_state),
                ("GET", "/fieldray/tf", self._get_tf),
                ("GET", "/fieldray/screenshot", self._screenshot),
                ("GET", "/fieldray/record", self._record),
                ("GET", "/fieldray/link", self._link)]

    def middlewares(self) -> list:
        return [self._view_param]

    async def _get_state(self, request):
        doc = {**self.area.state(), "frame": self.stream.last if self.stream else {},
               "ranks": self.area.ranks}
        headers = {"Content-Disposition": "attachment; filename=fieldray-view.json"} \
            if request.query.get("download") else None
        return web.json_response(doc, headers=headers)

    async def _get_tf(self, request):
        return web.json_response(self.area.tf.to_dict(), headers={
            "Content-Disposition": "attachment; filename=transfer-function.json"})

    async def _post_state(self, request):
        body = b""
        while len(body) <= MAX_DOCUMENT:  # no more than the limit is ever held
            chunk = await request.content.read(1 << 16)
            if not chunk:
                break
            body += chunk
        if len(body) > MAX_DOCUMENT:
            return web.json_response({"error": f"state: larger than {MAX_DOCUMENT} bytes"},
                                     status=413)
        try:
            self.area.restore(body.decode("utf-8", errors="replace"))
        except (ValueError, TypeError, KeyError) as e:
            return web.json_response({"error": str(e)}, status=400)
        self._sync_page()
        return web.json_response(self.area.state())

    async def _link(self, request):
        """The page's URL with the whole view in it (``&view=``, base64url
        JSON), to bookmark or share with the token's holders."""
        doc = json.dumps(self.area.state(), separators=(",", ":")).encode()
        code = base64.urlsafe_b64encode(zlib.compress(doc, 9)).decode().rstrip("=")
        raise web.HTTPFound(f"/?token={self.token}&view={code}")

    @web.middleware
    async def _view_param(self, request, handler):
        """``/?view=...`` (from :meth:`_link`): the page opens on that view."""
        code = request.query.get("view") if request.path == "/" else None
        if code:
            try:
                z = zlib.decompressobj()
                doc = z.decompress(base64.urlsafe_b64decode(code + "=" * (-len(code) % 4)),
                                   MAX_DOCUMENT + 1)  # never more than the limit held
                if len(doc) > MAX_DOCUMENT or z.unconsumed_tail:
                    raise ValueError(f"larger than {MAX_DOCUMENT} bytes")
                self.area.restore(doc.decode("utf-8", errors="replace"))
                self._sync_page()
            except (ValueError, TypeError, KeyError, zlib.error) as e:
                self.server.state.error = f"view (from the URL): {e}"
        return await handler(request)

    def _size(self, request) -> tuple[int, int]:
        w = int(request.query.get("w", self.area.size[0]))
        h = int(request.query.get("h", self.area.size[1]))
        if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
            raise ValueError(f"w, h: expected 1..{MAX_SIDE} pixels, got {w}x{h}")
        return w, h

    async def _screenshot(self, request):
        from ..image import to_srgb8

        try:
            size = self._size(request)
            img = await asyncio.get_running_loop().run_in_executor(None, self.area.render,
                                                                   size)
        except (ValueError, TypeError, SortFirstError) as e:
            return web.json_response({"error": str(e)}, status=400)
        data, mime = encode(to_srgb8(img, self.area.tone())[..., :3], lossless=True)
        return web.Response(body=data, content_type=mime, headers={
            "Content-Disposition": "inline; filename=fieldray.png"})

    async def _record(self, request):
        try:
            size = self._size(request)
            frames = int(request.query.get("frames", 36))
            fmt = request.query.get("format", "gif")
            if not 1 <= frames <= 720 or fmt not in ("gif", "mp4"):
                raise ValueError("frames: 1..720; format: gif or mp4")
            data = await asyncio.get_running_loop().run_in_executor(
                None, self.area.record, size, frames, fmt)
        except (ValueError, TypeError, SortFirstError) as e:
            return web.json_response({"error": str(e)}, status=400)
        mime = "image/gif" if fmt == "gif" else "video/mp4"
        return web.Response(body=data, content_type=mime, headers={
            "Content-Disposition": f"attachment; filename=fieldray-orbit.{fmt}"})
