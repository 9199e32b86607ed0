"""Image-space pieces of parallel rendering (thesis ch. 6.3, 6.5.2): the
screen rectangle a world box covers, rectangle arithmetic, the *over*
operator, direct-send compositing and the final image on rank 0, shared by
sort-first (:mod:`.render`), sort-last (:mod:`.sortlast`) and
hybrid-partitioned shadows (:mod:`.shadows`)."""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera
from .frustum import _basis


def screen_rect(camera: Camera, lo, hi, width: int, height: int) -> tuple:
    """The pixels ``(x0, y0, x1, y1)`` (``[x0, x1) × [y0, y1)``, clipped to
    the image, empty when ``x0 >= x1`` or ``y0 >= y1``) whose rays may meet
    the world box ``lo .. hi`` ``(x, y, z)``: the bounding rectangle of its
    projected corners, one pixel wider, the whole image when the box reaches
    the eye of a perspective camera, nothing when it lies behind the eye."""
    eye, forward, right, up, half = (np.asarray(v, np.float64) for v in _basis(camera))
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    v = corners - eye
    z = v @ forward
    scale = float(np.abs(v).max()) + 1.0
    if z.max() < -1e-6 * scale:  # behind the eye: rays run forward from it
        return (0, 0, 0, 0)
    aspect = width / height
    if camera.orthographic:
        u, w = (v @ right) / (half * aspect), (v @ up) / half
    else:
        if z.min() <= 1e-6 * scale:
            return (0, 0, width, height)
        u, w = (v @ right) / (z * half * aspect), (v @ up) / (z * half)
    # Pixel x's ray goes through u = 2 (x + 0.5) / width - 1.
    px = (u + 1.0) * width / 2 - 0.5
    py = (1.0 - w) * height / 2 - 0.5
    x0 = int(np.clip(math.floor(px.min()) - 1, 0, width))
    x1 = int(np.clip(math.floor(px.max()) + 2, 0, width))
    y0 = int(np.clip(math.floor(py.min()) - 1, 0, height))
    y1 = int(np.clip(math.floor(py.max()) + 2, 0, height))
    if x0 >= x1 or y0 >= y1:
        return (0, 0, 0, 0)
    return (x0, y0, x1, y1)


def _empty(r) -> bool:
    return r[0] >= r[2] or r[1] >= r[3]


def _meet(a, b) -> tuple:
    r = (max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3]))
    return (0, 0, 0, 0) if _empty(r) else r


def _join(rects) -> tuple:
    rects = [r for r in rects if not _empty(r)]
    if not rects:
        return (0, 0, 0, 0)
    return (min(r[0] for r in rects), min(r[1] for r in rects),
            max(r[2] for r in rects), max(r[3] for r in rects))


def _crop(data, data_rect, rect) -> np.ndarray:
    """The pixels of ``rect`` from ``data`` that covers ``data_rect``, as a
    contiguous array (``rect`` inside ``data_rect``, or empty)."""
    if _empty(rect):
        return np.zeros((0, 0, 4), np.float32)
    x0, y0 = data_rect[0], data_rect[1]
    return np.ascontiguousarray(data[rect[1] - y0:rect[3] - y0, rect[0] - x0:rect[2] - x0])


def over(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """Premultiplied RGBA ``front`` over ``back``."""
    return front + (1.0 - front[..., 3:4]) * back


def direct_send(comm, pixels, rects, strips, composite):
    """Direct-send compositing: every rank sends rank ``j`` the part of its
    partial image ``pixels`` (covering ``rects[rank]``) inside ``strips[j]``;
    rank ``j`` composites what it receives with ``composite(parts, strip)``
    (``parts``: ``{rank: (rect, pixels)}``). Returns ``(pixels, strip,
    bytes sent)`` of this rank's strip."""
    n, me = comm.Get_size(), comm.Get_rank()
    mine = rects[me]
    send = [_crop(pixels, mine, _meet(mine, strips[j])) for j in range(n)]
    recv_rects = [_meet(rects[r], strips[me]) for r in range(n)]
    recv_sizes = [(0 if _empty(r) else (r[2] - r[0]) * (r[3] - r[1]) * 4) for r in recv_rects]
    sendbuf = np.concatenate([p.ravel() for p in send]).astype(np.float32, copy=False)
    scounts = [p.size for p in send]
    sdispls = np.concatenate([[0], np.cumsum(scounts)[:-1]]).astype(int).tolist()
    recvbuf = np.empty(sum(recv_sizes), np.float32)
    rdispls = np.concatenate([[0], np.cumsum(recv_sizes)[:-1]]).astype(int).tolist()
    comm.Alltoallv([sendbuf, (scounts, sdispls)], [recvbuf, (recv_sizes, rdispls)])
    parts = {}
    for r, (rr, size, d) in enumerate(zip(recv_rects, recv_sizes, rdispls, strict=True)):
        if size:
            parts[r] = (rr, recvbuf[d:d + size].reshape(rr[3] - rr[1], rr[2] - rr[0], 4))
    strip = strips[me] if not _empty(strips[me]) else (0, 0, 0, 0)
    out = composite(parts, strip)
    sent = sum(p.nbytes for j, p in enumerate(send) if j != me)
    return out, strip, sent


def premultiplied_background(background) -> np.ndarray:
    """A background as the renderer takes it (a colour name, RGB or RGBA),
    premultiplied linear RGBA: float32 ``(4,)``."""
    from ..render import _background

    bg = np.asarray(_background(background), np.float32)
    return np.array([*(bg[:3] * bg[3]), bg[3]], np.float32)


def final_image(parts, width: int, height: int, background=None) -> np.ndarray:
    """Rank 0's image from ``parts`` (``(rect, pixels)`` per rank; pixels
    not in any rectangle transparent), ``background`` put behind (``None``:
    the pixels carry it already)."""
    image = np.zeros((height, width, 4), np.float32)
    for (x0, y0, x1, y1), p in parts:
        if x0 < x1 and y0 < y1:
            image[y0:y1, x0:x1] = p
    if background is not None:
        bg_pm = premultiplied_background(background)
        if bg_pm.any():
            image = over(image, np.broadcast_to(bg_pm, image.shape)).astype(np.float32)
    return image

