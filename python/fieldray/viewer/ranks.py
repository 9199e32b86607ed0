"""The viewer under ``mpiexec``: every rank renders (sort-first, thesis
ch. 6), rank 0 serves the page (issue 16, the final gather of issue 18).

Rank 0's :class:`~fieldray.viewer.area.ViewArea` renders through a
:class:`RankRenderer`: each request (a frame: the camera, the size and the
options; or a new transfer function) goes to the other ranks as a small
message, then rank 0 makes the same :class:`~fieldray.sortfirst.SortFirst`
call; the other ranks wait in :func:`serve_ranks` and make it too, so every
rank calls ``SortFirst.render`` with the same arguments and the image comes
back on rank 0.

A frame that fails raises on every rank (SortFirst does that): rank 0's
viewer shows the error as it shows any render error, the other ranks go on
serving. Stopping rank 0's server (Ctrl-C: mpiexec passes it to every
rank, and the others wait for rank 0's word) sends the stop message, and
every rank returns.

The waiting ranks poll for the next message (every millisecond while frames
come, every 20 ms once idle), so that a viewer left open does not keep a
core busy per rank.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time

#: The tag of the viewer's messages (SortFirst's collectives use none).
TAG = 0x5F1E
#: Seconds between polls while frames come, and once idle.
POLL_BUSY, POLL_IDLE = 0.001, 0.02
#: Seconds after the last message before the waiting ranks poll slower.
IDLE_AFTER = 2.0


def _camera_message(camera) -> dict:
    return {"eye": tuple(camera.eye), "target": tuple(camera.target), "up": tuple(camera.up),
            "fov": camera.fov, "orthographic": camera.orthographic,
            "ortho_height": camera.ortho_height}


def _camera(d: dict):
    from ..camera import Camera

    return Camera(**d)


def _transfer_function(d: dict):
    from ..transfer import TransferFunction

    return TransferFunction.from_dict(d, "transfer function")


def _apply(sf, message):
    """What ``message`` asks of ``sf`` (every rank does the same)."""
    kind = message[0]
    if kind == "render":
        _, camera, size, options = message
        return sf.render(_camera(camera), tuple(size), **options)
    if kind == "tf":
        return sf.set_transfer_function(_transfer_function(message[1]))
    raise ValueError(f"viewer ranks: unknown message {kind!r}")


class RankRenderer:
    """Rank 0's side: what :class:`~fieldray.viewer.area.ViewArea` uses of a
    renderer (:meth:`render`, :meth:`set_transfer_function`), each request
    sent to the other ranks first. :meth:`stop` (once the server stops)
    ends :func:`serve_ranks` on every rank. One request at a time, from any
    thread."""

    def __init__(self, sort_first):
        self.sort_first = sort_first
        self.comm = sort_first.comm
        if self.comm.Get_rank() != 0:
            raise ValueError("RankRenderer: only rank 0 serves the viewer; the other ranks "
                             "call serve_ranks")
        self.ranks = self.comm.Get_size()
        self._lock = threading.Lock()
        self._stopped = False

    def _send(self, message) -> None:
        for r in range(1, self.ranks):  # (the others poll for it: no wait)
            self.comm.send(message, dest=r, tag=TAG)

    def _request(self, message):
        with self._lock:
            if self._stopped:
                raise RuntimeError("viewer ranks: stopped (the server is shutting down)")
            self._send(message)
            return _apply(self.sort_first, message)

    def render(self, camera, size, **options):
        """The frame on every rank; the image (linear premultiplied RGBA) here."""
        w, h = size
        return self._request(("render", _camera_message(camera), (int(w), int(h)),
                              dict(options)))

    def set_transfer_function(self, tf) -> None:
        from ..transfer import TransferFunction

        self._request(("tf", TransferFunction.coerce(tf).to_dict()))

    def stop(self) -> None:
        """The other ranks return from :func:`serve_ranks` (after a frame in
        flight); later requests raise. Idempotent."""
        with self._lock:
            if not self._stopped:
                self._stopped = True
                self._send(("stop",))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


@contextlib.contextmanager
def _interrupts_ignored():
    """mpiexec passes Ctrl-C to every rank: the waiting ones go on until
    rank 0, which stops its server on it, says stop."""
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        yield
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def serve_ranks(sort_first) -> int:
    """The other ranks' side (rank ≠ 0): do what rank 0's
    :class:`RankRenderer` asks, the same calls on ``sort_first``, until it
    says stop. A failing request is rank 0's to report (the frame fails on
    every rank); this loop goes on. Returns the number of requests served."""
    comm = sort_first.comm
    if comm.Get_rank() == 0:
        raise ValueError("serve_ranks: rank 0 serves the viewer (RankRenderer), the other "
                         "ranks call serve_ranks")
    served, last = 0, time.monotonic()
    with _interrupts_ignored():
        while True:
            if not comm.iprobe(source=0, tag=TAG):
                idle = time.monotonic() - last > IDLE_AFTER
                time.sleep(POLL_IDLE if idle else POLL_BUSY)
                continue
            message = comm.recv(source=0, tag=TAG)
            if message[0] == "stop":
                return served
            try:
                _apply(sort_first, message)
            except Exception:  # noqa: BLE001 - every rank failed; rank 0 reports it
                pass
            served += 1
            last = time.monotonic()


def view(volume, tf="bands", *, port: int = 0, host: str = "127.0.0.1",
         open_browser: bool = True, comm=None, memory_budget=None, cache: str = "proximity",
         balance: str = "cost", brick: int = 64, shadows: str = "auto", **options):
    """:func:`fieldray.view` under mpiexec (every rank calls it with the same
    arguments): rank 0 serves the page until it is stopped and returns the
    :class:`~fieldray.viewer.app.Viewer`; the other ranks render for it and
    return ``None`` when it stops. ``memory_budget``, ``cache``, ``balance``,
    ``brick`` and ``shadows`` are :class:`~fieldray.sortfirst.SortFirst`'s."""
    from ..sortfirst import SortFirst, world_comm
    from ..transfer import TransferFunction
    from ..volume import as_volume
    from .area import BACKGROUND

    comm = world_comm() if comm is None else comm
    vol = as_volume(volume)
    # The viewer's transfer function (ViewArea sends it again when it starts).
    start_tf = TransferFunction.coerce(tf).with_window("robust")
    sf = SortFirst(vol, start_tf, comm=comm, memory_budget=memory_budget, cache=cache,
                   balance=balance, brick=brick, shadows=shadows, background=BACKGROUND)
    if comm.Get_rank() != 0:
        serve_ranks(sf)
        return None
    from .app import Viewer

    with RankRenderer(sf) as renderer:  # stops the other ranks however this ends
        viewer = Viewer(vol, tf, renderer=renderer, **options)
        viewer.serve(port=port, host=host, open_browser=open_browser)
    return viewer
