"""The viewer's web app on trame: the page (the frame area of trame-rca,
controls of trame-vuetify), its routes (state, screenshot) and the server
bound to 127.0.0.1 behind a token."""

from __future__ import annotations

import sys

from aiohttp import web

from ..render import MODELS
from ..transfer import TransferFunction
from . import security
from .area import ViewArea
from .stream import FrameStream

#: Largest state document the page may send (bytes).
MAX_STATE = 1 << 20

# Counts the frames the page has shown (window.fieldray.frames): every new
# image the area displays is one.
FRAME_COUNTER = """
window.fieldray = window.fieldray || {frames: 0};
(function watch() {
  const root = document.getElementById('view');
  if (!root) { setTimeout(watch, 50); return; }
  const seen = new WeakSet();
  const hook = (img) => {
    if (seen.has(img)) return;
    seen.add(img);
    img.addEventListener('load', () => { window.fieldray.frames += 1; });
  };
  root.querySelectorAll('img').forEach(hook);
  new MutationObserver(() => root.querySelectorAll('img').forEach(hook))
    .observe(root, {childList: true, subtree: true});
})();
"""


class Viewer:
    """One volume served to a browser: ``Viewer(volume).serve(port=8080)``."""

    def __init__(self, volume, tf="bands", token: str | None = None, **options):
        from trame.app import get_server

        self.area = ViewArea(volume, tf, **options)
        self.token = token or security.new_token()
        self.server = get_server(f"fieldray-{id(self)}", client_type="vue3")
        self.server.cli.set_defaults(authKey=self.token)
        self.stream = None
        self.url = None
        self._build()

    # -- the page -------------------------------------------------------------------------
    def _build(self) -> None:
        from trame.ui.vuetify3 import SinglePageWithDrawerLayout
        from trame.widgets import client, html, rca
        from trame.widgets import vuetify3 as v

        server, state, ctrl = self.server, self.server.state, self.server.controller
        opts = self.area.options
        state.update({"preset": self.area.tf.name or "bands", "model": opts["model"],
                      "shading": opts["shading"], "step": opts["step"],
                      "exposure": opts["exposure"], "error": "", "presets":
                      TransferFunction.presets(), "models": ["auto", *MODELS]})

        @state.change("model", "shading", "step", "exposure")
        def _options(model, shading, step, exposure, **_):
            self._apply(lambda: self.area.set_options(
                model=str(model), shading=bool(shading), step=float(step),
                exposure=float(exposure)))

        @state.change("preset")
        def _preset(preset, **_):
            if preset not in TransferFunction.presets():
                state.error = f"preset: unknown {preset!r}"
                return
            self._apply(lambda: self.area.set_transfer_function(preset))

        ctrl.on_server_bind.add(self._bind)
        ctrl.on_server_ready.add(self._ready)

        with SinglePageWithDrawerLayout(server) as layout:
            layout.title.set_text("fieldray")
            client.Script(FRAME_COUNTER)
            with layout.drawer:
                with v.VContainer():
                    v.VSelect(label="transfer function", v_model=("preset",),
                              items=("presets",), density="compact")
                    v.VSelect(label="model", v_model=("model",), items=("models",),
                              density="compact")
                    v.VSwitch(label="shading", v_model=("shading",), density="compact")
                    v.VSlider(label="step", v_model=("step",), min=0.1, max=2.0, step=0.05,
                              thumb_label=True, density="compact")
                    v.VSlider(label="exposure", v_model=("exposure",), min=0.1, max=4.0,
                              step=0.05, thumb_label=True, density="compact")
                    html.Div("{{ error }}", v_show="error", style="color:#f66")
            with layout.content:
                with v.VContainer(fluid=True, classes="pa-0 fill-height"):
                    self.view = rca.RemoteControlledArea(
                        name="view", display="image", id="view",
                        style="width:100%;height:100%;")

    def _apply(self, change) -> None:
        try:
            change()
            self.server.state.error = ""
        except (ValueError, TypeError) as e:
            self.server.state.error = str(e)

    # -- server hooks ---------------------------------------------------------------------
    def _bind(self, wslink_server) -> None:
        app = wslink_server.app
        app.middlewares.insert(0, security.middleware(self.token, lambda: self.server.port))
        app.router.add_get("/fieldray/state", self._get_state)
        app.router.add_post("/fieldray/state", self._post_state)
        app.router.add_get("/fieldray/screenshot", self._screenshot)

    def _ready(self, **_) -> None:
        from trame_rca.view_adapter import RcaViewAdapter

        self.stream = FrameStream(self.area)
        adapter = RcaViewAdapter(self.area, "view", scheduler=self.stream)
        self.view.add_view_handler(adapter)
        self.area.on_change = self.stream.schedule_render
        host = self.server.server_options.host
        self.url = f"http://{host}:{self.server.port}/?token={self.token}"
        print(self.url, flush=True)
        if self._open_browser:
            import webbrowser

            webbrowser.open(self.url)

    async def _get_state(self, request):
        doc = {**self.area.state(), "frame": self.stream.last if self.stream else {}}
        return web.json_response(doc)

    async def _post_state(self, request):
        if request.content_length is not None and request.content_length > MAX_STATE:
            return web.json_response({"error": f"state: larger than {MAX_STATE} bytes"},
                                     status=413)
        body = await request.content.read(MAX_STATE + 1)
        if len(body) > MAX_STATE:
            return web.json_response({"error": f"state: larger than {MAX_STATE} bytes"},
                                     status=413)
        try:
            self.area.restore(body.decode("utf-8", errors="replace"))
        except (ValueError, TypeError, KeyError) as e:
            return web.json_response({"error": str(e)}, status=400)
        self._sync_page()
        return web.json_response(self.area.state())

    def _sync_page(self) -> None:
        s, o = self.server.state, self.area.options
        with s:
            s.model, s.shading, s.step, s.exposure = (o["model"], o["shading"], o["step"],
                                                      o["exposure"])

    async def _screenshot(self, request):
        import asyncio

        from ..image import to_srgb8
        from .stream import encode

        try:
            w = int(request.query.get("w", self.area.size[0]))
            h = int(request.query.get("h", self.area.size[1]))
            img = await asyncio.get_running_loop().run_in_executor(
                None, self.area.render, (w, h))
        except (ValueError, TypeError) as e:
            return web.json_response({"error": str(e)}, status=400)
        data, mime = encode(to_srgb8(img)[..., :3], lossless=True)
        return web.Response(body=data, content_type=mime)

    # -- running --------------------------------------------------------------------------
    def serve(self, port: int = 0, host: str = "127.0.0.1", open_browser: bool = True) -> None:
        """Serve until interrupted; prints the page's URL (with its token)."""
        self._open_browser = bool(open_browser)
        argv, sys.argv = sys.argv, sys.argv[:1]  # trame reads its options from argv
        try:
            self.server.start(port=int(port), host=host, open_browser=False,
                              show_connection_info=False, timeout=0,
                              disable_logging=True)
        finally:
            sys.argv = argv

