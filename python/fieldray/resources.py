"""What a request will cost, known before it starts: memory against what the
machine has available, so that an absurd size is refused in one line that
names the option (instead of a swap storm, an OOM kill or a ``MemoryError``
traceback minutes later)."""

from __future__ import annotations

import os


class ResourceError(ValueError):
    """A request that cannot fit this machine (a ``ValueError``: the fix is
    a smaller argument)."""


def available_memory() -> int | None:
    """Bytes the system can give without swapping (Linux ``MemAvailable``;
    elsewhere psutil if installed, else the physical memory), or ``None``
    when unknown. ``FIELDRAY_MEMORY_LIMIT`` (bytes, or with a K/M/G suffix)
    overrides it, e.g. for a job's share of a node."""
    env = os.environ.get("FIELDRAY_MEMORY_LIMIT")
    if env:
        return parse_bytes(env, "FIELDRAY_MEMORY_LIMIT")
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def parse_bytes(spec: str, name: str) -> int:
    """``'2GiB'``, ``'512M'``, ``'1e9'`` → bytes."""
    s = str(spec).strip().upper().removesuffix("B").removesuffix("I")
    scale = 1
    for suffix, f in (("K", 1 << 10), ("M", 1 << 20), ("G", 1 << 30), ("T", 1 << 40)):
        if s.endswith(suffix):
            s, scale = s[:-1], f
            break
    try:
        v = float(s) * scale
    except ValueError:
        raise ValueError(f"{name}: expected a size such as 2GiB or 512M, got {spec!r}") from None
    if not v > 0:
        raise ValueError(f"{name}: expected a positive size, got {spec!r}")
    return int(v)


def format_bytes(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_memory(nbytes: float, option: str, what: str) -> None:
    """Refuse work needing about ``nbytes`` when that exceeds the available
    memory: ``ResourceError`` naming ``option`` and the estimate."""
    avail = available_memory()
    if avail is not None and nbytes > avail:
        raise ResourceError(f"{option}: {what} needs about {format_bytes(nbytes)}, more than "
                            f"the {format_bytes(avail)} of memory available; ask for less")
