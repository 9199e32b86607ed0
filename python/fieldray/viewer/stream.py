"""Frames for the page, as trame-rca's Remote Controlled Area shows them
(an implementation of its render-scheduler protocol): while the user drags,
JPEG frames at a resolution scaled down as needed to hold the frame time;
about half a second after the last change, one full-resolution PNG (lossless)
still frame. Only the newest state is rendered (pointer events update the
camera at once; a render takes whatever is current when it starts) and at
most one frame is in flight. Renders run on a worker thread, so the event
loop keeps taking events meanwhile."""

from __future__ import annotations

import asyncio
import io
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: Longest wait (seconds) after the last change before the still frame.
STILL_DELAY = 0.5
#: The smallest share of the display's width and height an interactive frame gets.
MIN_SCALE = 0.25


def encode(rgb: np.ndarray, lossless: bool, quality: int = 80) -> tuple[bytes, str]:
    from PIL import Image

    buf = io.BytesIO()
    im = Image.fromarray(rgb)
    if lossless:
        im.save(buf, format="PNG", compress_level=1)
        return buf.getvalue(), "image/png"
    im.save(buf, format="JPEG", quality=quality)
    return buf.getvalue(), "image/jpeg"


class FrameStream:
    """Render scheduler for one area: ``area.frame(scale)`` renders the
    current state at ``scale`` of the display size and returns 8-bit RGB."""

    def __init__(self, area, target_ms: float = 80.0, still_delay: float = STILL_DELAY):
        self._area = area
        self._push = None
        self.target_ms = float(target_ms)
        self.still_delay = float(still_delay)
        self.scale = 1.0  # of the interactive frames; adapted to the frame time
        self.coarse = False  # interactive frames from the coarse level
        self._pending = asyncio.Event()
        self._closing = False
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="fieldray-render")
        self._task = asyncio.get_event_loop().create_task(self._run())
        self.frames = 0
        self.last = {}  # what the last frame was: kind, seconds, size

    # -- the scheduler protocol of trame-rca ---------------------------------------------
    @property
    def rca(self):
        return self._area

    @property
    def target_fps(self) -> float:
        return 1000.0 / self.target_ms

    @target_fps.setter
    def target_fps(self, fps: float) -> None:
        self.target_ms = 1000.0 / max(float(fps), 1e-3)

    def set_push_callback(self, callback) -> None:
        self._push = callback

    def schedule_render(self) -> None:
        self._pending.set()

    def reset(self) -> None:
        pass

    async def close(self) -> None:
        self._closing = True
        self._pending.set()
        self._task.cancel()
        await asyncio.gather(self._task, return_exceptions=True)
        self._pool.shutdown(wait=False)

    # -- the loop -------------------------------------------------------------------------
    async def _frame(self, scale: float, lossless: bool, coarse: bool = False):
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        rgb = await loop.run_in_executor(self._pool, self._area.frame, scale, coarse)
        seconds = time.perf_counter() - t0
        data, mime = await loop.run_in_executor(self._pool, encode, rgb, lossless)
        h, w = rgb.shape[:2]
        meta = {"type": mime, "codec": "", "w": w, "h": h, "st": int(time.time() * 1000),
                "key": "key", "quality": 100 if lossless else 80}
        self.frames += 1
        self.last = {"kind": "still" if lossless else "interactive", "seconds": seconds,
                     "size": [w, h], "frames": self.frames, "coarse": coarse}
        if self._push is not None:
            self._push(data, meta)
        return seconds

    def _adapt(self, seconds: float) -> None:
        """Pixels cost about linearly: aim the next frame at the target time;
        where a quarter of the resolution is still too slow, drag on the
        volume's coarse level (and back once it is fast enough), where the
        area has one (not while the ranks render: the quarter then)."""
        want = self.target_ms / 1000.0
        if seconds <= 0:
            return
        ratio = (want / seconds) ** 0.5
        scale = self.scale * float(np.clip(ratio, 0.5, 1.5))
        if scale < MIN_SCALE and not self.coarse and \
                getattr(self._area, "coarse_available", True):
            self.coarse, scale = True, 2 * MIN_SCALE
        elif scale > 1.0 and self.coarse:
            self.coarse, scale = False, 0.5
        self.scale = float(np.clip(scale, MIN_SCALE, 1.0))

    async def _run(self) -> None:
        while not self._closing:
            await self._pending.wait()
            self._pending.clear()
            try:
                t0 = time.perf_counter()
                self._adapt(await self._frame(self.scale, False, self.coarse))
                # No faster than the target rate: the CPU left is the
                # simulation's (flow page) or the next event's.
                await asyncio.sleep(max(0.0, self.target_ms / 1000 - (time.perf_counter() - t0)))
                # The still frame, unless something changes first.
                try:
                    await asyncio.wait_for(self._pending.wait(), self.still_delay)
                    continue
                except asyncio.TimeoutError:
                    pass
                await self._frame(1.0, lossless=True)
            except asyncio.CancelledError:
                raise
            except Exception as e:  # a bad frame must not end the stream
                self._area.report_error(e)
