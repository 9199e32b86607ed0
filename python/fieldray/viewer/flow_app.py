"""The flow-steering page (`fieldray view --flow`, thesis Section 8.7): the
simulation runs live on the server; the page shows it and steers it
(obstacles by pointer, inflow speed, outlets, play/pause/step, overlay, MP4
export)."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

from aiohttp import web

from .flow_area import OVERLAYS, FlowArea
from .server import FRAME_COUNTER, WebApp


class FlowViewer(WebApp):
    def __init__(self, scene=None, token: str | None = None, **sim_options):
        super().__init__(FlowArea(scene, **sim_options), token, target_ms=80.0)
        self._sim_pool = ThreadPoolExecutor(1, thread_name_prefix="fieldray-flow")
        self._build()

    def _build(self) -> None:
        from trame.ui.vuetify3 import SinglePageWithDrawerLayout
        from trame.widgets import client, html, rca
        from trame.widgets import vuetify3 as v

        server, state, ctrl = self.server, self.server.state, self.server.controller
        area = self.area
        state.update({"playing": area.playing, "inflow": area.sim.inflow_speed,
                      "outlets": list(area.outlets_on), "overlay": area.overlay,
                      "overlays": list(OVERLAYS), "status": "", "error": "",
                      "token": self.token,
                      "outlet_names": [f"{side} {c}" for side, c, _ in area.scene.outlets]})

        @state.change("playing")
        def _play(playing, **_):
            area.playing = bool(playing)

        @state.change("inflow")
        def _inflow(inflow, **_):
            self._apply(lambda: area.set_inflow(inflow))

        @state.change("outlets")
        def _outlets(outlets, **_):
            self._apply(lambda: area.set_outlets(outlets))

        @state.change("overlay")
        def _overlay(overlay, **_):
            self._apply(lambda: area.set_overlay(overlay))

        @ctrl.trigger("step")
        def _step():
            state.playing = False
            area.playing = False
            asyncio.get_running_loop().run_in_executor(self._sim_pool, self._one_step)

        with SinglePageWithDrawerLayout(server) as layout:
            layout.title.set_text("fieldray flow")
            client.Script(FRAME_COUNTER)
            with layout.toolbar:
                v.VSpacer()
                v.VBtn(v_text="playing ? 'pause' : 'play'", variant="text", id="play",
                       click="playing = !playing")
                v.VBtn("step", variant="text", id="step", click="trigger('step')")
                v.VBtn("export MP4", variant="text", id="export",
                       href=("`/fieldray/flow/record?token=${token}`",), target="_blank")
            with layout.drawer:
                with v.VContainer(classes="pa-2"):
                    html.Div("Drag an obstacle to move it, draw new ones on the fluid, "
                             "erase with the right button or shift.", classes="text-caption")
                    v.VSlider(label="inflow", v_model=("inflow",), min=0, max=3, step=0.05,
                              thumb_label=True, density="compact", hide_details=True)
                    html.Div("outlets", classes="text-caption mt-2")
                    v.VCheckbox(v_for="(name, i) in outlet_names", key="i", label=("name",),
                                model_value=("outlets[i]",),
                                update_modelValue="outlets = outlets.map((x, j) => j == i ? "
                                "$event : x)", density="compact", hide_details=True)
                    v.VSelect(label="overlay", v_model=("overlay",), items=("overlays",),
                              density="compact", hide_details=True)
                    html.Div("{{ status }}", classes="text-caption mt-2", id="status")
                    html.Div("{{ error }}", v_show="error", style="color:#f66")
            with layout.content:
                with v.VContainer(fluid=True, classes="pa-0 fill-height"):
                    self.view = rca.RemoteControlledArea(
                        name="view", display="image", id="view", image_style="width:100%;"
                        "height:100%;object-fit:fill;", style="width:100%;height:100%;")

    def _one_step(self) -> None:
        try:
            self.area.step(1)
        except Exception as e:  # a failed solve stops the run, the page says why
            self.area.report_error(e)
        self.area.changed()

    def _ready(self, **kw) -> None:
        super()._ready(**kw)
        loop = asyncio.get_running_loop()

        async def run():
            while True:
                if self.area.playing:
                    await loop.run_in_executor(self._sim_pool, self._one_step)
                    await asyncio.sleep(0)
                else:
                    await asyncio.sleep(0.05)

        async def status():
            s = self.server.state
            while True:
                st = self.area.status()
                rate = st["steps_per_second"]
                with s:
                    s.status = (f"step {st['steps']}, t = {st['time']:.1f}"
                                + (f", {rate:.1f} steps/s" if rate else ""))
                    if self.area.error:
                        s.error, s.playing = self.area.error, False
                await asyncio.sleep(1.0)

        loop.create_task(run())
        loop.create_task(status())

    # -- routes ---------------------------------------------------------------------------
    def routes(self) -> list:
        return [("GET", "/fieldray/flow/state", self._state),
                ("GET", "/fieldray/flow/record", self._record)]

    async def _state(self, request):
        return web.json_response({**self.area.status(),
                                  "frame": self.stream.last if self.stream else {}})

    async def _record(self, request):
        try:
            data = await asyncio.get_running_loop().run_in_executor(None,
                                                                    self.area.record_mp4)
        except ValueError as e:
            return web.json_response({"error": str(e)}, status=400)
        return web.Response(body=data, content_type="video/mp4", headers={
            "Content-Disposition": "attachment; filename=fieldray-flow.mp4"})
