"""Shadows with hybrid partitioning (thesis Section 6.5.2, Figs. 6.7 and 6.8).

The shadow model's light reaches a sample along a path toward the light,
which leaves any region of the camera's image: a camera-space split would
need the whole volume on every rank. Hybrid partitioning splits the
*light's* image space instead (sort-first from the light, so each rank's
light paths stay inside its piece of the volume) and composites the
ranks' partial images like sort-last from the camera:

1. the light's image (an orthographic view along a directional light, a
   perspective view from a point light outside the volume) is split into
   one region per rank by the two-level partition of its pixel cost (ray
   lengths through visible bricks, ch. 6.4.3), computed from the brick
   grid on every rank alike; it depends on the light and the transfer
   function, not on the camera, so a turning camera reloads nothing;
2. a region's piece of the volume is convex, bounded by the planes of its
   rows' and columns' edges; neighbours bound themselves by the two exact
   opposites of one plane (``own=``), so every sample of every view ray is
   exactly one rank's: shared bricks are clipped at the frustum planes
   (Fig. 6.7a);
3. each rank loads, within its budget, the bricks that meet its piece
   grown by the reach of its look-ups (the transmittance cache's cell, an
   extinction sample's cell, a gradient), and builds the transmittance
   cache over that window on the whole volume's cache lattice with light
   entering at the whole volume's faces: a light path to a point of the
   piece runs at constant light-image coordinates and stays in it, so the
   cache equals the whole volume's where the piece reads it;
4. each rank renders the screen rectangle of its window, taking the
   lattice segments whose front sample lies in its piece, with early ray
   termination off: a partial image of premultiplied RGBA;
5. direct-send compositing: strip ``j`` of the image goes to rank ``j``,
   which composites the pieces of each pixel in the order its ray enters
   them (a ray meets a convex piece once, so the order has no cycles,
   Fig. 6.7b); rank 0 gathers the strips and puts the background behind.

The composite equals the one-rank image rendered with early termination off
to float rounding. A single light is split this way; several lights, a
point light inside the volume (its light image would wrap around it) and
the ambient model (its samples read the transmittance along the whole view
ray) are rendered by :class:`.render.SortFirst` with every visible brick on
every rank.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..render import DEFAULT_LIGHT, DirectionalLight, PointLight, Renderer
from . import frustum as _frustum
from . import partition as _partition
from . import window as _win
from .compositing import direct_send, final_image, over, screen_rect

#: Light-image pixels along its longer side (the partition's resolution).
LIGHT_PIXELS = 64


@dataclass(frozen=True)
class LightView:
    """The light's image: ``width × height`` pixels over the volume's
    projection along a directional light (``point`` None) or from a point
    light at ``point``; light-image coordinates ``(u, v)`` per pixel edge
    are ``u0 + x · du`` and ``v0 - y · dv`` (rows from the top)."""

    point: np.ndarray | None
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    u0: float
    v0: float
    du: float
    dv: float
    width: int
    height: int

    def _uv(self, p):
        p = np.asarray(p, np.float64)
        if self.point is None:
            return p @ self.right, p @ self.up
        d = p - self.point
        depth = d @ self.forward
        return (d @ self.right) / depth, (d @ self.up) / depth

    def _plane(self, axis: np.ndarray, c: float):
        """``(m, offset)`` (float64) of the plane where the coordinate along
        ``axis`` equals ``c``: ``m · p < offset`` on its lower side."""
        if self.point is None:
            return axis, c
        m = axis - c * self.forward
        return m, float(m @ self.point)

    def column(self, x: int):
        """Column edge ``x``: ``m · p < offset`` left of it (float32 numbers,
        the same for both neighbours)."""
        m, c = self._plane(self.right, self.u0 + x * self.du)
        return np.asarray(m, np.float32), np.float32(c)

    def row(self, y: int):
        """Row edge ``y``: ``m · p < offset`` above it."""
        m, c = self._plane(self.up, self.v0 - y * self.dv)
        return -np.asarray(m, np.float32), -np.float32(c)

    def rays(self):
        """float64 ``(origins, dirs)`` through every pixel centre, row-major."""
        ys, xs = np.mgrid[0:self.height, 0:self.width]
        u = self.u0 + (xs.ravel() + 0.5) * self.du
        v = self.v0 - (ys.ravel() + 0.5) * self.dv
        if self.point is None:
            origins = np.outer(u, self.right) + np.outer(v, self.up)
            return origins, np.broadcast_to(self.forward, origins.shape)
        d = self.forward + np.outer(u, self.right) + np.outer(v, self.up)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.point, d.shape), d


def single_light(options: dict):
    """The one light of a shadow frame's ``options`` (the default light
    when none is given), or ``None`` when there are several."""
    lights = options.get("lights") or [DEFAULT_LIGHT]
    if isinstance(lights, (DirectionalLight, PointLight)):
        lights = [lights]
    lights = list(lights)
    return lights[0] if len(lights) == 1 else None


def light_view(light, lo, hi, pixels: int = LIGHT_PIXELS) -> LightView | None:
    """The light's image over the world box ``lo .. hi`` (``x, y, z``), or
    ``None`` for a point light inside the box (or on its faces)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    centre = (lo + hi) / 2
    if isinstance(light, PointLight):
        point = np.asarray(light.position, np.float64)
        forward = centre - point
    else:
        point = None
        forward = np.asarray(light.direction, np.float64)
    if not np.linalg.norm(forward) > 0:
        return None
    forward = forward / np.linalg.norm(forward)
    helper = np.eye(3)[int(np.argmin(np.abs(forward)))]
    right = np.cross(forward, helper)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    view = LightView(point, forward, right, up, 0.0, 0.0, 1.0, 1.0, 1, 1)
    if point is not None:
        depth = (corners - point) @ forward
        if depth.min() <= 1e-6 * (np.abs(corners).max() + np.linalg.norm(point) + 1.0):
            return None
    u, v = view._uv(corners)
    pad = 1e-3 * max(u.max() - u.min(), v.max() - v.min())
    u0, u1, v0, v1 = u.min() - pad, u.max() + pad, v.min() - pad, v.max() + pad
    side = max(u1 - u0, v1 - v0)
    w = max(4, round(pixels * (u1 - u0) / side))
    h = max(4, round(pixels * (v1 - v0) / side))
    return LightView(point, forward, right, up, u0, v1, (u1 - u0) / w, (v1 - v0) / h, w, h)


def light_regions(view: LightView, lo, hi, weight, n: int):
    """The cost-based two-level split of the light's image into ``n``
    regions (light pixels): ray lengths through the bricks ``lo, hi``
    weighted by ``weight`` (1 visible, 0 culled)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    edges, cells = _partition._cell_grid(lo.reshape(-1, 3), hi.reshape(-1, 3),
                                         np.asarray(weight, np.float64).ravel())
    if cells.size and cells.any():
        origins, dirs = view.rays()
        cost = _partition._weighted_lengths(origins, dirs, edges, cells)
    else:
        cost = np.zeros(view.width * view.height)
    return _partition.split(cost.reshape(view.height, view.width), n)


def piece(view: LightView, region) -> list:
    """The half-spaces ``((nx, ny, nz), offset, closed)`` of the piece of
    space whose light-image coordinates fall in ``region = (x0, y0, x1,
    y1)``: the image's outer edges bound nothing, so the pieces of a
    partition tile all of space in front of the light."""
    x0, y0, x1, y1 = region
    out = []

    def add(m, c, below: bool):
        if below:
            out.append((tuple(float(v) for v in m), float(c), False))
        else:  # the exact opposite half-space, closed
            out.append((tuple(float(v) for v in -m), float(-c), True))

    if x0 > 0:
        add(*view.column(x0), below=False)
    if x1 < view.width:
        add(*view.column(x1), below=True)
    if y0 > 0:
        add(*view.row(y0), below=False)
    if y1 < view.height:
        add(*view.row(y1), below=True)
    return out


def inward(halfspaces, margin: float):
    """``(normals, offsets)`` for :func:`.frustum.boxes_in_frustum`: the
    piece grown by ``margin`` world units (unit normals, float64)."""
    if not halfspaces:
        return np.zeros((0, 3)), np.zeros(0)
    m = np.array([h[0] for h in halfspaces], np.float64)
    c = np.array([h[1] for h in halfspaces], np.float64)
    norm = np.linalg.norm(m, axis=1)
    return -m / norm[:, None], -c / norm - margin


def entry_order_keys(halfspaces_per_rank, origins, dirs, box_lo, box_hi) -> np.ndarray:
    """Per rank and ray, a depth at which the ray lies inside the rank's
    piece (the middle of its stretch there, clipped to the volume's box):
    sorting by it orders the pieces front to back (they are convex and
    disjoint); ``inf`` where the ray misses the piece. ``(ranks, rays)``."""
    o, d = np.asarray(origins, np.float64), np.asarray(dirs, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (np.asarray(box_lo) - o) * inv
        tb = (np.asarray(box_hi) - o) * inv
    t0 = np.nan_to_num(np.minimum(ta, tb), nan=-np.inf).max(axis=1)
    t1 = np.nan_to_num(np.maximum(ta, tb), nan=np.inf).min(axis=1)
    t0 = np.maximum(t0, 0.0)
    keys = np.full((len(halfspaces_per_rank), len(o)), np.inf)
    for r, hs in enumerate(halfspaces_per_rank):
        a, b = t0.copy(), t1.copy()
        for n, c, _closed in hs:
            n = np.asarray(n, np.float64)
            num = c - o @ n
            den = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            a = np.where(den < 0, np.maximum(a, t), a)
            b = np.where(den > 0, np.minimum(b, t), b)
            b = np.where((den == 0) & (num < 0), -np.inf, b)
        keys[r] = np.where(a < b, 0.5 * (a + b), np.inf)
    return keys


def composite_by_entry(parts, rect, halfspaces_per_rank, camera, width, height,
                       box_lo, box_hi) -> np.ndarray:
    """The pixels of ``rect`` composited front to back from ``parts``
    (``{rank: (part_rect, pixels)}``), in each pixel's order of entry into
    the ranks' pieces."""
    x0, y0, x1, y1 = rect
    h, w = max(y1 - y0, 0), max(x1 - x0, 0)
    if h == 0 or w == 0 or not parts:
        return np.zeros((h, w, 4), np.float32)
    ranks = sorted(parts)
    if len(ranks) == 1:  # nothing to order
        (px0, py0, px1, py1), pixels = parts[ranks[0]]
        out = np.zeros((h, w, 4), np.float32)
        out[py0 - y0:py1 - y0, px0 - x0:px1 - x0] = pixels
        return out
    stack = np.zeros((len(ranks), h, w, 4), np.float32)
    for i, r in enumerate(ranks):
        (px0, py0, px1, py1), pixels = parts[r]
        stack[i, py0 - y0:py1 - y0, px0 - x0:px1 - x0] = pixels
    py, px = np.mgrid[y0:y1, x0:x1]
    origins, dirs = _frustum.camera_rays(camera, px, py, width, height)
    keys = entry_order_keys([halfspaces_per_rank[r] for r in ranks], origins, dirs,
                            box_lo, box_hi)
    order = np.argsort(keys, axis=0, kind="stable")  # (ranks, pixels)
    flat = stack.reshape(len(ranks), h * w, 4)
    acc = np.zeros((h * w, 4), np.float32)
    for i in range(len(ranks)):
        layer = np.take_along_axis(flat, order[i][None, :, None], axis=0)[0]
        acc = over(acc, layer).astype(np.float32)
    return acc.reshape(h, w, 4)


class HybridShadows:
    """The hybrid-partitioned shadow frames of one :class:`.render.SortFirst`
    (it holds the store, the cache, the transfer function and the options)."""

    def __init__(self, owner):
        self.sf = owner
        self._key = None
        self._renderer = None
        self._window_bytes = 0

    @staticmethod
    def supported(options: dict, lo, hi) -> str | None:
        """Why a frame cannot be split this way (``None``: it can)."""
        light = single_light(options)
        if light is None:
            return "several lights (the light's image is split for one light)"
        if light_view(light, lo, hi) is None:
            return "a point light inside the volume (its light image would wrap around it)"
        return None

    def _margin(self, options: dict) -> float:
        """How far a piece's look-ups reach outside it (world units): a cell
        of the transmittance cache and then an extinction sample's cell
        along the light paths from its corners (a gradient's stencil at the
        corners of a sample's cell reaches less), and a quarter voxel to
        spare."""
        s = self.sf.store
        scale = float(options.get("cache_scale", 0.5))
        nz, ny, nx = s.shape
        whole = [max(2, min(n, round(n * scale))) for n in (nx, ny, nz)]
        ext = [(n - 1) * sp for n, sp in zip((nx, ny, nz), s.spacing, strict=True)]
        cell = math.sqrt(sum((e / (m - 1)) ** 2 for e, m in zip(ext, whole, strict=True)))
        voxel = math.sqrt(sum(sp * sp for sp in s.spacing))
        return cell + 1.25 * voxel

    def _layout(self, options: dict):
        """This light's pieces for every rank and the bricks this rank
        needs (cached while the light, the transfer function and the cache
        scale stay)."""
        sf = self.sf
        light = single_light(options)
        key = (repr(light), sf.tf.points.tobytes(), options.get("cache_scale", 0.5),
               options.get("shading"))
        if self._key is not None and self._key[0] == key:
            return self._key[1]
        lo_v, hi_v = sf.volume_info.bounds
        view = light_view(light, lo_v, hi_v)
        regions = light_regions(view, sf.lo, sf.hi, sf.visible, sf.size)
        pieces = [piece(view, r) for r in regions]
        planes = inward(pieces[sf.rank], self._margin(options))
        near = _frustum.boxes_in_frustum(planes, sf.lo, sf.hi) if len(planes[0]) else \
            np.ones(sf.visible.shape, bool)
        layout = (view, regions, pieces, near)
        self._key = (key, layout)
        self._renderer = None
        return layout

    def _window(self, need: np.ndarray):
        """The window of ``need``, the bricks near this rank's piece worth
        holding (read; the rest of its box filled); ``None`` if none."""
        sf = self.sf
        s = sf.store
        if not need.any():
            return None, None
        if self._renderer is None:  # (made once per light layout: see _layout)
            v0, v1 = _win.voxel_box(s, need)
            volume = _win.assemble_window(s, sf.cache.get, need, v0, v1, sf._fill_value)
            self._renderer = Renderer(volume, sf.tf, threads=sf.threads)
            self._window_bytes = volume.array.nbytes
            sp = np.asarray(s.spacing, np.float64)
            org = np.asarray(s.origin, np.float64)
            self._box = (org + v0[::-1] * sp, org + v1[::-1] * sp)
        return self._renderer, self._box

    def render(self, camera, width: int, height: int, options: dict):
        """One frame: ``(image on rank 0 or None, per-rank stats, strips)``."""
        sf = self.sf
        comm = sf.comm
        t0 = time.perf_counter()
        frame = {k: v for k, v in options.items() if k != "background"}
        frame.setdefault("early_termination", 1.0)
        error, pixels, rect, local = None, None, (0, 0, 0, 0), {}
        pieces = None
        try:
            view, regions, pieces, near = self._layout(options)
            wanted = near & (sf.visible | sf._unsafe)
            keys = [tuple(int(v) for v in k) for k in np.argwhere(wanted)]
            reads0 = sf.store.reads
            cstats = sf.cache.frame(keys, {k: 0.0 for k in keys}
                                    if sf.cache.policy == "proximity" else None)
            renderer, box = self._window(wanted)
            samples = 0
            if renderer is not None:
                rect = screen_rect(camera, *box, width, height)
            if renderer is not None and rect[0] < rect[2] and rect[1] < rect[3]:
                pixels = renderer.render(camera, (width, height), region=rect,
                                         domain=(sf.store.origin, sf.store.shape),
                                         own=pieces[sf.rank],
                                         background=(0.0, 0.0, 0.0, 0.0), **frame)
                samples = int(renderer.tile_costs["samples"].sum())
            else:
                rect = (0, 0, 0, 0)
            local = dict(samples=samples, seconds=time.perf_counter() - t0,
                         misses=cstats.misses, precached=cstats.precached,
                         resident_bytes=cstats.resident_bytes,
                         window_bytes=self._window_bytes if renderer is not None else 0,
                         needed_bytes=len(keys) * sf.store.nbytes_brick,
                         reads=sf.store.reads - reads0)
        except Exception as e:  # reported by every rank below, then raised
            error = e
        from .render import SortFirstError

        _win.raise_if_any_failed(comm, error, SortFirstError)
        if pixels is None:
            pixels = np.zeros((0, 0, 4), np.float32)
        rects = [tuple(r) for r in comm.allgather(rect)]
        lo_v, hi_v = sf.volume_info.bounds

        def composite(parts, strip):
            return composite_by_entry(parts, strip, pieces, camera, width, height,
                                      np.asarray(lo_v, np.float64),
                                      np.asarray(hi_v, np.float64))

        strips = [(0, (height * j) // sf.size, width, (height * (j + 1)) // sf.size)
                  for j in range(sf.size)]
        piece_px, strip, sent = direct_send(comm, pixels, rects, strips, composite)
        parts = comm.gather((strip, piece_px), root=0)
        local["balance_bytes"] = sent
        image = None
        if sf.rank == 0:
            image = final_image(parts, width, height,
                                background=options.get("background", (0, 0, 0, 0)))
        extra = dict(light_regions=list(regions), light_size=(view.width, view.height),
                     rects=rects)
        return image, local, strips, extra
