"""The page's transfer-function editor (trame-color-opacity-editor, the
ParaView/Tomviz one) and fieldray's transfer functions, both ways: its
colour nodes ``[value, [r, g, b]]`` and opacity nodes ``[value, y]`` on the
normalized axis, with ``y`` in [0, 1] standing for extinction ``y ×
extinction_max`` (σ_t per volume extent, as in the presets); the editor's
histogram of the volume's values over the same axis."""

from __future__ import annotations

import numpy as np

from ..transfer import TransferFunction


def to_nodes(tf: TransferFunction) -> tuple[list, list, float]:
    """``(color_nodes, opacity_nodes, extinction_max)`` of a normalized
    transfer function."""
    if not tf.normalized:
        raise ValueError("tf: the editor edits normalized transfer functions (presets)")
    p = tf.points
    ext_max = float(p[:, 4].max()) or 1.0
    color = [[float(s), [float(r), float(g), float(b)]] for s, r, g, b, _ in p]
    opacity = [[float(s), float(e) / ext_max] for s, *_, e in p]
    return color, opacity, ext_max


#: Most nodes of either kind the page may send.
MAX_NODES = 4096


def _nodes(nodes, width: int, name: str) -> np.ndarray:
    try:
        if len(nodes) > MAX_NODES:
            raise ValueError(f"{name}: at most {MAX_NODES} nodes, got {len(nodes)}")
    except TypeError:
        raise ValueError(f"{name}: expected a list of nodes") from None
    try:
        rows = [[float(n[0]), *(float(c) for c in (n[1] if width == 3 else [n[1]]))]
                for n in nodes]
        a = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"{name}: expected [[value, {'[r, g, b]' if width == 3 else 'y'}], "
                         f"...]") from None
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] != 1 + width or not np.isfinite(a).all():
        raise ValueError(f"{name}: expected at least one node of finite numbers")
    return a[np.argsort(a[:, 0], kind="stable")]


def from_nodes(color_nodes, opacity_nodes, extinction_max: float, name=None,
               intervals=(), window="robust") -> TransferFunction:
    """The normalized transfer function the editor shows: control points at
    every node of either kind, colour and extinction interpolated linearly
    between their own nodes (as the editor draws them)."""
    c = _nodes(color_nodes, 3, "color_nodes")
    o = _nodes(opacity_nodes, 1, "opacity_nodes")
    ext = float(extinction_max)
    if not (np.isfinite(ext) and ext > 0):
        raise ValueError(f"extinction_max: expected a positive number, got {extinction_max!r}")
    s = np.unique(np.concatenate([c[:, 0], o[:, 0], [0.0, 1.0]]))
    s = s[(s >= 0) & (s <= 1)]
    rgb = np.stack([np.interp(s, c[:, 0], np.clip(c[:, k], 0, None)) for k in (1, 2, 3)], -1)
    sigma = np.interp(s, o[:, 0], np.clip(o[:, 1], 0, 1)) * ext
    pts = np.column_stack([s, rgb, sigma])
    return TransferFunction(pts, normalized=True, name=name, intervals=intervals, window=window)


def histogram(volume, window, bins: int = 128, log: bool = False) -> list:
    """The editor's histogram nodes ``[[x, count], ...]`` of the values over
    the normalized axis of ``window`` (lo, hi), counts or log(1 + counts),
    scaled to [0, 1]."""
    lo, hi = window
    from . import lazy

    # An even subsample of a large volume (block by block from a lazy bricked one).
    a = lazy.subsample(volume, 4_000_000)
    counts, edges = np.histogram(a, bins=bins, range=(lo, hi if hi > lo else lo + 1))
    y = np.log1p(counts) if log else counts.astype(np.float64)
    y = y / max(float(y.max()), 1e-30)
    x = (edges[:-1] + edges[1:]) / 2
    x = (x - lo) / ((hi - lo) or 1.0)
    return [[float(a), float(b)] for a, b in zip(x, y, strict=True)]
