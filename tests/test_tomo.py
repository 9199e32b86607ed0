"""Tomographic projectors (thesis ch. 7.5): exact adjoint, chord lengths,
single-voxel footprints, view generators."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from fieldray import tomo


def pixel_rays(proj, view):
    """Ray origins (x, y, z voxel coordinates, on the plane through the
    centre) and the unit direction of every pixel (one for parallel beams,
    one per pixel for a perspective projector), row-major."""
    d = np.asarray(view[0], float)
    d /= np.linalg.norm(d)
    right = np.cross(d, view[1])
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    nz, ny, nx = proj.volume_shape
    c = np.array([nx - 1, ny - 1, nz - 1]) / 2
    h, w = proj.image_shape
    xs = (np.arange(w) - (w - 1) / 2) * proj.pixel_size
    ys = ((h - 1) / 2 - np.arange(h)) * proj.pixel_size
    o = (c + xs[None, :, None] * right + ys[:, None, None] * up).reshape(-1, 3)
    if proj.distance is not None:
        eye = c - proj.distance * d
        d = (o - eye) / np.linalg.norm(o - eye, axis=1, keepdims=True)
    return o, d


def chords(o, d, hi):
    """Exact length of each ray inside the box [0, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (0 - o) / d
        t1 = (hi - o) / d
    lo_t = np.where(d != 0, np.minimum(t0, t1), np.where((o >= 0) & (o <= hi), -np.inf, np.inf))
    hi_t = np.where(d != 0, np.maximum(t0, t1), np.where((o >= 0) & (o <= hi), np.inf, -np.inf))
    return np.clip(hi_t.min(1) - lo_t.max(1), 0, None)


def test_adjoint_is_exact_for_random_views_and_odd_shapes():
    rng = np.random.default_rng(0)
    views = tomo.spherical_views(7, seed=3) + tomo.circular_views(2, axis="x") + [
        ((1e-7, 1.0, 0.0), (0.0, 0.0, 1.0)), ((3e-3, 0.0, 1.0), (0.0, 1.0, 0.0))]
    p = tomo.Projector((9, 12, 7), views, (11, 13), pixel_size=0.9)
    x = rng.random((9, 12, 7)).astype(np.float32)
    y = rng.random((11, 11, 13)).astype(np.float32)
    mx = p.forward(x)
    mty = p.adjoint(y)
    lhs = float(np.dot(mx.ravel().astype(np.float64), y.ravel()))
    rhs = float(np.dot(x.ravel().astype(np.float64), mty.ravel()))
    assert lhs > 1
    assert abs(lhs - rhs) <= 2e-6 * abs(lhs)


def test_constant_volume_projects_to_chord_lengths():
    shape = (10, 14, 12)
    views = tomo.spherical_views(5, seed=1) + [((0.0, 0.0, 1.0), (0.0, 1.0, 0.0))]
    p = tomo.Projector(shape, views, (19, 23), pixel_size=0.8)
    img = p.forward(np.full(shape, 2.5, np.float32))
    hi = np.array([shape[2] - 1, shape[1] - 1, shape[0] - 1], float)
    for k, v in enumerate(views):
        o, d = pixel_rays(p, v)
        want = 2.5 * chords(o, np.broadcast_to(d, o.shape), hi)
        assert want.max() > 5
        np.testing.assert_allclose(img[k].ravel(), want, atol=2e-4 * want.max())


def test_single_voxel_has_the_footprint_of_its_trilinear_basis():
    shape = (9, 9, 9)
    x = np.zeros(shape, np.float32)
    x[4, 4, 4] = 1.0
    # Along z: the integral of the hat in z is 1, leaving hat(x) hat(y).
    along_z = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0))
    p = tomo.Projector(shape, [along_z], (17, 17), pixel_size=0.25)
    img = p.forward(x)[0]
    o, _ = pixel_rays(p, along_z)
    hat = lambda s: np.clip(1 - np.abs(s), 0, None)  # noqa: E731
    want = (hat(o[:, 0] - 4) * hat(o[:, 1] - 4)).reshape(17, 17)
    np.testing.assert_allclose(img, want, atol=1e-6)
    # Oblique: against fine quadrature of the trilinear interpolant.
    view = tomo.spherical_views(2, seed=5)[1]
    p = tomo.Projector(shape, [view], (15, 15), pixel_size=0.3)
    img = p.forward(x)[0].ravel()
    o, d = pixel_rays(p, view)
    ts = np.linspace(-8, 8, 8001)
    pts = o[:, None, :] + ts[None, :, None] * d
    vals = map_coordinates(x.astype(np.float64), pts[..., ::-1].reshape(-1, 3).T, order=1,
                           mode="constant").reshape(len(o), -1)
    want = vals.sum(1) * (ts[1] - ts[0])
    assert want.max() > 0.3
    np.testing.assert_allclose(img, want, atol=2e-4)


def test_linear_operator_and_views():
    p = tomo.Projector((6, 6, 6), tomo.circular_views(4), (7, 7))
    a = p.as_linear_operator()
    assert a.shape == (4 * 49, 216)
    v = np.random.default_rng(1).random(216).astype(np.float32)
    np.testing.assert_allclose(a @ v, p.forward(v.reshape(6, 6, 6)).ravel())
    ax = tomo.axial_views(9, axis_angle=30.0, seed=2)
    assert len(ax) == 9 and ax[0][0] == (0.0, 1.0, 0.0)
    # The symmetry axis lies in the Earth view's image plane, 30 degrees from
    # its up toward its right (right = direction x up, the image's x): for the
    # Earth view along +y with +z up, (sin 30, 0, cos 30).
    s30, c30 = np.sin(np.radians(30)), np.cos(np.radians(30))
    axis = np.array([s30, 0.0, c30])
    d0, u0 = np.array(ax[0][0]), np.array(ax[0][1])
    np.testing.assert_allclose(np.cross(d0, u0) * s30 + u0 * c30, axis, atol=1e-12)
    angles = []
    for d, u in ax:
        assert abs(np.dot(d, axis)) < 1e-9  # un-jittered: all views perpendicular to the axis
        assert abs(np.linalg.norm(d) - 1) < 1e-9 and abs(np.dot(d, u)) < 1e-9
        # Rotations about the axis keep the up vector's angle to it.
        assert abs(np.dot(u, axis) - c30) < 1e-9
        angles.append(np.degrees(np.arctan2(np.dot(np.cross(d0, d), axis), np.dot(d0, d))))
    # ... over the front hemisphere: distinct angles in [-90, 90] degrees.
    assert angles[0] == 0 and max(np.abs(angles)) <= 90 + 1e-9
    assert len(np.unique(np.round(angles, 6))) == len(ax)
    jit = tomo.axial_views(9, axis_angle=30.0, jitter=5.0, seed=2)
    assert max(abs(np.dot(d, axis)) for d, _ in jit) > 1e-3
    s = tomo.spherical_views(50, seed=0)
    assert s == tomo.spherical_views(50, seed=0) and s != tomo.spherical_views(50, seed=1)


def test_bad_projector_input():
    with pytest.raises(ValueError, match="volume_shape"):
        tomo.Projector((1, 4, 4), tomo.circular_views(2), (4, 4))
    with pytest.raises(ValueError, match="^views: expected an up vector"):
        tomo.Projector((4, 4, 4), [((0, 0, 1), (0, 0, 2))], (4, 4))
    with pytest.raises(ValueError, match="views"):
        tomo.Projector((4, 4, 4), [], (4, 4))
    with pytest.raises(ValueError, match="^image_shape: expected sizes >= 1"):
        tomo.Projector((4, 4, 4), tomo.circular_views(2), (-1, 4))
    p = tomo.Projector((4, 4, 4), tomo.circular_views(2), (5, 5))
    with pytest.raises(ValueError, match="x: expected shape"):
        p.forward(np.zeros((4, 4, 5)))
    with pytest.raises(ValueError, match="^x: expected finite"):
        p.forward(np.full((4, 4, 4), np.nan))
    with pytest.raises(ValueError, match="b: expected shape"):
        p.adjoint(np.zeros((3, 5, 5)))


def test_fista_reconstructs_marschner_lobb_from_64_views():
    """Fig. 7.11's behaviour: from 64 views about the up axis, the relative
    squared error drops below 1e-2 within 100 iterations and keeps falling."""
    import fieldray as fr

    v = fr.datasets.marschner_lobb(64).array.astype(np.float32)
    p = tomo.Projector(v.shape, tomo.circular_views(64, axis="z"), (64, 64))
    b = p.forward(v)
    errs = []

    def track(i, x, info):
        errs.append(float(np.sum((x - v) ** 2) / np.sum(v ** 2)))
        return not (errs[-1] < 1e-2 and i >= 25)

    x, info = tomo.reconstruct(b, p, iterations=100, callback=track)
    assert info.reason == "callback" and errs[-1] < 1e-2
    assert np.all(np.diff(errs[5:]) <= 0)
    assert np.all(np.diff(info.objective[5:]) <= 1e-6 * info.objective[5])
    assert x.min() >= 0


def bipolar_nebula(n):
    """Two lobes along z (an axially symmetric 'bipolar' nebula) and a waist ring."""
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    lobes = np.exp(-((x ** 2 + y ** 2) / 0.08 + (np.abs(z) - 0.45) ** 2 / 0.05))
    ring = np.exp(-((np.sqrt(x ** 2 + y ** 2) - 0.35) ** 2 / 0.01 + z ** 2 / 0.01))
    return (lobes + 0.7 * ring).astype(np.float32)


def test_front_constraint_reproduces_the_earth_view():
    n = 32
    truth = bipolar_nebula(n)
    # The Earth view looks along +y; the symmetry axis (z) is the image's up.
    views = tomo.axial_views(12, axis_angle=0.0)
    assert np.allclose(views[0][0], (0, 1, 0)) and np.allclose(views[0][1], (0, 0, 1))
    p = tomo.Projector(truth.shape, views, (n, n))
    image = p.forward(truth)[0]       # the one observed image
    free, info_free = tomo.reconstruct(image, p, iterations=30)
    con, info = tomo.reconstruct(image, p, iterations=30, constrain_view=0, inner=4,
                                 gamma=tomo.radial_gamma(truth.shape, 0.5))
    # A constraint asked for is applied with the default inner projections
    # (inner=0 made it a no-op, silently).
    default, _ = tomo.reconstruct(image, p, iterations=30, constrain_view=0,
                                  gamma=tomo.radial_gamma(truth.shape, 0.5))
    assert np.array_equal(default, con)
    assert info.earth_residual[-1] < 0.01
    assert info.earth_residual[-1] < 0.1 * info_free.earth_residual[-1]
    # The object is axially symmetric, so the one image determines it.
    assert np.sum((con - truth) ** 2) / np.sum(truth ** 2) < 0.01
    assert con.min() >= 0


def test_reconstruct_rejects_bad_input():
    p = tomo.Projector((8, 8, 8), tomo.circular_views(4), (8, 8))
    with pytest.raises(ValueError, match="^images: all pixels are zero"):
        tomo.reconstruct(np.zeros((8, 8)), p, iterations=1)
    bad = np.ones((8, 8))
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="^images: expected finite"):
        tomo.reconstruct(bad, p, iterations=1)
    with pytest.raises(ValueError, match="images: expected shape"):
        tomo.reconstruct(np.ones((3, 8, 8)), p, iterations=1)
    with pytest.raises(ValueError, match="gamma"):
        tomo.reconstruct(np.ones((8, 8)), p, gamma=-1.0, iterations=1)
    with pytest.raises(ValueError, match="constrain_view"):
        tomo.reconstruct(np.ones((8, 8)), p, constrain_view=9, iterations=1)
    with pytest.raises(TypeError, match="projector"):
        tomo.reconstruct(np.ones((8, 8)), "p")


def test_fista_prox_is_the_projected_step_and_names_gamma():
    """The native proximal step is ``max(y - step grad - scale gamma, 0)``
    (a number or a float32 map); a gamma of another dtype is refused naming
    ``gamma``. reconstruct converts any real gamma to float32 before it."""
    from fieldray import _native

    rng = np.random.default_rng(5)
    grad0, y = rng.normal(size=(2, 3, 4, 5)).astype(np.float32)
    gmap = rng.random((3, 4, 5)).astype(np.float32)
    for gamma, gw in ((0.3, 0.3), (gmap, gmap)):
        grad = grad0.copy()
        _native.fista_prox(grad, y, gamma, 0.5, 0.25)
        want = np.maximum(y - 0.5 * grad0 - 0.25 * gw, 0)
        assert 0 < np.count_nonzero(want) < want.size
        np.testing.assert_allclose(grad, want, atol=1e-6)
    for bad, got in ((gmap.astype(np.float64), "float64"), (gmap.astype(np.int32), "int32"),
                     ("0.1", "str")):
        grad = grad0.copy()
        with pytest.raises(TypeError, match=f"^gamma: expected a number or a float32 array.*{got}"):
            _native.fista_prox(grad, y, bad, 0.5, 0.25)
        np.testing.assert_array_equal(grad, grad0)  # untouched
    # Through reconstruct, a float64 map gives the float32 map's result.
    p = tomo.Projector((8, 8, 8), tomo.circular_views(4), (8, 8))
    g32 = tomo.radial_gamma(p.volume_shape, 0.5)
    img = np.ones((8, 8))
    a, _ = tomo.reconstruct(img, p, gamma=g32, iterations=3)
    b, _ = tomo.reconstruct(img, p, gamma=g32.astype(np.float64), iterations=3)
    assert a.max() > 0
    np.testing.assert_array_equal(a, b)


def test_spherical_shell_is_recovered_with_its_radial_profile():
    """Spherical symmetry from one image (the image repeated for random views)."""
    n = 32
    z, y, x = np.meshgrid(*(np.arange(n) - (n - 1) / 2,) * 3, indexing="ij")
    r = np.sqrt(x ** 2 + y ** 2 + z ** 2)
    truth = np.exp(-((r - 9.0) / 2.0) ** 2).astype(np.float32)
    p = tomo.Projector(truth.shape, tomo.spherical_views(24, seed=1), (n, n))
    image = p.forward(truth)[0]
    rec, info = tomo.reconstruct(image, p, iterations=40)
    bins = np.arange(15)
    profile = lambda v: np.array([v[(r >= b) & (r < b + 1)].mean() for b in bins])  # noqa: E731
    pt, pr = profile(truth), profile(rec)
    assert np.argmax(pr) == np.argmax(pt) == 8
    assert np.corrcoef(pt, pr)[0, 1] > 0.995
    np.testing.assert_allclose(pr, pt, atol=0.05)


def test_portable_and_simd_projectors_agree(tmp_path):
    """The AVX2 kernels (chosen at run time) and the portable ones give the
    same projections, and each is its own exact adjoint; several adjoint
    slabs and rays lying in cell faces included."""
    from simd_modes import run_both

    script = (
        "import sys, numpy as np\n"
        "from fieldray import tomo\n"
        "views = tomo.spherical_views(6, seed=4) + tomo.circular_views(3) + "
        "[((0.0, 0.0, 1.0), (0.0, 1.0, 0.0))]\n"
        "p = tomo.Projector((21, 10, 13), views, (24, 17), pixel_size=1.0)\n"
        "rng = np.random.default_rng(0)\n"
        "x = rng.random((21, 10, 13)).astype(np.float32)\n"
        "y = rng.random((10, 24, 17)).astype(np.float32)\n"
        "s = tomo.Projector((40, 10, 13), tomo.axial_views(5), (40, 13))._slices()\n"
        "xs = rng.random(s.volume_shape).astype(np.float32)\n"
        "np.savez(sys.argv[1], fx=p.forward(x), ay=p.adjoint(y), x=x, y=y,\n"
        "         sf=s.forward(xs), sa=s.adjoint(s.forward(xs)))\n"
    )
    out = run_both(script, tmp_path, ".npz")
    for mode, r in out.items():
        lhs = float(np.dot(r["fx"].ravel().astype(np.float64), r["y"].ravel()))
        rhs = float(np.dot(r["x"].ravel().astype(np.float64), r["ay"].ravel()))
        assert abs(lhs - rhs) <= 2e-6 * abs(lhs), mode
    for key in ("fx", "ay", "sf", "sa"):
        a, b = out["auto"][key], out["baseline"][key]
        assert a.max() > 1
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(b.max()))


@pytest.mark.parametrize("views, image", [
    (tomo.axial_views(10), (36, 30)),                    # rows on z slices, 2 rows outside
    (tomo.axial_views(9, axis_angle=90.0), (29, 31)),    # columns on x slices
    (tomo.circular_views(8, axis="y"), (31, 33)),
])
def test_slice_fast_path_equals_the_3d_path(views, image):
    """Views exactly around a volume axis: the block-diagonal slice operator
    is the 3D projector (same images, exact adjoint), and reconstruct gives
    the same volume and records through it."""
    rng = np.random.default_rng(2)
    shape = (32, 27, 29)
    p = tomo.Projector(shape, views, image)
    op = p._slices()
    assert p.slice_axis is not None and op is not None
    x = rng.random(shape).astype(np.float32)
    want = op.images_in(p._native.forward(x))  # the 3D path
    got = op.forward(op.volume_in(x))
    assert want.max() > 5
    np.testing.assert_allclose(got, want, atol=2e-6 * want.max())
    # Projector.forward and adjoint take the slice path, with the 3D path's results.
    full = p._native.forward(x)
    np.testing.assert_allclose(p.forward(x), full, atol=2e-6 * full.max())
    yi = rng.random(full.shape).astype(np.float32)
    back = p._native.adjoint(yi)
    np.testing.assert_allclose(p.adjoint(yi), back, atol=2e-6 * back.max())
    y = rng.random(got.shape).astype(np.float32)
    lhs = float(np.dot(got.ravel().astype(np.float64), y.ravel()))
    rhs = float(np.dot(op.volume_in(x).ravel().astype(np.float64), op.adjoint(y).ravel()))
    assert abs(lhs - rhs) <= 2e-6 * abs(lhs)
    # The observed image everywhere, with light on lines outside the volume.
    img = p.forward(x)[0] + 0.01
    kw = dict(iterations=15, constrain_view=0, inner=2, gamma=tomo.radial_gamma(shape, 0.2))
    a, ia = tomo.reconstruct(img, p, slices=True, **kw)
    b, ib = tomo.reconstruct(img, p, slices=False, **kw)
    assert a.flags.c_contiguous and a.shape == shape
    np.testing.assert_allclose(a, b, atol=2e-4 * float(b.max()))
    for key in ("objective", "residual", "earth_residual"):
        np.testing.assert_allclose(getattr(ia, key), getattr(ib, key), rtol=2e-4)


def test_slice_fast_path_needs_views_around_a_volume_axis():
    jittered = tomo.Projector((16, 16, 16), tomo.axial_views(8, jitter=3.0), (16, 16))
    assert jittered.slice_axis is None
    with pytest.raises(ValueError, match="slices"):
        tomo.reconstruct(np.ones((16, 16)), jittered, iterations=1, slices=True)
    # Rows between two sample planes (odd image height, even volume) do not separate.
    between = tomo.Projector((16, 16, 16), tomo.axial_views(8), (15, 16))
    assert between.slice_axis is None
    assert tomo.Projector((16, 16, 16), tomo.axial_views(8), (18, 16)).slice_axis == "z"


def test_native_slices_refuses_an_axis_that_is_not_a_volume_axis():
    """``slices(axis)`` is None where the views have no slice form about that
    axis, and a ValueError naming ``axis`` where it is not 0, 1 or 2."""
    native = tomo.Projector((16, 16, 16), tomo.axial_views(8), (18, 16))._native
    assert native.slices(2).axis == 2
    assert native.slices(2, True).along_rows
    assert native.slices(2, False) is None
    assert native.slices(0) is None
    for axis in (3, 4, 2**40, -1):
        with pytest.raises(ValueError, match=rf"^axis: expected 0 \(x\), 1 \(y\) or 2 \(z\), "
                                             rf"got {axis}$"):
            native.slices(axis)
        with pytest.raises(ValueError, match="^axis"):
            native.slices(axis=axis, along_rows=True)


def test_perspective_projector_integrates_along_rays_from_the_eye():
    shape = (12, 10, 14)
    views = tomo.spherical_views(4, seed=6) + [((0.0, 0.0, 1.0), (0.0, 1.0, 0.0))]
    p = tomo.Projector(shape, views, (21, 23), pixel_size=0.9, distance=25.0)
    assert p.slice_axis is None
    img = p.forward(np.full(shape, 1.5, np.float32))
    hi = np.array([shape[2] - 1, shape[1] - 1, shape[0] - 1], float)
    for k, v in enumerate(views):
        o, d = pixel_rays(p, v)
        want = 1.5 * chords(o, d, hi)
        assert want.max() > 5
        np.testing.assert_allclose(img[k].ravel(), want, atol=2e-4 * want.max())
    # Exact adjoint, and parallel beams in the limit of a far eye.
    rng = np.random.default_rng(1)
    x = rng.random(shape).astype(np.float32)
    y = rng.random((5, 21, 23)).astype(np.float32)
    lhs = float(np.dot(p.forward(x).ravel().astype(np.float64), y.ravel()))
    rhs = float(np.dot(x.ravel().astype(np.float64), p.adjoint(y).ravel()))
    assert abs(lhs - rhs) <= 2e-6 * abs(lhs)
    # (pixel 0.87: no ray lies in a boundary face, where a slope of 1e-5
    # would put half of it outside)
    par = tomo.Projector(shape, views, (21, 23), pixel_size=0.87).forward(x)
    far = tomo.Projector(shape, views, (21, 23), pixel_size=0.87, distance=1e5).forward(x)
    near = tomo.Projector(shape, views, (21, 23), pixel_size=0.87, distance=25.0).forward(x)
    assert np.abs(far - par).max() < 1e-3 * par.max() < np.abs(near - par).max()
    with pytest.raises(ValueError, match="distance"):
        tomo.Projector(shape, views, (21, 23), distance=5.0)


@pytest.mark.parametrize("axis", [0, 2])
def test_subvolumes_add_up_to_the_whole(axis):
    """Two boxes sharing a sample plane: their projections sum to the whole
    volume's (rays lying in the shared plane included, counted once; rays
    grazing it, from the jittered axial views, split where the whole walk
    crosses it), their adjoints are the whole adjoint's parts."""
    rng = np.random.default_rng(3)
    shape = (20, 13, 17)
    views = tomo.spherical_views(4, seed=2) + tomo.circular_views(3, axis="z") + \
        tomo.circular_views(2, axis="x") + tomo.axial_views(6, jitter=0.1, seed=4) + \
        tomo.axial_views(3, axis_angle=90.0, jitter=0.05, seed=1)
    image, cut = (22, 21), 10
    whole = tomo.Projector(shape, views, image)
    x = rng.random(shape).astype(np.float32)
    lo = [slice(None)] * 3
    hi = [slice(None)] * 3
    lo[axis], hi[axis] = slice(0, cut + 1), slice(cut, None)
    offset_hi = [0, 0, 0]
    offset_hi[axis] = cut
    parts = []
    for sl, off in ((lo, (0, 0, 0)), (hi, tuple(offset_hi))):
        sub = np.ascontiguousarray(x[tuple(sl)])
        parts.append(tomo.Projector(sub.shape, views, image, subvolume=(off, shape)))
    want = whole.forward(x)
    got = parts[0].forward(np.ascontiguousarray(x[tuple(lo)])) + \
        parts[1].forward(np.ascontiguousarray(x[tuple(hi)]))
    assert want.max() > 5
    np.testing.assert_allclose(got, want, atol=1e-6 * want.max())
    y = rng.random(want.shape).astype(np.float32)
    back = whole.adjoint(y)
    a, b = parts[0].adjoint(y), parts[1].adjoint(y)
    joined = np.zeros_like(back)
    joined[tuple(lo)] += a
    joined[tuple(hi)] += b
    np.testing.assert_allclose(joined, back, atol=2e-5 * back.max())
    assert whole.slice_axis is None or parts[0].slice_axis is None
    with pytest.raises(ValueError, match="subvolume"):
        tomo.Projector((12, 13, 17), views, image, subvolume=((10, 0, 0), shape))


@pytest.mark.parametrize("path", ["3d", "slices"])
def test_colour_volumes_project_in_one_traversal_as_their_channels_one_by_one(path):
    rng = np.random.default_rng(11)
    views = tomo.spherical_views(5) if path == "3d" else tomo.axial_views(6)
    p = tomo.Projector((16, 15, 14), views, (18, 16))
    assert (p.slice_axis is None) == (path == "3d")
    x = rng.random((16, 15, 14, 3), dtype=np.float32)
    b = p.forward(x)
    a = p.adjoint(b)
    assert b.shape == (len(views), 18, 16, 3) and a.shape == x.shape
    for c in range(3):
        assert np.array_equal(b[..., c], p.forward(x[..., c]))
        one = p.adjoint(b[..., c])
        assert np.abs(a[..., c] - one).max() <= 1e-6 * np.abs(one).max()
    # Colour reconstructions: each channel's own run, the records per
    # channel (bit for bit on the slice path; the 3D adjoint batches its
    # rays differently when a channel's pixel is zero and another's is not,
    # which changes the order of its sums).
    kw = dict(iterations=4, gamma=0.01, constrain_view=0, inner=2)
    xs, infos = tomo.reconstruct(b, p, **kw)
    assert xs.shape == x.shape and len(infos) == 3
    for c in range(3):
        xc, ic = tomo.reconstruct(b[..., c], p, **kw)
        if path == "slices":
            assert np.array_equal(xs[..., c], xc)
        assert np.abs(xs[..., c] - xc).max() <= 1e-5 * np.abs(xc).max()
        np.testing.assert_allclose(infos[c].residual, ic.residual, rtol=1e-7)
        np.testing.assert_allclose(infos[c].objective, ic.objective, rtol=1e-6)
    with pytest.raises(ValueError, match="colour channels"):
        p.forward(np.zeros((16, 15, 14, 5), np.float32))
    with pytest.raises(ValueError, match="x0"):
        tomo.reconstruct(b, p, iterations=1, x0=np.zeros((16, 15, 14), np.float32))


def test_colour_reconstructions_checkpoint_and_resume_exactly(tmp_path):
    p = tomo.Projector((12, 12, 12), tomo.spherical_views(4), (14, 14))
    b = p.forward(np.random.default_rng(2).random((12, 12, 12, 2), dtype=np.float32))
    full, full_infos = tomo.reconstruct(b, p, iterations=6)
    ckpt = tmp_path / "c.npz"

    def stop(i, x, infos):
        assert len(infos) == 2 and x.shape == (12, 12, 12, 2)
        return i < 3

    tomo.reconstruct(b, p, iterations=6, checkpoint=ckpt, callback=stop)
    x, infos = tomo.reconstruct(b, p, iterations=6, resume=ckpt)
    assert np.array_equal(x, full)
    assert [i.residual for i in infos] == [i.residual for i in full_infos]
