"""Progress of long work on stderr: a tqdm bar on a terminal, and plain
lines every few seconds (with the rate and the time left) when stderr is a
file or a pipe, where a bar would print nothing (tqdm's ``disable=None``) or
fill a log with carriage returns. Set ``FIELDRAY_PROGRESS_EVERY`` (seconds,
default 5) to change how often the lines come."""

from __future__ import annotations

import os
import sys
import time


def duration(s: float) -> str:
    s = max(float(s), 0.0)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


class _Lines:
    """The non-terminal form: the tqdm calls fieldray uses, written as
    ``desc: 12/100 it (12%), 3.0 s, 4.0 it/s, about 22 s left``."""

    def __init__(self, total=None, desc: str = "", unit: str = "it", stream=None, **_):
        self.total, self.desc, self.unit = total, desc, unit
        self.n = 0
        self.postfix = ""
        self.stream = stream or sys.stderr
        self.every = float(os.environ.get("FIELDRAY_PROGRESS_EVERY", "5"))
        self.t0 = self.last = time.monotonic()
        self.closed = False

    def line(self) -> str:
        dt = time.monotonic() - self.t0
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        parts = [f"{done} {self.unit}"]
        if self.total:
            parts[0] += f" ({100 * self.n / self.total:.0f}%)"
        parts.append(duration(dt))
        if self.n and dt > 0:
            rate = self.n / dt
            parts.append(f"{rate:.3g} {self.unit}/s" if rate >= 1 else
                         f"{1 / rate:.3g} s/{self.unit}")
            if self.total and self.n < self.total:
                parts.append(f"about {duration((self.total - self.n) / rate)} left")
        if self.postfix:
            parts.append(self.postfix)
        return f"{self.desc}: " + ", ".join(parts)

    def _emit(self) -> None:
        try:
            print(self.line(), file=self.stream, flush=True)
        except (BrokenPipeError, ValueError):  # a closed log: progress is optional
            pass
        self.last = time.monotonic()

    def update(self, n: int = 1) -> None:
        self.n += n
        if time.monotonic() - self.last >= self.every:
            self._emit()

    def set_postfix(self, refresh: bool = True, **kw) -> None:
        self.postfix = ", ".join(f"{k} {v}" for k, v in kw.items())

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            # The last line only for work long enough to have had lines.
            if self.n and time.monotonic() - self.t0 >= self.every:
                self._emit()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def bar(quiet: bool = False, **kw):
    """A progress bar for ``total`` units of work: tqdm on a terminal, lines
    every few seconds otherwise, nothing with ``quiet``. Supports ``update``,
    ``set_postfix``, ``close`` and ``with``."""
    from tqdm import tqdm

    if quiet:
        return tqdm(disable=True, **kw)
    if sys.stderr is not None and sys.stderr.isatty():
        return tqdm(**kw)
    return _Lines(**kw)


def note(msg: str, quiet: bool = False) -> None:
    """One line about the work ahead (an estimate, a choice made), on stderr."""
    if not quiet:
        print(msg, file=sys.stderr, flush=True)

