"""A slow, independent NumPy ray caster for small volumes: the same optical
model as the core (emission–absorption, left Riemann sums on the lattice
t0 + k·dt, α = 1 − exp(−σ_t Δ)), written from the conventions in DESIGN.md
without sharing any code with it."""

from __future__ import annotations

import numpy as np


def camera_rays(cam, w, h):
    eye = np.asarray(cam.eye, float)
    f = np.asarray(cam.target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, cam.up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    sx = 2 * px / w - 1
    sy = 1 - 2 * py / h
    if cam.orthographic:
        half = cam.ortho_height / 2
        o = eye + (sx * half * w / h)[..., None] * r + (sy * half)[..., None] * u
        d = np.broadcast_to(f, o.shape).copy()
    else:
        t = np.tan(np.radians(cam.fov) / 2)
        d = f + (sx * t * w / h)[..., None] * r + (sy * t)[..., None] * u
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = np.broadcast_to(eye, d.shape).copy()
    return o.reshape(-1, 3), d.reshape(-1, 3)


def box_intersect(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo - o) / d
        tb = (hi - o) / d
    tmin = np.where(d == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), np.minimum(ta, tb))
    tmax = np.where(d == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), np.maximum(ta, tb))
    t0 = np.maximum(tmin.max(axis=1), 0.0)
    t1 = tmax.min(axis=1)
    return t0, t1, t1 > t0


def trilinear(vol, p):
    """Trilinear interpolation of array vol [z, y, x] at voxel coords p (..., 3) = (x, y, z)."""
    a = vol.astype(np.float64)
    nz, ny, nx = a.shape
    x = np.clip(p[..., 0], 0, nx - 1)
    y = np.clip(p[..., 1], 0, ny - 1)
    z = np.clip(p[..., 2], 0, nz - 1)
    i = np.minimum(np.floor(x).astype(int), nx - 2)
    j = np.minimum(np.floor(y).astype(int), ny - 2)
    k = np.minimum(np.floor(z).astype(int), nz - 2)
    fx, fy, fz = x - i, y - j, z - k
    out = 0.0
    for dk in (0, 1):
        for dj in (0, 1):
            for di in (0, 1):
                wgt = (fx if di else 1 - fx) * (fy if dj else 1 - fy) * (fz if dk else 1 - fz)
                out = out + wgt * a[k + dk, j + dj, i + di]
    return out


def tf_eval(points, s):
    p = np.asarray(points, float)
    rgb = np.stack([np.interp(s, p[:, 0], p[:, c]) for c in (1, 2, 3)], axis=-1)
    return rgb, np.interp(s, p[:, 0], p[:, 4])


def segment_integral(points, sf, sb, length, m=64):
    """Pre-integrated colour/opacity of linear segments, by brute force."""
    u = (np.arange(m) + 0.5) / m
    s = sf[..., None] + (sb - sf)[..., None] * u
    rgb, sig = tf_eval(points, s)
    a = 1 - np.exp(-sig * length[..., None] / m)
    trans = np.cumprod(np.concatenate([np.ones_like(a[..., :1]), 1 - a[..., :-1]], -1), -1)
    c = (trans[..., None] * a[..., None] * rgb).sum(-2)
    return c, 1 - np.prod(1 - a, -1)


def quantized_normals(arr, spacing):
    """Per-voxel unit gradients (central differences, one-sided at borders,
    world units) as int8 × 127, zero where flat: the shading normals."""
    a = arr.astype(np.float64)
    raw = np.stack([np.gradient(a, axis=ax) for ax in (2, 1, 0)], -1)  # voxel units, (x, y, z)
    flat = np.abs(raw).max(-1) <= 1e-6 * max(a.max() - a.min(), 1e-38)
    g = raw / spacing
    n = g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-300) * 127
    q = np.sign(n) * np.floor(np.abs(n) + 0.5)
    q[flat] = 0
    return q


def render(volume, points, cam, w, h, step=0.5, shading=None, preintegrated=False,
           background=(0, 0, 0, 0)):
    """Reference image (h, w, 4), linear premultiplied. ``shading`` is None or
    (ambient, diffuse, specular, shininess) with a head light and the
    quantized per-voxel normals of :func:`quantized_normals`."""
    arr = volume.array
    sp = np.asarray(volume.spacing, float)
    org = np.asarray(volume.origin, float)
    lo, hi = (np.asarray(b, float) for b in volume.bounds)
    o, d = camera_rays(cam, w, h)
    t0, t1, hit = box_intersect(o, d, lo, hi)
    dt = step * sp.min()
    nmax = int(np.ceil(((t1 - t0)[hit].max() if hit.any() else 0) / dt)) + 1
    k = np.arange(nmax)
    ta = t0[:, None] + k * dt
    tb = np.minimum(ta + dt, t1[:, None])
    valid = hit[:, None] & (ta < t1[:, None])
    L = np.where(valid, tb - ta, 0.0)
    pv = lambda t: (o[:, None, :] + t[..., None] * d[:, None, :] - org) / sp  # noqa: E731
    s_front = trilinear(arr, pv(ta))
    if preintegrated:
        s_back = trilinear(arr, pv(tb))
        c, alpha = segment_integral(points, s_front, s_back, np.maximum(L, 1e-12))
        c = np.where(valid[..., None], c, 0)
        alpha = np.where(valid, alpha, 0)
    else:
        rgb, sig = tf_eval(points, s_front)
        alpha = 1 - np.exp(-sig * L)
        c = rgb * alpha[..., None]
    if shading is not None:
        ka, kd, ks, shin = shading
        nq = quantized_normals(arr, sp)
        g = np.stack([trilinear(nq[..., c], pv(ta)) for c in range(3)], -1) / 127.0
        gl = np.linalg.norm(g, axis=-1)
        n = g / np.maximum(gl, 1e-300)[..., None]
        view = -d[:, None, :]
        ndl = np.abs((n * view).sum(-1))
        spec = ks * ndl ** shin  # head light: half vector = view
        shaded = c * (ka + kd * ndl)[..., None] + (alpha * spec)[..., None]
        c = np.where((gl >= 1e-3)[..., None], shaded, c)
    trans = np.cumprod(np.concatenate([np.ones_like(alpha[:, :1]), 1 - alpha[:, :-1]], 1), 1)
    rgb_out = (trans[..., None] * c).sum(1)
    t_end = np.prod(1 - alpha, 1)
    bg = np.asarray(background, float)
    bg_pm = np.array([*(bg[:3] * bg[3]), bg[3]])
    img = np.concatenate([rgb_out + t_end[:, None] * bg_pm[:3],
                          ((1 - t_end) + t_end * bg_pm[3])[:, None]], 1)
    img[~hit] = bg_pm
    return img.reshape(h, w, 4)
