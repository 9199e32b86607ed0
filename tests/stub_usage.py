"""Calls of every `fieldray._native` entry point, as the package makes them.

tests/test_stubs.py type-checks this file with ``mypy --strict`` against
``_native.pyi`` (the calls must be accepted and the results have the stated
types) and runs it, where each result is checked at run time against the
same types: stubtest compares the stub's names and parameters with the
module, not the types of what comes back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

import fieldray
from fieldray import _native

if TYPE_CHECKING:
    from typing_extensions import assert_type
else:

    def assert_type(value, _type):
        return value


def _array(a: object, dtype: type[np.generic], ndim: int) -> None:
    assert isinstance(a, np.ndarray), type(a)
    assert a.dtype == dtype and a.ndim == ndim, (a.dtype, a.ndim)


F32 = np.ndarray[tuple[int, int, int], np.dtype[np.float32]]
F32_1 = np.ndarray[tuple[int], np.dtype[np.float32]]
F64_1 = np.ndarray[tuple[int], np.dtype[np.float64]]


def renderer() -> None:
    vol = np.zeros((6, 6, 6), np.float32)
    vol[2:4, 2:4, 2:4] = 1.0
    points = [(0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 0.5, 0.2, 2.0)]
    r = _native.Renderer(vol, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), points, threads=1)
    r.set_transfer_function(points)
    camera = fieldray.Camera((20.0, -15.0, 10.0), target=(3.0, 3.0, 3.0))
    pixels, costs = r.render(vol, camera, {
        "size": (8, 6), "region": (1, 1, 5, 4), "domain": None, "own": None,
        "own_convex": [((1.0, 0.0, 0.0), 3.0, False)],
        "step": 0.5, "preintegrated": False,
        "early_termination": 0.99, "empty_space_skipping": True,
        "background": (0.0, 0.0, 0.0, 0.0), "jitter": False, "seed": 0, "model": "shadow",
        "shading": {"ambient": 0.3, "diffuse": 0.6, "specular": 0.2, "shininess": 20.0,
                    "head_light": False, "lights": [((0.0, 0.0, -1.0), (1.0, 1.0, 1.0))]},
        "illumination": {
            "lights": [("point", (20.0, 0.0, 20.0), (1.0, 1.0, 1.0)),
                       ("directional", (0.0, 0.0, -1.0), (1.0, 1.0, 1.0))],
            "g": 0.0, "radius": 2.0, "albedo": 0.5, "emission": 1.0, "ao_fill": 0.0,
            "cache_scale": 1.0, "shadow_step": 1.0,
        },
        "interval": None,
        "exposure": 1.0,
        "check_finite": True,
        "device": "cpu",
        "gpu_filter": "hardware",
    })
    assert_type(pixels, F32)
    _array(pixels, np.float32, 3)
    assert pixels.shape == (3, 4, 4)
    assert_type(costs, list[tuple[int, int, int, int, int, float]])
    assert isinstance(costs, list) and costs
    for c in costs:
        assert isinstance(c, tuple) and len(c) == 6
        assert all(isinstance(v, int) for v in c[:5]) and isinstance(c[5], float)
    pixels, _ = r.render(vol, camera, {
        "size": (4, 4), "region": None, "domain": None, "own": None, "own_convex": None,
        "step": 0.5, "preintegrated": False,
        "early_termination": 0.99, "empty_space_skipping": False,
        "background": [0.0, 0.0, 0.0, 1.0], "jitter": True, "seed": 3, "model": "interval",
        "shading": None, "illumination": None,
        "interval": {"intervals": [(0.5, 0.5, (1.0, 0.0, 0.0), 0.8)],
                     "reconstruction": "none", "interval_table": 64},
        "exposure": 2.0,
        "check_finite": False,
        "device": "cpu",
        "gpu_filter": "hardware",
    })
    _array(pixels, np.float32, 3)

    stats = r.stats()
    assert_type(stats, dict[str, int])
    assert stats and all(isinstance(k, str) and isinstance(v, int) for k, v in stats.items())

    got = r.cache("extinction", 0)
    assert_type(got, "tuple[F32, list[float], list[float]] | None")
    assert got is not None
    array, spacing, origin = got
    _array(array, np.float32, 3)
    for v3 in (spacing, origin):
        assert isinstance(v3, list) and len(v3) == 3 and all(isinstance(v, float) for v in v3)
    assert r.cache("no such cache", 0) is None

    table = _native.ambient_table(3, 2, [0.0, 0.5], tau_max=4.0, paths=4, threads=1)
    assert_type(table, F32)
    _array(table, np.float32, 3)
    assert table.shape == (2, 2, 3)
    r.set_ambient_table(table, 4.0, 0.0, 0.5, 0.9)

    pre = _native.preintegrate(points, 1.0, size=8)
    assert_type(pre, F32_1)
    _array(pre, np.float32, 1)
    assert pre.shape == (8 * 8 * 4,)

    fp = _native.fingerprint(vol)
    assert_type(fp, int)
    assert isinstance(fp, int)
    for other in (vol.astype(np.uint8), vol.astype(np.uint16)):
        assert isinstance(_native.fingerprint(other), int)
    for a in _native.gpu_adapters():
        assert_type(a["name"], str)
        assert isinstance(a["software"], bool)
    try:
        d = _native.gpu_device()
        assert isinstance(d["backend"], str)
    except _native.GpuError as e:
        assert isinstance(e, RuntimeError)
    paths = _native.cpu_paths()
    assert_type(paths, str)
    assert isinstance(paths, str)
    assert isinstance(_native.__version__, str)


def poisson() -> None:
    cells = np.zeros((1, 4, 4), np.int8)
    dom = _native.PoissonDomain(cells, True, (1.0, 1.0, 1.0), "solid")
    assert_type(dom.n_fluid, int)
    assert isinstance(dom.n_fluid, int) and isinstance(dom.n_floating, int)
    b = np.arange(16.0)  # not constant: the floating domain projects the mean out
    rhs = dom.rhs(b)
    assert_type(rhs, F64_1)
    _array(rhs, np.float64, 1)
    _array(dom.apply(b), np.float64, 1)
    _array(dom.precondition(b, "jacobi"), np.float64, 1)
    _array(dom.precondition(b, "block-ssor", omega=1.2, block=4, sweeps=1), np.float64, 1)
    # The multigrid over ranks: a coarse level, its V-cycle, the slab kernels
    # and transfers.
    coarse = _native.PoissonDomain(np.zeros((1, 2, 2), np.int8), True, (2.0, 2.0, 1.0),
                                   "air", level=1)
    mg = _native.PoissonMultigrid(coarse, 2, 1.0)
    assert_type(mg.n_levels, int)
    _array(mg.apply(np.ones(4)), np.float64, 1)
    xs = np.zeros(16)
    dom.slab_smooth(b, xs, 0, 0, 4)
    dom.slab_residual(b, xs, np.zeros(16), 0, 4)
    _array(dom.corrected(), np.uint8, 1)
    transfer = _native.PoissonTransfer([4, 4, 1], [2, 2, 1], True)
    out = np.zeros(4)
    transfer.restrict(0, b, 0, np.ones(4, np.uint8), out)
    transfer.prolong_add(0, out, 0, np.ones(16, np.uint8), xs)
    calls: list[tuple[int, float]] = []

    def progress(k: int, residual: float) -> bool:
        calls.append((k, residual))
        return True

    for dtype in ("float64", "float32"):
        x, info = dom.solve(rhs, None, "mg", 1e-8, 0.0, 100, dtype, 1.0, 128, 2, progress, 1)
        assert_type(x, "F64_1 | F32_1")
        _array(x, np.float64 if dtype == "float64" else np.float32, 1)
        assert_type(info["converged"], bool)
        types = {"iterations": int, "residuals": list, "true_residual": float,
                 "b_norm": float, "tolerance": float, "converged": bool, "reason": str,
                 "restarts": int, "projected": float, "setup_seconds": float,
                 "seconds": float}
        assert set(info) == set(types), set(info) ^ set(types)
        for k, t in types.items():
            assert isinstance(info[k], t), (k, info[k])  # type: ignore[literal-required]
    x, _ = dom.solve(rhs, np.zeros(16), "none", 1e-6, 0.0, 5, "float64", 1.0, 128, 2, None,
                     None)
    assert calls


def tomo() -> None:
    views = [((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)), ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]
    p = _native.Projector((4, 5, 6), views, (5, 6), pixel_size=1.0, threads=1)
    x = np.ones((4, 5, 6), np.float32)
    fwd = p.forward(x)
    _array(fwd, np.float32, 3)
    adj = p.adjoint(fwd)
    _array(adj, np.float32, 3)
    # Colour: (nz, c, ny, nx) -> (n_views, h, c, w) in one traversal, and back.
    fwd3 = p.forward(np.ones((4, 3, 5, 6), np.float32))
    _array(fwd3, np.float32, 4)
    _array(p.adjoint(fwd3), np.float32, 4)
    _native.Projector((4, 4, 4), views[:1], (4, 4), distance=40.0,
                      subvolume=((0, 0, 0), (8, 4, 4)))

    one = _native.Projector((4, 4, 4), views[:1], (4, 4))
    s = one.slices()
    assert s is not None
    assert_type(s, _native.SliceProjector)
    assert isinstance(s.axis, int) and isinstance(s.along_rows, bool)
    assert isinstance(s.entries, int)
    assert all(v is None or isinstance(v, int) for v in s.lines)
    lam, bound = s.normal_estimate(4)
    assert isinstance(lam, float) and isinstance(bound, float)
    again = one.slices(s.axis, s.along_rows)
    assert again is not None
    xs = np.ones((4, 4, 4), np.float32)
    b = s.forward(xs)
    _array(b, np.float32, 3)
    back = s.adjoint(b, out=np.empty_like(xs))
    assert_type(back, F32)
    _array(back, np.float32, 3)
    two = s.forward(np.ones((4, 4, 8), np.float32), channels=2)
    _array(s.adjoint(two, channels=2), np.float32, 3)

    grad = np.ones(8, np.float32)
    y = np.full(8, 2.0, np.float32)
    _native.fista_prox(grad, y, 0.1, 1.0, 1.0)
    _native.fista_prox(grad, y, np.full(8, 0.1, np.float32), 1.0, 1.0)
    dd, nn = _native.fista_momentum(y, grad, np.zeros(8, np.float32), 0.5)
    assert isinstance(dd, float) and isinstance(nn, float)
    d = _native.squared_distances(np.ones((2, 2, 2), np.float32), np.zeros((2, 2, 2), np.float32))
    assert_type(d, F64_1)
    _array(d, np.float64, 1)


def rrte() -> None:
    pts, dirs, s, opl = _native.rrte_trace("linear", [1.3, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0], None,
                                           (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0, 0.1, "rk4",
                                           None, 100)
    _array(pts, np.float64, 2)
    _array(dirs, np.float64, 2)
    _array(s, np.float64, 1)
    _array(opl, np.float64, 1)
    grid = np.ones((2, 2, 2))
    n, g = _native.rrte_index("grid", [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], grid,
                              np.zeros((3, 3)))
    _array(n, np.float64, 1)
    _array(g, np.float64, 2)
    _array(_native.phase_eval("hg", 0.5, np.zeros(3, np.float32)), np.float32, 1)
    _array(_native.phase_sample("rayleigh", 0.0, np.zeros(3, np.float32)), np.float32, 1)
    ones = (np.ones((2, 2, 2)), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    medium = (("constant", [1.0], None), 1.0, ones, ("hg", 0.0, None), 0.0,
              ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), 1.0)
    floor = (("plane", (0.0, 0.0, -1.0), (0.0, 0.0, 1.0)), ("diffuse", 0.5), None)
    glass = (("sphere", (0.0, 0.0, 0.0), 0.3), ("dielectric", 0.0),
             (("constant", [1.5], None), 0.0, 0.0, ("hg", 0.0, (0.5 * ones[0], *ones[1:])), ones,
              ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), 1.0))
    mesh = (("mesh", np.eye(3), np.array([[0, 1, 2]], np.uint32)), ("mirror", 1.0), None)
    scene = (medium, [floor, glass, mesh], "rk4")
    pos, d2, flux, opt, bounce, media, surf = _native.rrte_photons(
        scene, ("point", (0.0, 0.0, 0.0), 1.0), 10, 0.1, 4, 0)
    _array(pos, np.float64, 2)
    _array(d2, np.float64, 2)
    _array(flux, np.float64, 1)
    _array(opt, np.float64, 1)
    _array(bounce, np.uint32, 1)
    _array(media, np.int32, 1)
    _array(surf, np.int32, 1)
    cam = ((0.0, -3.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 40.0)
    img = _native.rrte_render(scene, pos, d2, flux, opt, media, surf, cam, (4, 3), 0.2, 0.05,
                              8.0, True, False, 8)
    _array(img, np.float32, 2)
    movie = _native.rrte_render(scene, pos, d2, flux, opt, media, surf, cam, (4, 3), 0.2, 0.05,
                                8.0, True, False, 8, [1.0, 2.0], ("pulse", 0.0, 1.0))
    _array(movie, np.float32, 3)


def main() -> None:
    renderer()
    poisson()
    tomo()
    rrte()


if __name__ == "__main__":
    main()
