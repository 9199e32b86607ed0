"""The view frustum of an image region (thesis ch. 6.4.1–6.4.2): pixel rays
exactly as the core casts them, the region's bounding planes for deciding
which bricks a render unit loads, a cone around it for proximity caching, and
the length of rays inside boxes for the pixel cost (ch. 6.4.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera

#: Pixel rays times boxes per chunk of :func:`ray_box_lengths` (bounds its
#: scratch memory to a few tens of MiB).
_CHUNK = 1 << 19


def _check_camera(camera) -> None:
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected a fieldray.Camera, got {type(camera).__name__}")


def _check_size(width, height) -> tuple[int, int]:
    w, h = int(width), int(height)
    if w != width or h != height or w < 1 or h < 1:
        raise ValueError(f"width, height: expected positive integers, got {width!r}, {height!r}")
    return w, h


def _check_region(region, width, height) -> tuple[int, int, int, int]:
    try:
        x0, y0, x1, y1 = (int(v) for v in region)
    except (TypeError, ValueError):
        raise TypeError(f"region: expected (x0, y0, x1, y1), got {region!r}") from None
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(f"region: expected 0 <= x0 < x1 <= {width} and 0 <= y0 < y1 <= "
                         f"{height}, got {region!r}")
    return x0, y0, x1, y1


def _basis(camera):
    """The core's ``Camera::new`` in float32: eye, forward, right, up and half
    the image plane's height (at unit distance, or in world units)."""
    f32 = np.float32
    eye = np.asarray(camera.eye, f32)
    up_in = np.asarray(camera.up, f32)

    def normalized(v):
        n = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        return v * (f32(1.0) / n) if n > 0 else v

    forward = normalized(np.asarray(camera.target, f32) - eye)
    right = normalized(np.cross(forward, up_in).astype(f32))
    up = np.cross(right, forward).astype(f32)
    if camera.orthographic:
        half = f32(0.5) * f32(camera.ortho_height)
    else:
        # f32::to_radians multiplies by PI / 180 rounded to f32.
        rad = f32(camera.fov) * f32(math.pi / 180.0)
        half = f32(math.tan(f32(0.5) * rad))
    return eye, forward, right, up, half


def camera_rays(camera: Camera, px, py, width: int, height: int):
    """The rays of the core's ``Camera::ray`` through pixel ``(px, py)``
    (column, row from the top; arrays that broadcast, fractional allowed)
    of a ``width × height`` image: through the point ``(px + 0.5, py + 0.5)``,
    so integer ``px, py`` give the pixel centres the renderer samples.
    Returns ``(origins, dirs)``, float64 arrays ``(N, 3)`` (unit directions),
    computed in float32 in the core's order of operations."""
    _check_camera(camera)
    w, h = _check_size(width, height)
    f32 = np.float32
    px, py = (a.ravel() for a in np.broadcast_arrays(np.asarray(px, f32), np.asarray(py, f32)))
    eye, forward, right, up, half = _basis(camera)
    aspect = f32(w) / f32(h)
    sx = (f32(2.0) * (px + f32(0.5)) / f32(w) - f32(1.0))[:, None]
    sy = (f32(1.0) - f32(2.0) * (py + f32(0.5)) / f32(h))[:, None]
    if camera.orthographic:
        origins = eye + right * (sx * half * aspect) + up * (sy * half)
        dirs = np.broadcast_to(forward, origins.shape)
    else:
        d = forward + right * (sx * half * aspect) + up * (sy * half)
        n = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        dirs = d * (f32(1.0) / n)[:, None]
        origins = np.broadcast_to(eye, dirs.shape)
    return origins.astype(np.float64), dirs.astype(np.float64)


def _corner_rays(camera, region, width, height, margin):
    """float64 rays (origins, unnormalized dirs) through the outermost pixel
    centres of ``region``, pushed outward by ``margin`` of the image size;
    in the order top-left, top-right, bottom-right, bottom-left."""
    w, h = _check_size(width, height)
    x0, y0, x1, y1 = _check_region(region, w, h)
    m = margin * max(w, h)
    xs = np.array([x0 + 0.5 - m, x1 - 0.5 + m, x1 - 0.5 + m, x0 + 0.5 - m])
    ys = np.array([y0 + 0.5 - m, y0 + 0.5 - m, y1 - 0.5 + m, y1 - 0.5 + m])
    eye, forward, right, up, half = (np.asarray(v, np.float64) for v in _basis(camera))
    sx = (2.0 * xs / w - 1.0)[:, None] * (half * w / h)
    sy = (1.0 - 2.0 * ys / h)[:, None] * half
    if camera.orthographic:
        return eye + right * sx + up * sy, np.broadcast_to(forward, (4, 3))
    return np.broadcast_to(eye, (4, 3)), forward + right * sx + up * sy


def region_planes(camera: Camera, region, width: int, height: int, *, margin: float = 1e-4):
    """The inward half-spaces ``normals · x >= offsets`` bounding every ray of
    ``region = (x0, y0, x1, y1)`` (pixels ``[x0, x1) × [y0, y1)`` of a
    ``width × height`` image): the four side planes through the rays of its
    outermost pixel centres, widened by ``margin`` of the image size (in
    pixels) and a float32 slack so that the set is conservative, and a near
    plane at the eye (rays start there and run forward, for both
    projections). Returns ``(normals (5, 3), offsets (5,))``, unit normals."""
    _check_camera(camera)
    origins, dirs = _corner_rays(camera, region, width, height, margin)
    eye = np.asarray(camera.eye, np.float64)
    forward = np.asarray(_basis(camera)[1], np.float64)
    inner = origins.mean(axis=0) + dirs.mean(axis=0)  # a point on the central ray
    normals = []
    for a in range(4):
        b = (a + 1) % 4
        if camera.orthographic:
            n = np.cross(origins[b] - origins[a], forward)
        else:
            n = np.cross(dirs[a], dirs[b])
        n /= np.linalg.norm(n)
        normals.append(n if np.dot(n, inner - origins[a]) >= 0 else -n)
    normals.append(forward)
    normals = np.array(normals)
    offsets = np.einsum("ij,ij->i", normals, np.vstack([origins, eye[None]]))
    # The core rounds the eye and the image plane to float32: a few ulps of slack.
    scale = np.linalg.norm(eye) + (camera.ortho_height if camera.orthographic else 0.0)
    return normals, offsets - 1e-6 * scale


def swept(lo, hi, direction, length: float) -> np.ndarray:
    """The corners ``(..., 16, 3)`` of boxes ``[lo, hi]`` (arrays ``(..., 3)``)
    extruded by ``length`` world units along ``direction`` (e.g. toward a
    light, for the bricks a shadow ray crosses): their convex hull is the
    swept box. Pass them to :func:`boxes_in_frustum` as ``corners=``."""
    lo, hi = _boxes(lo, hi)
    d = np.asarray(direction, np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d):
        raise ValueError(f"direction: expected a non-zero finite 3-vector, got {direction!r}")
    length = float(length)
    if not (math.isfinite(length) and length >= 0):
        raise ValueError(f"length: expected a finite number >= 0, got {length!r}")
    bits = (np.arange(8)[:, None] >> np.arange(3)) & 1  # the 8 corners of a box
    c = np.where(bits.astype(bool), hi[..., None, :], lo[..., None, :])
    return np.concatenate([c, c + d / np.linalg.norm(d) * length], axis=-2)


def _boxes(lo, hi):
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if lo.shape != hi.shape or lo.shape[-1:] != (3,):
        raise ValueError(f"lo, hi: expected two arrays (..., 3) of the same shape, got "
                         f"{lo.shape} and {hi.shape}")
    if np.any(lo > hi):
        raise ValueError("lo, hi: expected lo <= hi in every axis")
    return lo, hi


def boxes_in_frustum(planes, lo=None, hi=None, *, corners=None) -> np.ndarray:
    """Which boxes may meet the frustum ``planes = (normals, offsets)``: a
    bool per box, False only if the box lies entirely outside one plane
    (conservative: a box near an edge of the frustum may be kept). Boxes are
    given as ``lo, hi`` arrays ``(..., 3)``, or as convex hulls by their
    ``corners`` ``(..., K, 3)`` (e.g. from :func:`swept`)."""
    normals, offsets = (np.asarray(p, np.float64) for p in planes)
    if normals.ndim != 2 or normals.shape[1] != 3 or offsets.shape != normals.shape[:1]:
        raise ValueError(f"planes: expected (normals (P, 3), offsets (P,)), got shapes "
                         f"{normals.shape} and {offsets.shape}")
    if (corners is None) == (lo is None and hi is None):
        raise TypeError("boxes_in_frustum: expected either lo and hi or corners")
    if corners is None:
        lo, hi = _boxes(lo, hi)
        # The corner farthest along each normal decides (its "p-vertex").
        p = np.where(normals > 0, hi[..., None, :], lo[..., None, :])
        reach = np.einsum("...pk,pk->...p", p, normals)
    else:
        c = np.asarray(corners, np.float64)
        if c.ndim < 2 or c.shape[-1] != 3:
            raise ValueError(f"corners: expected an array (..., K, 3), got shape {c.shape}")
        reach = (c @ normals.T).max(axis=-2)
    return np.all(reach >= offsets, axis=-1)


@dataclass(frozen=True)
class Cone:
    """A region's frustum approximated by a cone (perspective: ``apex`` at
    the eye, unit ``axis``, ``half_angle`` in radians) or, for orthographic
    cameras, a half-infinite cylinder (``apex`` on the eye plane, ``axis``,
    ``radius`` in world units)."""

    apex: np.ndarray
    axis: np.ndarray
    half_angle: float = 0.0
    radius: float = 0.0
    orthographic: bool = False


def cone(camera: Camera, region, width: int, height: int) -> Cone:
    """The cone (cylinder for orthographic cameras) around the rays through
    the outermost pixel centres of ``region``: it contains the region's
    frustum (ch. 6.4.2, proximity caching)."""
    _check_camera(camera)
    origins, dirs = _corner_rays(camera, region, width, height, 1e-4)
    if camera.orthographic:
        apex = origins.mean(axis=0)
        axis = dirs[0] / np.linalg.norm(dirs[0])
        radius = float(np.linalg.norm(origins - apex, axis=1).max())
        return Cone(apex, axis, radius=radius, orthographic=True)
    u = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    axis = u.mean(axis=0)
    axis /= np.linalg.norm(axis)
    angle = float(np.arccos(np.clip(u @ axis, -1.0, 1.0)).max())
    return Cone(origins[0].copy(), axis, half_angle=angle)


def cone_distance(c: Cone, points) -> np.ndarray:
    """Signed distance (world units) from ``points`` ``(..., 3)`` to the
    surface of ``c``: ``<= 0`` inside, the Euclidean distance outside."""
    p = np.asarray(points, np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points: expected an array (..., 3), got shape {p.shape}")
    v = p - c.apex
    h = v @ c.axis  # along the axis
    q = np.linalg.norm(v - h[..., None] * c.axis, axis=-1)  # from the axis
    if c.orthographic:
        radial = q - c.radius
        # The cylinder is closed by its disc on the eye plane.
        inside = np.where(radial <= 0, -np.minimum(-radial, h), radial)
        return np.where(h >= 0, inside, np.hypot(np.maximum(radial, 0.0), h))
    s, co = math.sin(c.half_angle), math.cos(c.half_angle)
    # Distance to the cone's side line in the (h, q) half-plane; the apex is
    # nearest where the foot of that distance would fall behind it.
    side = q * co - h * s
    return np.where(h * co + q * s >= 0, side, np.linalg.norm(v, axis=-1))


def ray_box_lengths(origins, dirs, lo, hi) -> np.ndarray:
    """The length (world units) of each ray ``origins + t · dirs, t >= 0``
    inside each box ``[lo, hi]``: an array ``(nrays, nboxes)``, 0 where a ray
    misses. Rays ``(nrays, 3)``, boxes ``(nboxes, 3)``; computed in chunks
    of rays to bound the scratch memory."""
    o, d = np.asarray(origins, np.float64), np.asarray(dirs, np.float64)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"origins, dirs: expected two arrays (N, 3), got {o.shape} and "
                         f"{d.shape}")
    lo, hi = _boxes(lo, hi)
    if lo.ndim != 2:
        raise ValueError(f"lo, hi: expected arrays (nboxes, 3), got shape {lo.shape}")
    out = np.zeros((len(o), len(lo)))
    speed = np.linalg.norm(d, axis=1)
    step = max(1, _CHUNK // max(len(lo), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
    for s in range(0, len(o), step):
        sl = slice(s, s + step)
        t0 = np.zeros((len(o[sl]), len(lo)))
        t1 = np.full_like(t0, np.inf)
        ta, tb = np.empty_like(t0), np.empty_like(t0)
        for a in range(3):
            oa, ia = o[sl, a, None], inv[sl, a, None]
            with np.errstate(invalid="ignore"):
                np.multiply(lo[:, a] - oa, ia, out=ta)
                np.multiply(hi[:, a] - oa, ia, out=tb)
            flat = d[sl, a] == 0
            if flat.any():
                # A ray parallel to the slab is inside it everywhere or nowhere
                # (nowhere: an exit at t = -1, before every ray starts).
                inside = (lo[:, a] <= oa[flat]) & (oa[flat] <= hi[:, a])
                ta[flat] = np.where(inside, -np.inf, -1.0)
                tb[flat] = np.where(inside, np.inf, -1.0)
            np.maximum(t0, np.minimum(ta, tb), out=t0)
            np.minimum(t1, np.maximum(ta, tb), out=t1)
        np.subtract(t1, t0, out=t1)
        out[sl] = np.maximum(t1, 0.0) * speed[sl, None]
    return out
