"""What both of the viewer's pages share: a trame server on 127.0.0.1
behind a random token (:mod:`.security`), one frame area streamed by
:class:`~fieldray.viewer.stream.FrameStream`, the page's URL printed when the
server is up, and serving in the foreground or from a background thread."""

from __future__ import annotations

import asyncio
import sys

from . import security
from .stream import FrameStream

# Counts the frames the page has shown (window.fieldray.frames): every new
# image the frame area displays is one.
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


class WebApp:
    """A page with one frame area (``self.area``, shown by ``self.view``, a
    trame-rca ``RemoteControlledArea`` the subclass builds with id ``view``)
    and the routes ``self.routes()`` returns (``[(method, path, handler)]``)."""

    def __init__(self, area, token: str | None = None, target_ms: float = 80.0):
        from trame.app import get_server

        self.area = area
        self.token = token or security.new_token()
        self.server = get_server(f"fieldray-{id(self)}", client_type="vue3")
        self.server.cli.set_defaults(authKey=self.token)
        self.stream = None
        self.url = None
        self.view = None
        self._target_ms = target_ms
        self._open_browser = False
        self.server.controller.on_server_bind.add(self._bind)
        self.server.controller.on_server_ready.add(self._ready)

    def _apply(self, change) -> None:
        """Run a change the page asked for; a bad value is shown on the page
        (state ``error``) instead of ending the handler."""
        try:
            change()
            self.server.state.error = ""
        except (ValueError, TypeError, KeyError) as e:
            self.server.state.error = str(e)

    def routes(self) -> list:
        return []

    def middlewares(self) -> list:
        return []

    def _bind(self, wslink_server) -> None:
        app = wslink_server.app
        app.middlewares.insert(0, security.middleware(self.token, lambda: self.server.port))
        for method, path, handler in self.routes():
            app.router.add_route(method, path, handler)
        app.middlewares.extend(self.middlewares())

    def _ready(self, **_) -> None:
        from trame_rca.view_adapter import RcaViewAdapter

        self.stream = FrameStream(self.area, target_ms=self._target_ms)
        adapter = RcaViewAdapter(self.area, "view", scheduler=self.stream)
        self.view.add_view_handler(adapter)
        self.area.on_change = self.stream.schedule_render
        host = self.server.server_options.host
        self.url = f"http://{host}:{self.server.port}/?token={self.token}"
        print(self.url, flush=True)
        if self._open_browser:
            import webbrowser

            webbrowser.open(self.url)

    # -- running --------------------------------------------------------------------------
    def start_in_background(self, port: int = 0, host: str = "127.0.0.1",
                            timeout: float = 60.0) -> str:
        """Serve from a background thread (a notebook's kernel keeps running)
        and return the page's URL once the server is up."""
        import threading

        ready = threading.Event()
        self.server.controller.on_server_ready.add(lambda **_: ready.set())
        self._open_browser = False

        def run():
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            argv, sys.argv = sys.argv, sys.argv[:1]
            try:
                task = self.server.start(port=int(port), host=host, open_browser=False,
                                         show_connection_info=False, timeout=0,
                                         disable_logging=True, thread=True,
                                         exec_mode="coroutine")
            finally:
                sys.argv = argv
            loop.run_until_complete(task)

        threading.Thread(target=run, name="fieldray-viewer", daemon=True).start()
        if not ready.wait(timeout):
            raise RuntimeError(f"the viewer did not start within {timeout:g} s")
        return self.url

    def serve(self, port: int = 0, host: str = "127.0.0.1", open_browser: bool = True) -> None:
        """Serve until interrupted; prints the page's URL (with its token)."""
        self._open_browser = bool(open_browser)
        argv, sys.argv = sys.argv, sys.argv[:1]  # trame reads its options from argv
        try:
            self.server.start(port=int(port), host=host, open_browser=False,
                              show_connection_info=False, timeout=0, disable_logging=True)
        finally:
            sys.argv = argv
