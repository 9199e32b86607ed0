"""Sort-first frustum culling and load balancing (thesis ch. 6.4, 6.6.2):
pixel rays against the core's renderer, frustum and cone against brute-force
ray tests, the two-level split serial and distributed (mpiexec)."""

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import fieldray as fr
from fieldray.sortfirst import (
    boxes_in_frustum,
    camera_rays,
    cone,
    cone_distance,
    imbalance,
    imbalance_summary,
    layout,
    performance_split,
    pixel_cost,
    ray_box_lengths,
    region_planes,
    scale_regions,
    split,
    split_distributed,
    summed_area,
    swept,
)
from fieldray.sortfirst.partition import QUANTUM

HERE = Path(__file__).parent


def brick_grid(n=8, lo=(-1.0, -2.0, 0.5), size=(4.0, 3.0, 5.0)):
    """Boxes (lo, hi) of an n³ grid of bricks over a box."""
    lo, size = np.asarray(lo), np.asarray(size)
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    step = size / n
    return lo + idx * step, lo + (idx + 1) * step


def random_camera(rng, orthographic):
    target = rng.uniform(-1, 4, 3)
    eye = target + rng.normal(size=3) * rng.uniform(2, 12)
    if orthographic:
        return fr.Camera(eye, target, fov=30, orthographic=True,
                         ortho_height=rng.uniform(1, 6))
    return fr.Camera(eye, target, fov=rng.uniform(20, 90))


# --- pixel rays -------------------------------------------------------------------------

@pytest.mark.parametrize("camera", [
    fr.Camera((20, -25, 10), (5, 3, 3), fov=40),
    fr.Camera((20, -25, 10), (5, 3, 3), orthographic=True, ortho_height=14),
    fr.Camera((6, 2, 3), (5, 3, 3.5), fov=70),  # the eye inside the volume
], ids=["perspective", "orthographic", "inside"])
def test_camera_rays_match_the_core_renderer(camera):
    # A constant volume of extinction sigma: the renderer's alpha is
    # 1 - exp(-sigma * length inside the box), so each pixel tells the length
    # of the core's own ray inside the volume.
    vol = fr.Volume(np.ones((9, 7, 11), np.float32), spacing=(1, 1.5, 0.8), origin=(1, -2, 0.5))
    sigma = 0.05
    tf = fr.TransferFunction([(0, 1, 1, 1, sigma), (2, 1, 1, 1, sigma)])
    w, h = 40, 30  # not square: the aspect ratio matters
    alpha = fr.render(vol, tf, camera, size=(w, h))[..., 3].astype(np.float64)
    rendered = -np.log1p(-alpha) / sigma
    py, px = np.mgrid[0:h, 0:w]
    o, d = camera_rays(camera, px, py, w, h)
    lo, hi = vol.bounds
    ours = ray_box_lengths(o, d, np.array([lo]), np.array([hi]))[:, 0].reshape(h, w)
    assert (ours > 0).sum() > 100
    np.testing.assert_allclose(ours, rendered, atol=1e-4)


def test_camera_rays_conventions():
    cam = fr.Camera((0, -5, 0), (0, 0, 0), up=(0, 0, 1), fov=90)
    o, d = camera_rays(cam, [49.5, 49.5, 99.5], [49.5, -0.5, 49.5], 100, 100)
    np.testing.assert_allclose(o, 0 * o + [0, -5, 0])
    np.testing.assert_allclose(d[0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(d[1], [0, 0.5 ** 0.5, 0.5 ** 0.5], atol=1e-6)  # row 0 at the top
    assert d[2, 0] > 0.7  # +x to the right
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    ortho = fr.Camera((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_height=4)
    o, d = camera_rays(ortho, [-0.5, 19.5], [-0.5, 9.5], 20, 10)
    np.testing.assert_allclose(d, [[0, 0, -1]] * 2, atol=1e-7)
    np.testing.assert_allclose(o, [[-4, 2, 10], [4, -2, 10]], atol=1e-6)
    with pytest.raises(TypeError, match="camera"):
        camera_rays("camera", [0], [0], 4, 4)
    with pytest.raises(ValueError, match="width, height"):
        camera_rays(cam, [0], [0], 0, 4)


def test_ray_box_lengths_against_sampling():
    rng = np.random.default_rng(1)
    lo = rng.uniform(-2, 1, (7, 3))
    hi = lo + rng.uniform(0.2, 2, (7, 3))
    o = rng.uniform(-3, 3, (40, 3))
    # Aimed near a box's centre, not unit length.
    aim = 0.5 * (lo + hi)[rng.integers(0, 7, 40)] + rng.normal(size=(40, 3)) * 0.5
    d = (aim - o) * rng.uniform(0.2, 1, (40, 1))
    d[:5, 0] = 0.0  # parallel to a slab
    d[5:8, 1:] = 0.0  # along x only
    got = ray_box_lengths(o, d, lo, hi)
    # Reference: fraction of dense samples of t in [0, 12] inside each box.
    t = np.linspace(0, 12, 120001)
    p = o[:, None, :] + t[None, :, None] * d[:, None, :]
    inside = np.all((p[:, :, None] >= lo) & (p[:, :, None] <= hi), axis=-1)
    ref = inside.sum(axis=1) * (t[1] - t[0]) * np.linalg.norm(d, axis=1)[:, None]
    np.testing.assert_allclose(got, ref, atol=2e-3)
    assert (got > 0).mean() > 0.15 and (got == 0).mean() > 0.15
    assert (got[:8] > 0).sum() > 3  # the axis-parallel rays hit some too
    with pytest.raises(ValueError, match="lo, hi"):
        ray_box_lengths(o, d, hi, lo)


# --- frustum and cone ---------------------------------------------------------------------

def _region_rays(cam, region, w, h):
    x0, y0, x1, y1 = region
    py, px = np.mgrid[y0:y1, x0:x1]
    return camera_rays(cam, px, py, w, h)


@pytest.mark.parametrize("orthographic", [False, True])
def test_frustum_keeps_every_brick_a_pixel_ray_hits(orthographic):
    rng = np.random.default_rng(2 + orthographic)
    lo, hi = brick_grid(8)
    w, h = 64, 48
    rejected = []
    for _ in range(12):
        cam = random_camera(rng, orthographic)
        x0, y0 = rng.integers(0, w - 1), rng.integers(0, h - 1)
        region = (x0, y0, rng.integers(x0 + 1, w + 1), rng.integers(y0 + 1, h + 1))
        planes = region_planes(cam, region, w, h)
        kept = boxes_in_frustum(planes, lo, hi)
        hit = (ray_box_lengths(*_region_rays(cam, region, w, h), lo, hi) > 0).any(axis=0)
        assert np.all(kept[hit]), f"{cam} {region}: a hit brick was culled"
        # The corner form of the same boxes gives the same answer.
        np.testing.assert_array_equal(boxes_in_frustum(planes, corners=swept(lo, hi, (1, 0, 0), 0)),
                                      kept)
        rejected.append(1 - kept.mean())
    assert np.mean(rejected) > 0.3  # culling does cull


def test_zoomed_in_region_rejects_most_bricks_and_what_is_behind():
    lo, hi = brick_grid(16, lo=(0, 0, 0), size=(10, 10, 10))
    cam = fr.Camera((5, -2, 5), (5, 5, 5), fov=40)  # close to the volume
    w, h = 90, 90
    region = (40, 40, 50, 50)
    kept = boxes_in_frustum(region_planes(cam, region, w, h), lo, hi)
    hit = (ray_box_lengths(*_region_rays(cam, region, w, h), lo, hi) > 0).any(axis=0)
    assert np.all(kept[hit]) and hit.sum() > 10
    assert kept.mean() < 0.1
    # A camera inside the volume: nothing behind the eye is kept.
    inside = fr.Camera((5, 5, 5), (5, 9, 5), fov=60)
    kept = boxes_in_frustum(region_planes(inside, (0, 0, w, h), w, h), lo, hi)
    assert not np.any(kept[hi[:, 1] < 5 - 1e-9]) and kept[lo[:, 1] > 5].sum() > 100


def test_swept_boxes_reach_the_frustum():
    # A box below an orthographic camera's view, swept toward it, enters the view.
    cam = fr.Camera((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_height=2)
    planes = region_planes(cam, (0, 0, 8, 8), 8, 8)
    lo, hi = np.array([[-0.5, -4.0, 0.0]]), np.array([[0.5, -3.0, 1.0]])
    assert not boxes_in_frustum(planes, lo, hi)[0]
    assert not boxes_in_frustum(planes, corners=swept(lo, hi, (0, 1, 0), 1.5))[0]
    assert boxes_in_frustum(planes, corners=swept(lo, hi, (0, 1, 0), 2.5))[0]
    assert not boxes_in_frustum(planes, corners=swept(lo, hi, (0, -1, 0), 50))[0]
    # Brute force: a swept box is kept if any point of its sweep is inside.
    rng = np.random.default_rng(4)
    for _ in range(200):
        blo = rng.uniform(-3, 3, 3)
        bhi = blo + rng.uniform(0.1, 1, 3)
        d, length = rng.normal(size=3), rng.uniform(0, 3)
        s = rng.random((400, 3))
        pts = blo + s * (bhi - blo) + rng.random((400, 1)) * length * d / np.linalg.norm(d)
        inside = np.all(pts @ planes[0].T >= planes[1], axis=1).any()
        if inside:
            assert boxes_in_frustum(planes, corners=swept(blo, bhi, d, length))
    with pytest.raises(TypeError, match="either lo and hi or corners"):
        boxes_in_frustum(planes)


def _surface_distance(c, p, rng):
    """Brute-force distance from points p to a sampled cone/cylinder surface."""
    u = np.cross(c.axis, [1.0, 0.0, 0.0])
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 0.1 else np.array([0.0, 1.0, 0.0])
    v = np.cross(c.axis, u)
    hs = np.linspace(0, 40, 2001)
    phi = np.linspace(0, 2 * np.pi, 721)
    rad = hs * np.tan(c.half_angle) if not c.orthographic else np.full_like(hs, c.radius)
    surf = (c.apex + hs[:, None, None] * c.axis
            + rad[:, None, None] * (np.cos(phi)[None, :, None] * u
                                    + np.sin(phi)[None, :, None] * v)).reshape(-1, 3)
    if c.orthographic:  # the cylinder's disc at the eye plane closes it
        rr = np.linspace(0, c.radius, 50)
        disc = c.apex + rr[:, None, None] * (np.cos(phi)[None, :, None] * u
                                             + np.sin(phi)[None, :, None] * v)
        surf = np.vstack([surf, disc.reshape(-1, 3)])
    return np.array([np.sqrt(((surf - q) ** 2).sum(axis=1).min()) for q in p])


@pytest.mark.parametrize("orthographic", [False, True])
def test_cone_contains_the_frustum_and_measures_distance(orthographic):
    rng = np.random.default_rng(5)
    cam = random_camera(rng, orthographic)
    w, h, region = 64, 48, (10, 5, 40, 30)
    c = cone(cam, region, w, h)
    o, d = _region_rays(cam, region, w, h)
    pts = (o[:, None] + np.linspace(0, 20, 9)[None, :, None] * d[:, None]).reshape(-1, 3)
    assert cone_distance(c, pts).max() <= 1e-5
    # Points around it: the distance to the (sampled) surface, negative inside.
    q = np.vstack([c.apex + rng.normal(size=(60, 3)) * 8, pts[rng.integers(0, len(pts), 30)]])
    dist = cone_distance(c, q)
    assert (dist > 0.5).sum() > 10 and (dist < -0.1).sum() > 10
    np.testing.assert_allclose(np.abs(dist), _surface_distance(c, q, rng), atol=0.05)


# --- pixel cost --------------------------------------------------------------------------

def test_pixel_cost_closed_form_and_region_consistency():
    # Orthographic, looking down -z at 4x4x4 bricks of 8 voxels of 0.5 world
    # units; 34 pixels: the last row and column of blocks are 2 pixels wide.
    lo, hi = brick_grid(4, lo=(0, 0, 0), size=(16.0, 16.0, 16.0))
    cam = fr.Camera((8, 8, 40), (8, 8, 0), up=(0, 1, 0), orthographic=True, ortho_height=16)
    w, h, s = 34, 34, 4
    weight = np.ones(len(lo))
    cost = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, s, voxel=0.5)
    # Every block ray crosses the whole depth, 32 voxels, once per pixel of the block.
    pixels = np.outer([4] * 8 + [2], [4] * 8 + [2])
    np.testing.assert_allclose(cost, 32 * pixels)
    weight[lo[:, 2] >= 12] = 0  # cull the top layer of bricks
    cost = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, s, voxel=0.5)
    np.testing.assert_allclose(cost, 24 * pixels)
    # A region on multiples of the scale gives the whole image's blocks bit for bit.
    persp = fr.Camera((30, -20, 25), (8, 8, 8), fov=35)
    whole = pixel_cost(persp, 50, 38, (0, 0, 50, 38), lo, hi, np.ones(len(lo)), s)
    part = pixel_cost(persp, 50, 38, (12, 8, 50, 38), lo, hi, np.ones(len(lo)), s)
    assert whole.shape == (10, 13) and part.shape == (8, 10)
    np.testing.assert_array_equal(part, whole[2:, 3:])
    assert (whole > 0).mean() > 0.3 and (whole == 0).any()
    # Scale 16: the block rays run along the edges between bricks, and count once.
    edges = pixel_cost(cam, 32, 32, (0, 0, 32, 32), lo, hi, np.ones(len(lo)), 16, voxel=0.5)
    np.testing.assert_array_equal(edges, np.full((2, 2), 32.0 * 256))
    with pytest.raises(ValueError, match="scale"):
        pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, 0)
    with pytest.raises(ValueError, match="region"):
        pixel_cost(cam, w, h, (0, 0, w + 1, h), lo, hi, weight, 4)
    with pytest.raises(ValueError, match="lo <= hi"):
        pixel_cost(cam, w, h, (0, 0, w, h), hi, lo, weight, 4)


def brute_pixel_cost(camera, width, height, region, lo, hi, weight, scale, voxel=1.0):
    """The reference: every block ray against every brick (ray_box_lengths)."""
    x0, y0, x1, y1 = region
    s = scale
    bx, by = np.arange(x0 // s * s, x1, s), np.arange(y0 // s * s, y1, s)
    ax, bx_ = np.maximum(bx, x0), np.minimum(bx + s, x1)
    ay, by_ = np.maximum(by, y0), np.minimum(by + s, y1)
    cx, cy = np.meshgrid(0.5 * (ax + bx_) - 0.5, 0.5 * (ay + by_) - 0.5)
    count = np.outer(by_ - ay, bx_ - ax)
    weight = np.broadcast_to(weight, np.shape(lo)[:-1]).ravel()
    lo, hi = np.reshape(lo, (-1, 3)), np.reshape(hi, (-1, 3))
    lengths = ray_box_lengths(*camera_rays(camera, cx, cy, width, height), lo, hi)
    return ((lengths * weight).sum(axis=1) / voxel).reshape(count.shape) * count


def brick_boxes(shape=(37, 30, 45), brick=8, spacing=(0.3, 0.25, 0.4), origin=(-1, -2, 0.5)):
    """BrickStore.brick_boxes() of a volume of ``shape`` (z, y, x) samples:
    (nbz, nby, nbx, 3), the last bricks along each axis shorter."""
    nb = [-(-(n - 1) // brick) for n in shape]
    lo, hi = np.empty((*nb, 3)), np.empty((*nb, 3))
    for axis, (m, n) in enumerate(zip(nb, shape, strict=True)):
        i0 = np.arange(m) * brick
        i1 = np.minimum(i0 + brick, n - 1)
        xyz, view = 2 - axis, [None, None, None]
        view[axis] = slice(None)
        lo[..., xyz] = (origin[xyz] + i0 * spacing[xyz])[tuple(view)]
        hi[..., xyz] = (origin[xyz] + i1 * spacing[xyz])[tuple(view)]
    return lo, hi


@pytest.mark.parametrize("orthographic", [False, True])
def test_pixel_cost_matches_the_brute_force(orthographic):
    rng = np.random.default_rng(20 + orthographic)
    lo, hi = brick_boxes()
    assert lo.shape == (5, 4, 6, 3) and (hi - lo)[-1, -1, -1].min() < (hi - lo)[0, 0, 0].min()
    vlo, vhi = lo.reshape(-1, 3).min(axis=0), hi.reshape(-1, 3).max(axis=0)
    centre = 0.5 * (vlo + vhi)
    w, h = 61, 47
    cams = []
    for _ in range(6):
        target = rng.uniform(vlo, vhi)
        eye = target + rng.normal(size=3) * rng.uniform(3, 20)
        cams.append(fr.Camera(eye, target, fov=rng.uniform(20, 90), orthographic=orthographic,
                              ortho_height=rng.uniform(2, 12)))
    # The eye (or the orthographic eye plane) inside the volume, and views
    # along the axes (rays parallel to the faces).
    cams.append(fr.Camera(rng.uniform(vlo, vhi), centre + rng.normal(size=3), fov=70,
                          orthographic=orthographic, ortho_height=6))
    cams.append(fr.Camera(centre + [0, 0, 15], centre, up=(0, 1, 0), fov=50,
                          orthographic=orthographic, ortho_height=9))
    cams.append(fr.Camera(centre - [12, 0, 0], centre, up=(0, 0, 1), fov=50,
                          orthographic=orthographic, ortho_height=9))
    hits = 0
    for i, cam in enumerate(cams):
        weight = rng.uniform(0, 3, lo.shape[:-1]) * (rng.random(lo.shape[:-1]) < 0.7)
        s = int(rng.integers(1, 6))
        x0, y0 = rng.integers(0, w - 1), rng.integers(0, h - 1)
        region = (x0, y0, rng.integers(x0 + 1, w + 1), rng.integers(y0 + 1, h + 1))
        if i >= len(cams) - 3:
            region = (0, 0, w, h)
        got = pixel_cost(cam, w, h, region, lo, hi, weight, s, voxel=0.25)
        ref = brute_pixel_cost(cam, w, h, region, lo, hi, weight, s, voxel=0.25)
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * ref.max(initial=1.0))
        np.testing.assert_array_equal(got > 0, ref > 0)
        hits += (got > 0).sum()
        # The same blocks bit for bit from the whole image and an aligned region.
        whole = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, s, voxel=0.25)
        a, b = x0 // s, y0 // s
        part = pixel_cost(cam, w, h, (a * s, b * s, w, h), lo, hi, weight, s, voxel=0.25)
        np.testing.assert_array_equal(part, whole[b:, a:])
    assert hits > 500


def test_pixel_cost_of_boxes_that_are_not_a_grid():
    # Overlapping boxes of any sizes (one of zero thickness): their weights add up.
    rng = np.random.default_rng(30)
    lo = rng.uniform(-2, 1, (9, 3))
    hi = lo + rng.uniform(0.2, 2.5, (9, 3))
    hi[0, 1] = lo[0, 1]
    weight = rng.uniform(0.5, 2, 9)
    w, h = 40, 30
    for cam in (fr.Camera((6, -5, 4), (0, 0, 0), fov=45), fr.Camera((-0.5, 0, 0), (1, 1, 1)),
                fr.Camera((5, 5, 5), (0, 0, 0), orthographic=True, ortho_height=5)):
        got = pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, 2)
        ref = brute_pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, weight, 2)
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * ref.max())
        assert (got > 0).mean() > 0.2
    np.testing.assert_array_equal(pixel_cost(cam, w, h, (0, 0, w, h), lo, hi, 0.0, 2), 0)


# --- the two-level split ------------------------------------------------------------------

def test_layout():
    assert layout(1) == (1, (1,))
    assert layout(5) == (2, (3, 2))  # Fig. 6.6
    assert layout(9) == (3, (3, 3, 3))
    assert layout(16) == (4, (4, 4, 4, 4))
    assert layout(7) == (3, (3, 2, 2))
    for n in range(1, 40):
        rows, cols = layout(n)
        assert rows == len(cols) and sum(cols) == n and max(cols) - min(cols) <= 1
    with pytest.raises(ValueError, match="n: expected a positive integer"):
        layout(0)


def _check_partition(regions, shape, n):
    h, w = shape
    cover = np.zeros(shape, int)
    for x0, y0, x1, y1 in regions:
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
        cover[y0:y1, x0:x1] += 1
    assert len(regions) == n and np.all(cover == 1)


@pytest.mark.parametrize("n", [1, 2, 4, 5, 9, 16])
def test_split_balances_cost(n):
    rng = np.random.default_rng(n)
    h, w = 60, 80
    yy, xx = np.mgrid[0:h, 0:w]
    cost = np.exp(-((xx - 55) ** 2 + (yy - 20) ** 2) / 300.0) * rng.uniform(0.5, 1.5, (h, w))
    regions = split(cost, n)
    _check_partition(regions, (h, w), n)
    rows, cols = layout(n)
    q = np.rint(cost / QUANTUM).astype(np.int64)
    total = q.sum()
    ys = sorted({r[1] for r in regions} | {h})
    prefix = np.concatenate([[0], np.cumsum(q.sum(axis=1))])
    acc = 0
    for r, c in enumerate(cols[:-1]):
        acc += c
        # The ideal real-valued line lies in the pixel row next to the cut.
        cut, target = ys[r + 1], total * acc / n
        assert prefix[cut - 1] <= target <= prefix[cut + 1]
    # Each region's cost is near its fair share (within one pixel line).
    share = [q[y0:y1, x0:x1].sum() for x0, y0, x1, y1 in regions]
    line = max(q.sum(axis=1).max(), q.sum(axis=0).max())
    assert max(share) - min(share) <= 2 * line + 1
    # Better than an even split of the area, which misses the hot spot.
    even = [(x0 * w // cols[0], 0, x1 * w // cols[0], h) for x0, x1 in
            zip(range(cols[0]), range(1, cols[0] + 1), strict=True)]
    if n == cols[0] > 1:
        assert np.ptp(share) < np.ptp([q[:, a:b].sum() for a, _, b, _ in even])


def test_split_edge_cases():
    assert split(np.zeros((4, 6)), 4) == [(0, 0, 3, 2), (3, 0, 6, 2), (0, 2, 3, 4),
                                          (3, 2, 6, 4)]  # blank: by area
    # All the cost in one pixel: still one non-empty region per rank.
    cost = np.zeros((5, 5))
    cost[2, 2] = 1
    _check_partition(split(cost, 9), (5, 5), 9)
    with pytest.raises(ValueError, match="cannot be split into 3 rows"):
        split(np.ones((2, 10)), 9)
    with pytest.raises(ValueError, match="up to 3 non-empty"):
        split(np.ones((10, 2)), 9)
    with pytest.raises(ValueError, match="cost: expected finite costs >= 0"):
        split(-np.ones((4, 4)), 2)
    with pytest.raises(ValueError, match="cost: expected a 2-D"):
        split(np.ones(4), 2)


class _ThreadComm:
    """An in-process communicator: n threads, allgather through a barrier."""

    def __init__(self, n):
        self.n, self.slots, self.barrier = n, [None] * n, threading.Barrier(n)
        self.local = threading.local()

    def allgather(self, obj):
        self.barrier.wait()
        self.slots[self.local.rank] = obj
        self.barrier.wait()
        out = list(self.slots)
        self.barrier.wait()
        return out


@pytest.mark.parametrize("n", [3, 5, 9])
def test_split_distributed_in_threads(n):
    rng = np.random.default_rng(10 + n)
    h, w = 33, 47
    cost = rng.gamma(0.5, 2.0, (h, w)) * (rng.random((h, w)) < 0.6)
    before = split(rng.random((h, w)), n)
    comm, results = _ThreadComm(n), [None] * n

    def rank(i):
        comm.local.rank = i
        x0, y0, x1, y1 = before[i]
        results[i] = split_distributed(comm, before[i], summed_area(cost[y0:y1, x0:x1]),
                                       (h, w), n)

    threads = [threading.Thread(target=rank, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    expected = split(cost, n)
    for regions, sent in results:
        assert regions == expected
        assert sent < cost.size * 8 / 2  # far less than the image


def test_split_distributed_rejects_a_bad_cover():
    comm = _ThreadComm(1)
    comm.local.rank = 0
    with pytest.raises(ValueError, match="exactly once"):
        split_distributed(comm, (0, 0, 4, 3), summed_area(np.ones((3, 4))), (4, 4), 1)
    with pytest.raises(ValueError, match="my_sat"):
        split_distributed(comm, (0, 0, 4, 4), np.ones((4, 4)), (4, 4), 1)


def _mpiexec():
    pytest.importorskip("mpi4py", reason="mpi4py is not installed")
    exe = Path(sys.executable).parent / "mpiexec"
    if not exe.exists():
        pytest.skip(f"no mpiexec next to {sys.executable}")
    return exe


@pytest.mark.parametrize("n", [2, 4, 5])
def test_split_distributed_under_mpiexec(n):
    exe = _mpiexec()
    env = dict(os.environ, OMP_NUM_THREADS="1", FIELDRAY_THREADS="1")
    script = HERE / "sortfirst_split_mpi.py"
    p = subprocess.run([str(exe), "-n", str(n), sys.executable, str(script)],
                       capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count("OK") == n, p.stdout


# --- scaling, the performance heuristic, the metric ---------------------------------------

def test_scale_regions():
    regions = split(np.ones((8, 13)), 4)
    pixels = scale_regions(regions, 4, 50, 30)
    _check_partition(pixels, (30, 50), 4)
    assert pixels[0][:2] == (0, 0) and pixels[-1][2:] == (50, 30)


def test_performance_split_equalizes_a_static_scene():
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w]
    density = 0.2 + np.exp(-((xx - 120) ** 2 + (yy - 30) ** 2) / 800.0)  # seconds per pixel
    regions = scale_regions(split(np.ones((h, w)), 9), 1, w, h)  # even areas to start

    def times(rs):
        return np.array([density[y0:y1, x0:x1].sum() for x0, y0, x1, y1 in rs])

    first = imbalance(times(regions))
    for _ in range(6):
        regions = performance_split(regions, times(regions), w, h)
        _check_partition(regions, (h, w), 9)
    assert imbalance(times(regions)) < 0.3 * first
    # Equal speeds keep equal areas.
    even = performance_split(regions, [(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in regions],
                             w, h)
    areas = [(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in even]
    assert max(areas) - min(areas) <= 2 * (w + h)
    with pytest.raises(ValueError, match="times"):
        performance_split(regions, [1.0] * 8, w, h)
    with pytest.raises(ValueError, match="regions: expected the row-major two-level"):
        performance_split(regions[::-1], [1.0] * 9, w, h)


def test_imbalance_metrics():
    assert imbalance([3.0, 5.5, 4.0]) == 2.5
    mean, std = imbalance_summary([[1, 2, 3], [1, 1, 1], [0, 4, 2]])
    assert mean == pytest.approx(2.0) and std == pytest.approx(np.std([2, 0, 4]))
    with pytest.raises(ValueError, match="times"):
        imbalance_summary([1, 2])


def test_the_package_does_not_import_mpi4py():
    code = "import sys, fieldray.sortfirst; sys.exit('mpi4py' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
