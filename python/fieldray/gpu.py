"""The GPU backend (wgpu: Vulkan, Metal, DX12): which adapters exist, and
how ``device=`` is resolved.

``device="cpu"`` (the default) runs on the CPU; ``"gpu"`` on the GPU, and
raises :class:`GpuError` (a ``RuntimeError``) when there is no adapter, the
device fails or the work does not fit its memory, and a ``ValueError``
naming the argument for work the GPU backend does not do (``domain=``,
``own=``, more than 8 lights, a float64 or ``ssor`` solve, floating
regions); ``"auto"`` uses the GPU where one exists and the work runs there,
else the CPU, saying so in one line (a ``RuntimeWarning``).
``FIELDRAY_GPU=NAME`` picks an adapter by a part of its name.
"""

from __future__ import annotations

import os
import sys
import warnings

from . import _native

GpuError = _native.GpuError

DEVICES = ("cpu", "gpu", "auto")
#: The most directional lights a GPU frame shades with.
MAX_LIGHTS = 8

# device="auto" asks for the device once per process (and FIELDRAY_GPU
# value): a machine without one is not probed again on every frame.
_probed: dict = {}

__all__ = ["DEVICES", "GpuError", "adapters", "device", "resolve", "run"]


def adapters() -> list[dict]:
    """The adapters wgpu finds: dicts with ``name``, ``backend``,
    ``device_type`` (``discrete``, ``integrated``, ``virtual``, ``cpu``),
    ``software`` (a software rasterizer such as lavapipe: correct, slow) and
    ``driver``. Empty where there is none (or fieldray was built without
    its GPU backend)."""
    return list(_native.gpu_adapters())


def device() -> dict:
    """The adapter GPU work runs on (opening it); :class:`GpuError` if none."""
    return dict(_native.gpu_device())


def _check(device: str) -> str:
    if not isinstance(device, str) or device not in DEVICES:
        raise ValueError(f"device: expected one of {', '.join(map(repr, DEVICES))}, "
                         f"got {device!r}")
    return device


def notice(message: str) -> None:
    """The one-line notice of a fallback to the CPU, shown at the caller's
    line (the first frame outside fieldray), however deep the call."""
    level, frame = 2, sys._getframe(1)
    while frame is not None and frame.f_globals.get("__name__", "").startswith("fieldray"):
        level, frame = level + 1, frame.f_back
    warnings.warn(message, RuntimeWarning, stacklevel=level)


def resolve(device: str, supported: bool = True, what: str = "this work") -> str:
    """``"cpu"`` or ``"gpu"`` for ``device``: ``"auto"`` becomes ``"gpu"``
    when an adapter opens and ``supported`` (the GPU can do ``what``), else
    ``"cpu"`` with a notice."""
    device = _check(device)
    if device != "auto":
        return device
    if not supported:
        notice(f"device='auto': {what} runs on the CPU (the GPU backend does not do it)")
        return "cpu"
    key = os.environ.get("FIELDRAY_GPU", "")
    if key not in _probed:
        try:
            _native.gpu_device()
            _probed[key] = None
        except GpuError as e:
            _probed[key] = str(e)
    if _probed[key] is not None:
        notice(f"device='auto': no GPU ({_probed[key]}); running on the CPU")
        return "cpu"
    return "gpu"


def run(device: str, auto: bool, what: str, work):
    """``(work(device), device)``; where ``auto`` chose the GPU and it fails
    (:class:`GpuError`), ``(work("cpu"), "cpu")`` after a notice that
    ``what`` (e.g. "rendering") goes on on the CPU."""
    try:
        return work(device), device
    except GpuError as e:
        if not (auto and device == "gpu"):
            raise
        notice(f"device='auto': the GPU failed ({e}); {what} on the CPU")
        return work("cpu"), "cpu"
