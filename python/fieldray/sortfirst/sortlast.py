"""Sort-last parallel volume rendering over MPI, the baseline sort-first is
compared with (thesis ch. 6.3, 6.6.3, Figs. 6.9 and 6.10).

A static object-space distribution:

1. once, the brick grid is split into one box of bricks per rank by a k-d
   split (along the box's longest axis, the cut balancing the number of
   visible bricks between the halves in proportion to their ranks), and
   each rank reads its own visible bricks once (culled ones are filled with
   an invisible value, :func:`.window.culled_fill`) into a *window* of
   exactly its box's voxels;
2. per frame, each rank renders the screen bounding rectangle of its box
   from its window, in the whole volume's sample lattice (``domain=``), with
   early ray termination off: a premultiplied RGBA partial image of the
   part of every ray inside its box;
3. the partial images are composited front to back with the *over*
   operator in visibility order: for boxes of a k-d split, the k-d tree
   traversed by the side each split plane's axis is crossed from, which is
   the sign of the ray direction along that axis (a ray's coordinate is
   monotonic in its parameter), so the order is found per pixel and holds
   for any camera (outside the volume or inside it, perspective or
   orthographic); by **direct send** (the image split into one strip per
   rank, each rank's part of strip ``j`` inside its bounding rectangle sent
   to rank ``j``, which composites it) or **binary swap** (power-of-two
   ranks: ``log2 N`` rounds in which k-d siblings swap halves of their
   region, again only the parts inside the senders' bounding rectangles);
4. rank 0 gathers the composited pieces and puts the background behind.

Exactness: each rank's window is its box plus the bricks' apron, and the
core takes exactly the lattice segments whose front sample lies in the box,
each at its full length (``own=``), in the whole volume's lattice and voxel
frame (``domain=``): every segment is one rank's, computed from the numbers
the one-rank image uses, so the composite equals the one-rank image with
early termination off to float rounding (measured 6e-7,
``tests/test_sortlast.py``).

Emission–absorption (per-sample or pre-integrated classification) and
the interval model (its exact walk over cells splits at the box faces,
which are cell faces: the composite equals the one-rank image to float
rounding) are distributed. The illumination models need volume-wide light
caches (use :class:`.SortFirst`), and gradient shading the neighbouring
box's voxels at a box face: both are refused.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..render import Renderer, _background
from ..transfer import TransferFunction
from . import window as _win
from .compositing import (
    _crop,
    _empty,
    _join,
    _meet,
    direct_send,
    final_image,
    over,
    screen_rect,
)
from .frustum import camera_rays
from .render import world_comm

COMPOSITING = ("direct-send", "binary-swap")

#: The optical models sort-last distributes.
MODELS = ("ea", "interval")

#: Options sort-last refuses, with why.
REFUSED = {
    "shading": "the gradients at a box face need the neighbouring box's voxels, which its "
               "window does not hold",
}


class SortLastError(RuntimeError):
    """A rank failed; every rank raises it, naming the rank."""


@dataclass
class SortLastReport:
    """What one frame cost, per rank (lists indexed by rank)."""
    compositing: str
    #: Each rank's box of bricks, ``((bz0, by0, bx0), (bz1, by1, bx1))`` inclusive.
    boxes: list
    #: The screen rectangle ``(x0, y0, x1, y1)`` each rank rendered (empty
    #: when ``x0 == x1`` or ``y0 == y1``).
    rects: list
    samples: list
    render_seconds: list
    composite_seconds: list
    #: Bytes each rank sent to the others while compositing (the final
    #: gather not included: :attr:`gather_bytes`).
    bytes_sent: list
    gather_bytes: list
    window_bytes: list
    extra: dict = field(default_factory=dict)


# -- the static distribution ------------------------------------------------------------

def kd_split(weight, n: int, lengths=None):
    """Split a brick grid into ``n`` boxes of bricks by a k-d split.

    ``weight``: ``(nbz, nby, nbx)`` non-negative (1 for a visible brick);
    ``lengths``: per array axis ``(z, y, x)`` the world length of each layer
    of bricks (default: 1 each), which decides each box's longest axis.
    Each box of ``m`` ranks is cut along its longest axis that has two
    layers or more, between layers, so that the low side's weight is
    closest to ``⌊m/2⌋ / m`` of the box's (by brick counts where the box
    weighs nothing), each side keeping a brick per rank.

    Returns ``(boxes, tree)``: ``boxes[r] = ((bz0, by0, bx0), (bz1, by1,
    bx1))`` (inclusive) for rank ``r``, and the k-d tree, a rank at a leaf
    or ``(axis, low, high)`` with the array ``axis`` of the cut and the
    subtrees below and above it (ranks in order: the low side's first)."""
    weight = np.asarray(weight, dtype=np.float64)
    if weight.ndim != 3 or not np.all(np.isfinite(weight)) or np.any(weight < 0):
        raise ValueError(f"weight: expected (nbz, nby, nbx) finite values >= 0, got shape "
                         f"{weight.shape}")
    n = int(n)
    if n < 1:
        raise ValueError(f"n: expected a positive number of boxes, got {n}")
    if n > weight.size:
        raise ValueError(f"sort-last: {n} ranks need at least {n} bricks, the volume has "
                         f"{weight.size} ({' x '.join(map(str, weight.shape))}); use a smaller "
                         f"brick or fewer ranks")
    if lengths is None:
        lengths = [np.ones(k) for k in weight.shape]
    lengths = [np.asarray(v, dtype=np.float64) for v in lengths]
    boxes: list = []

    def split(lo, hi, m):
        if m == 1:
            boxes.append((tuple(int(v) for v in lo), tuple(int(v) for v in hi)))
            return len(boxes) - 1
        sub = weight[_win.box_slices(lo, hi)]
        m_low = m // 2
        extent = [lengths[a][lo[a]:hi[a] + 1].sum() for a in range(3)]
        for a in sorted(range(3), key=lambda a: (-extent[a], a)):
            layers = hi[a] - lo[a] + 1
            if layers < 2:
                continue
            per_layer = sub.size // layers
            mass = sub.sum(axis=tuple(b for b in range(3) if b != a))
            if mass.sum() <= 0:
                mass = np.full(layers, float(per_layer))
            cuts = np.arange(1, layers)
            ok = (cuts * per_layer >= m_low) & ((layers - cuts) * per_layer >= m - m_low)
            if not ok.any():
                continue
            share = m_low / m
            off = np.abs(np.cumsum(mass)[:-1] - share * mass.sum())
            geo = np.abs(cuts - share * layers)  # ties: the geometric middle
            order = np.lexsort((geo, np.where(ok, off, np.inf)))
            c = int(cuts[order[0]])
            low_hi, high_lo = list(hi), list(lo)
            low_hi[a], high_lo[a] = lo[a] + c - 1, lo[a] + c
            low = split(lo, low_hi, m_low)
            high = split(high_lo, hi, m - m_low)
            return (a, low, high)
        raise ValueError(f"sort-last: cannot split {m} ranks over the bricks "
                         f"{tuple(lo)} .. {tuple(hi)}")

    tree = split([0, 0, 0], [k - 1 for k in weight.shape], n)
    return boxes, tree


def kd_order(tree, forward) -> list:
    """The ranks of ``tree`` (see :func:`kd_split`) front to back for rays
    whose direction has a non-negative component along array axis ``a``
    where ``forward[a]`` (axes ``(z, y, x)``): the low side of a cut first
    for those, the high side first for the others."""
    if not isinstance(tree, tuple):
        return [tree]
    a, low, high = tree
    first, second = (low, high) if forward[a] else (high, low)
    return kd_order(first, forward) + kd_order(second, forward)


def _node(tree, ranks):
    """The cut (array axis) that separates the two halves of the aligned
    block of ranks ``ranks = (r0, r1)`` (a subtree of a power-of-two tree)."""
    lo, hi = 0, _count(tree)
    while isinstance(tree, tuple):
        a, low, high = tree
        mid = lo + _count(low)
        if (lo, hi) == ranks:
            return a
        if ranks[1] <= mid:
            tree, hi = low, mid
        else:
            tree, lo = high, mid
    raise ValueError(f"ranks {ranks} are not a subtree")


def _count(tree) -> int:
    return 1 if not isinstance(tree, tuple) else _count(tree[1]) + _count(tree[2])


# -- image-space geometry -----------------------------------------------------------------

def _forward(camera, rect, width, height) -> np.ndarray:
    """``(h, w, 3)`` bool: per pixel of ``rect`` and array axis ``(z, y, x)``,
    whether its ray runs towards larger coordinates (or along the axis's
    planes), from the rays exactly as the core casts them."""
    x0, y0, x1, y1 = rect
    py, px = np.mgrid[y0:y1, x0:x1]
    _, dirs = camera_rays(camera, px, py, width, height)
    return (dirs[:, ::-1] >= 0).reshape(y1 - y0, x1 - x0, 3)


def composite(parts, rect, tree, camera, width, height) -> np.ndarray:
    """The pixels of ``rect`` composited front to back from ``parts``, a
    ``{rank: (part_rect, pixels)}`` of premultiplied partial images (each
    transparent outside its rectangle), in each pixel's k-d order."""
    x0, y0, x1, y1 = rect
    h, w = max(y1 - y0, 0), max(x1 - x0, 0)
    out = np.zeros((h, w, 4), np.float32)
    if h == 0 or w == 0:
        return out
    n = _count(tree)
    stack = np.zeros((n, h, w, 4), np.float32)
    for r, (pr, pixels) in parts.items():
        m = _meet(pr, rect)
        if not _empty(m):
            stack[r, m[1] - y0:m[3] - y0, m[0] - x0:m[2] - x0] = _crop(pixels, pr, m)
    fwd = _forward(camera, rect, width, height)
    code = fwd[..., 0] * 4 + fwd[..., 1] * 2 + fwd[..., 2]
    for c in np.unique(code):
        sel = code == c
        order = kd_order(tree, (bool(c & 4), bool(c & 2), bool(c & 1)))
        acc = np.zeros((int(sel.sum()), 4), np.float32)
        for r in order:
            acc = over(acc, stack[r][sel])
        out[sel] = acc
    return out


# -- the renderer -------------------------------------------------------------------------

class SortLast:
    """Render a bricked volume with the ranks of ``comm`` (default: MPI's
    world) by a static sort-last distribution: each rank renders its box of
    bricks over the whole image, the partial images are composited by
    ``compositing`` ``"direct-send"`` (default; any number of ranks) or
    ``"binary-swap"`` (a power of two).

    ``source``: a :class:`fieldray.bricks.BrickStore`, a path to a bricked
    Zarr store, or a volume (bricked in memory, ``brick`` voxels). Every
    :class:`fieldray.Renderer` option of the models in :data:`MODELS`,
    except those in :data:`REFUSED`. ``early_termination`` is 1 (off)
    unless given: a rank can only stop its rays inside its own box (the
    local visibility culling of sort-last that Section 6.6.3 measures), so
    a value below 1 departs from the one-rank image by up to
    ``1 - early_termination`` per box.

    :meth:`render` returns the image on rank 0 and ``None`` elsewhere;
    :attr:`last` holds the frame's :class:`SortLastReport` on every rank;
    :attr:`loaded` the bricks this rank read (once, here)."""

    def __init__(self, source, tf=None, *, comm=None, compositing: str = "direct-send",
                 brick: int = 64, threads: int | None = None, **options):
        from .. import bricks as _bricks

        self.comm = comm if comm is not None else world_comm()
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        if compositing not in COMPOSITING:
            raise ValueError(f"compositing: expected 'direct-send' or 'binary-swap', got "
                             f"{compositing!r}")
        if compositing == "binary-swap" and self.size & (self.size - 1):
            raise ValueError(f"compositing: 'binary-swap' needs a power-of-two number of "
                             f"ranks, got {self.size}; use compositing='direct-send'")
        self.compositing = compositing
        self.store = _bricks.as_store(source, brick=brick)
        s = self.store
        self.threads = threads
        self.tf = TransferFunction.coerce(tf).resolve(s.volume)
        self.options = dict(options)
        model = self.options.get("model", "auto")
        if model == "auto":
            model = "interval" if self.tf.intervals else "ea"
        if model not in MODELS:
            why = (": it needs volume-wide light caches (use SortFirst)"
                   if model in ("shadow", "ao", "ambient") else "")
            raise ValueError(f"model: sort-last renders 'ea' or 'interval', got "
                             f"{model!r}{why}")
        self.options["model"] = model
        for key, why in REFUSED.items():
            if self.options.get(key) not in (None, False):
                raise ValueError(f"{key}: not supported by sort-last ({why}); use SortFirst")
        self.background = _background(self.options.pop("background", (0.0, 0.0, 0.0, 0.0)))
        self.options.setdefault("early_termination", 1.0)
        self.visible = s.visible(self.tf)
        self._fill_value, self._unsafe = _win.culled_fill(s, self.tf, self.visible)
        lo, hi = s.brick_boxes()  # world (x, y, z) per brick
        lengths = [(hi - lo)[:, 0, 0, 2], (hi - lo)[0, :, 0, 1], (hi - lo)[0, 0, :, 0]]
        self._check_same_everywhere()
        self.boxes, self.tree = kd_split(self.visible, self.size, lengths)
        (b_lo, b_hi) = self.boxes[self.rank]
        self.world_box = (lo[b_lo], hi[b_hi])
        self.loaded: list = []
        self.renderer = None
        self.window_bytes = 0
        self.last: SortLastReport | None = None
        error = None
        try:
            self._load()
        except Exception as e:  # every rank learns of it, then raises
            error = e
        _win.raise_if_any_failed(self.comm, error, SortLastError,
                                 own=(ValueError, TypeError, OSError, MemoryError))

    def _check_same_everywhere(self) -> None:
        mine = (tuple(self.store.shape), str(self.store.dtype), self.store.brick,
                repr(sorted((k, repr(v)) for k, v in self.options.items())),
                self.tf.points.tobytes(), self.background, self.compositing)
        _win.check_same_everywhere(self.comm, mine, "sort-last")

    def _load(self) -> None:
        """Read this rank's bricks once and make its window: exactly the
        voxels of its box (the rays are clipped to it), culled bricks filled."""
        s = self.store
        (b_lo, b_hi) = (np.array(b) for b in self.boxes[self.rank])
        mine = np.zeros(self.visible.shape, bool)
        mine[_win.box_slices(b_lo, b_hi)] = True
        need = mine & (self.visible | self._unsafe)

        def read(key):  # each brick once, straight into the window
            self.loaded.append(key)
            return s.read(*key)

        # EA: the box plus the bricks' apron, the samples the box owns taken
        # whole (`own`); the interval model walks exactly the box's cells.
        B = s.brick
        A = s.apron if self.options["model"] == "ea" else 0
        v0 = np.maximum(b_lo * B - A, 0)
        v1 = np.minimum(b_hi * B + B + A, np.array(s.shape) - 1)
        volume = _win.assemble_window(s, read, need, v0, v1, self._fill_value)
        self.window_bytes = volume.array.nbytes
        self.renderer = Renderer(volume, self.tf, threads=self.threads, **self.options)

    # -- one frame --------------------------------------------------------------------

    def render(self, camera: Camera, size=(512, 512)) -> np.ndarray | None:
        """Render one frame with every rank; the image on rank 0."""
        from .._checks import size2

        width, height = size2(size)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera: expected a fieldray.Camera, got {type(camera).__name__}")
        t0 = time.perf_counter()
        error, pixels, samples, rect = None, None, 0, (0, 0, 0, 0)
        try:
            rect = screen_rect(camera, *self.world_box, width, height)
            if not _empty(rect) and self.loaded:
                own = (tuple(self.world_box[0]), tuple(self.world_box[1])) \
                    if self.options["model"] == "ea" else None
                pixels = self.renderer.render(camera, (width, height), region=rect,
                                              domain=(self.store.origin, self.store.shape),
                                              own=own, background=(0.0, 0.0, 0.0, 0.0))
                samples = int(self.renderer.tile_costs["samples"].sum())
            else:
                rect = (0, 0, 0, 0)
        except Exception as e:  # reported by every rank below, then raised
            error = e
        _win.raise_if_any_failed(self.comm, error, SortLastError,
                                 own=(ValueError, TypeError, OSError, MemoryError))
        render_seconds = time.perf_counter() - t0
        if pixels is None:
            pixels = np.zeros((0, 0, 4), np.float32)
        t1 = time.perf_counter()
        rects = [tuple(r) for r in self.comm.allgather(rect)]
        if self.compositing == "direct-send":
            piece, piece_rect, sent = self._direct_send(camera, pixels, rects, width, height)
        else:
            piece, piece_rect, sent = self._binary_swap(camera, pixels, rects, width, height)
        composite_seconds = time.perf_counter() - t1
        parts = self.comm.gather((piece_rect, piece), root=0)
        gather_bytes = 0 if self.rank == 0 else piece.nbytes
        everyone = self.comm.allgather(dict(samples=samples, render_seconds=render_seconds,
                                            composite_seconds=composite_seconds,
                                            bytes_sent=sent, gather_bytes=gather_bytes,
                                            window_bytes=self.window_bytes))
        self.last = SortLastReport(compositing=self.compositing, boxes=list(self.boxes),
                                   rects=rects,
                                   **{k: [e[k] for e in everyone] for k in everyone[0]})
        if self.rank != 0:
            return None
        return final_image(parts, width, height, background=self.background)

    def _direct_send(self, camera, pixels, rects, width, height):
        """Strip ``j`` of the image (rows of the rectangles' union) to rank
        ``j``, composited there in k-d order (:func:`direct_send`)."""
        n = self.size
        x0, y0, x1, y1 = _join(rects)
        rows = [y0 + (max(y1 - y0, 0) * j) // n for j in range(n + 1)]
        strips = [(x0, rows[j], x1, rows[j + 1]) for j in range(n)]
        return direct_send(self.comm, pixels, rects, strips,
                           lambda parts, strip: composite(parts, strip, self.tree, camera,
                                                          width, height))

    def _binary_swap(self, camera, pixels, rects, width, height):
        """``log2 N`` rounds: in round ``s`` ranks ``r`` and ``r ^ 2^s`` (the
        two halves of a k-d subtree) split their common region in two, each
        sends the other its half (the part inside its group's rectangles)
        and composites the half it keeps."""
        n, me = self.size, self.rank
        region = _join(rects)
        data = np.zeros((max(region[3] - region[1], 0), max(region[2] - region[0], 0), 4),
                        np.float32)
        mine = rects[me]
        if not _empty(mine):
            data[mine[1] - region[1]:mine[3] - region[1],
                 mine[0] - region[0]:mine[2] - region[0]] = pixels
        sent = 0
        rounds = n.bit_length() - 1
        for s in range(rounds):
            partner = me ^ (1 << s)
            low = not (me >> s) & 1
            x0, y0, x1, y1 = region
            if y1 - y0 >= x1 - x0:
                ym = y0 + (y1 - y0) // 2
                halves = ((x0, y0, x1, ym), (x0, ym, x1, y1))
            else:
                xm = x0 + (x1 - x0) // 2
                halves = ((x0, y0, xm, y1), (xm, y0, x1, y1))
            keep, give = halves if low else halves[::-1]

            def group(r, s=s):
                base = r >> s << s
                return _join(rects[base:base + (1 << s)])

            out_rect = _meet(give, group(me))
            in_rect = _meet(keep, group(partner))
            out = _crop(data, region, out_rect)
            shape = (0, 0, 4) if _empty(in_rect) else \
                (in_rect[3] - in_rect[1], in_rect[2] - in_rect[0], 4)
            theirs = np.empty(shape, np.float32)
            self.comm.Sendrecv(out, dest=partner, sendtag=s, recvbuf=theirs, source=partner,
                               recvtag=s)
            sent += out.nbytes
            kept = _crop(data, region, keep) if not _empty(keep) else \
                np.zeros((0, 0, 4), np.float32)
            if not _empty(in_rect):
                base = me >> (s + 1) << (s + 1)
                axis = _node(self.tree, (base, base + (2 << s)))
                fwd = _forward(camera, in_rect, width, height)[..., axis]
                mine_front = (fwd if low else ~fwd)[..., None]
                sl = (slice(in_rect[1] - keep[1], in_rect[3] - keep[1]),
                      slice(in_rect[0] - keep[0], in_rect[2] - keep[0]))
                m = kept[sl]
                kept[sl] = np.where(mine_front, over(m, theirs), over(theirs, m))
            region = keep if not _empty(keep) else (0, 0, 0, 0)
            data = kept
        return data, region, sent
