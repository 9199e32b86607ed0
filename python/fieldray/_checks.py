"""Argument checks shared by the public API: each names the argument and the
expected form, so users see what to fix."""

from __future__ import annotations

import math

import numpy as np


def vec3(value, name: str, positive: bool = False) -> tuple[float, float, float]:
    """Three finite floats (strictly positive if ``positive``)."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected three numbers, got {value!r}") from None
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.size != 3:
        raise ValueError(f"{name}: expected three numbers (x, y, z), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite numbers, got {value!r}")
    if positive and not np.all(arr > 0):
        raise ValueError(f"{name}: expected positive numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def number(value, name: str, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> float:
    """A finite float within ``[lo, hi]`` (open ends with ``lo_open`` / ``hi_open``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        op = ">" if lo_open else ">="
        raise ValueError(f"{name}: expected a number {op} {lo}, got {v}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        op = "<" if hi_open else "<="
        raise ValueError(f"{name}: expected a number {op} {hi}, got {v}")
    return v


def count(value, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """A whole number within ``[lo, hi]`` (``1e5`` from a scene file is
    one; ``1.5`` and ``True`` are not)."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected a whole number, got {value!r}")
    v = number(value, name)
    if not v.is_integer():
        raise ValueError(f"{name}: expected a whole number, got {value!r}")
    n = int(v)
    if (lo is not None and n < lo) or (hi is not None and n > hi):
        want = " and ".join(f"{op} {b}" for op, b in ((">=", lo), ("<=", hi)) if b is not None)
        raise ValueError(f"{name}: expected a whole number {want}, got {n}")
    return n


def size2(value, name: str = "size") -> tuple[int, int]:
    """``(width, height)`` from a pair, an int (square) or ``'WxH'``."""
    if isinstance(value, str):
        parts = value.lower().split("x")
        if len(parts) == 1:
            parts = parts * 2
        try:
            value = tuple(int(p) for p in parts)
        except ValueError:
            raise ValueError(f"{name}: expected 'WIDTHxHEIGHT', got {value!r}") from None
    elif isinstance(value, (int, np.integer)):
        value = (int(value), int(value))
    try:
        w, h = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected (width, height), got {value!r}") from None
    if not (1 <= w <= 32768 and 1 <= h <= 32768):
        raise ValueError(f"{name}: expected width and height in 1..32768, got {w}x{h}")
    return w, h
