"""The GPU backend against the CPU path (issue: GPU backend through wgpu).

Needs an adapter: CI installs Debian's software Vulkan (lavapipe); where
none exists the comparisons are skipped, visibly. The device selection
tests (errors, fallback) run everywhere, in subprocesses, so that an
adapter named by ``FIELDRAY_GPU`` is looked for afresh.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

import fieldray as fr
from fieldray import gpu

HAVE_GPU = bool(gpu.adapters())
needs_gpu = pytest.mark.skipif(not HAVE_GPU, reason="no GPU adapter (install "
                               "mesa-vulkan-drivers for lavapipe)")


def _ball(n=24, dtype=np.float32):
    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32)
    c = (n - 1) / 2
    r = np.sqrt((x - c) ** 2 + (y - 0.8 * c) ** 2 + (z - c) ** 2) / c
    f = np.clip(1.0 - r, 0.0, 1.0) + 0.15 * np.sin(x / 3.0) * (r < 1)
    f = np.clip(f, 0.0, 1.0)
    if dtype == np.uint8:
        return (f * 255).round().astype(np.uint8)
    if dtype == np.uint16:
        return (f * 4000).round().astype(np.uint16)
    return f.astype(np.float32)


def test_adapters_are_described():
    for a in gpu.adapters():
        assert set(a) == {"name", "backend", "device_type", "software", "driver"}
        assert a["backend"] in ("vulkan", "metal", "dx12")
        assert isinstance(a["software"], bool)


def test_bad_device_names_the_argument():
    with pytest.raises(ValueError, match="device: expected one of 'cpu', 'gpu', 'auto'"):
        fr.Renderer(_ball(8), "bands", device="cuda")


def _run(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=300)


def test_gpu_without_an_adapter_is_a_clear_error_and_auto_falls_back():
    code = """
import warnings, numpy as np, fieldray as fr
from fieldray import gpu
v = np.random.default_rng(1).random((12, 12, 12), dtype=np.float32)
try:
    fr.render(v, "bands", size=(16, 16), device="gpu")
    print("NO ERROR")
except gpu.GpuError as e:
    assert isinstance(e, RuntimeError)
    print("ERROR", e)
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    a = fr.render(v, "bands", size=(16, 16), device="auto")
for x in w:
    print("WARN", x.message)
b = fr.render(v, "bands", size=(16, 16))
print("SAME", bool(np.array_equal(a, b)))
"""
    r = _run(code, FIELDRAY_GPU="no-such-adapter")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "ERROR FIELDRAY_GPU: expected a part of an adapter's name" in out
    assert "no-such-adapter" in out
    assert "WARN device='auto': no GPU (FIELDRAY_GPU" in out
    assert "SAME True" in out


def test_info_gpu_lists_the_adapters():
    r = _run("from fieldray.cli import main; raise SystemExit(main(['info', '--gpu']))")
    assert r.returncode == 0, r.stderr
    if HAVE_GPU:
        for a in gpu.adapters():
            assert a["name"] in r.stdout
        assert "device='gpu' uses:" in r.stdout
    else:
        assert "no GPU adapter found" in r.stdout


def test_gpu_refuses_parts_of_a_volume():
    with pytest.raises(ValueError, match="device:.*the GPU renders whole volumes"):
        fr.Renderer(_ball(8), "bands").render(size=(8, 8), device="gpu",
                                               domain=((0, 0, 0), (8, 8, 4)))


@needs_gpu
@pytest.mark.parametrize("dtype", [np.float32, np.uint16, np.uint8])
@pytest.mark.parametrize("preintegrated", [False, True])
def test_gpu_image_is_the_cpu_image(dtype, preintegrated):
    vol = fr.Volume(_ball(24, dtype), spacing=(1.0, 0.9, 1.2))
    cam = fr.Camera.orbit(vol, 35.0, elevation=20.0)
    opts = dict(preintegrated=preintegrated, shading=True, jitter=True, seed=3,
                background=(0.1, 0.1, 0.2, 1.0),
                lights=[fr.DirectionalLight((1.0, -0.5, -0.2), (1.0, 0.9, 0.8))])
    r = fr.Renderer(vol, "bands", **opts)
    cpu = r.render(cam, (48, 40))
    g = r.render(cam, (48, 40), device="gpu")
    assert g.shape == cpu.shape and g.dtype == np.float32
    assert (cpu[..., 3] > 0.5).sum() > 50  # a picture, not an empty frame
    # Interpolated in the kernel: the CPU's image to float rounding.
    exact = r.render(cam, (48, 40), device="gpu", gpu_filter="exact")
    assert np.abs(exact - cpu).max() < 1e-4
    # By the texture unit: lavapipe filters float32 and unorm16 in float,
    # but unorm8 with 8-bit weights, as most hardware does for every
    # format (a sample moves by up to |dv| / 512), which the steep bands of
    # this transfer function amplify.
    tol = 5e-2 if dtype == np.uint8 else 2e-3
    assert np.abs(g - cpu).max() < tol
    # A region is the crop of the full GPU image, bit for bit.
    part = r.render(cam, (48, 40), region=(5, 7, 40, 30), device="gpu")
    np.testing.assert_array_equal(part, g[7:30, 5:40])


@needs_gpu
def test_uint8_features_between_two_sample_values_survive_the_texture_unit():
    # A transfer function that lives between the values 100 and 101 only:
    # some texture units (lavapipe's) return filtered r8unorm at 8-bit
    # precision, whole values, which made this image black on the GPU.
    v = (100 + (np.random.default_rng(0).random((24, 24, 24)) > 0.5)).astype(np.uint8)
    tf = fr.TransferFunction.from_points([(100, 0, 0, 0, 0), (100.5, 1, 1, 1, 0.5),
                                          (101, 1, 0, 0, 0)])
    r = fr.Renderer(fr.Volume(v), tf)
    cam = fr.Camera.orbit(fr.Volume(v))
    cpu = r.render(cam, (48, 48))
    assert cpu.mean() > 0.1
    for model in ("ea", "shadow"):
        a = r.render(cam, (48, 48), model=model)
        g = r.render(cam, (48, 48), model=model, device="gpu")
        assert np.abs(g - a).max() < 2e-2, model  # the filter's 8-bit weights remain


@needs_gpu
def test_gpu_is_exact_on_voxel_centres():
    # An axis-aligned orthographic view with one sample per voxel centre:
    # the filter's weights are 0 or 1 whatever its precision.
    n = 16
    vol = fr.Volume(_ball(n, np.uint8))
    c = (n - 1) / 2
    cam = fr.Camera((c, -40.0, c), (c, c, c), up=(0, 0, 1), orthographic=True,
                    ortho_height=float(n))
    r = fr.Renderer(vol, "bands", step=1.0, shading=True)
    cpu = r.render(cam, (n, n))
    g = r.render(cam, (n, n), device="gpu")
    assert cpu[..., 3].max() > 0.3
    np.testing.assert_allclose(g, cpu, atol=1e-5, rtol=0)


@needs_gpu
def test_auto_uses_the_gpu_for_every_model():
    vol = _ball(16)
    tf = fr.TransferFunction.preset("bands").add_interval(0.3, 0.5, (1.0, 0.5, 0.2), 0.5)
    r = fr.Renderer(vol, tf)
    for model in ["ea", "shadow", "interval"]:
        a = r.render(size=(24, 24), device="auto", model=model)
        g = r.render(size=(24, 24), device="gpu", model=model)
        np.testing.assert_array_equal(a, g)


@needs_gpu
@pytest.mark.parametrize("reconstruction", ["none", "explicit", "cubic"])
def test_gpu_intervals_are_the_cpu_intervals(reconstruction):
    vol = fr.Volume(_ball(24), spacing=(1.0, 0.9, 1.2))
    cam = fr.Camera.orbit(vol, 35.0, elevation=20.0)
    tf = fr.TransferFunction.preset("bands").add_interval(0.35, 0.5, (0.2, 0.9, 0.3), 0.7) \
        .add_isosurface(0.65, (0.9, 0.9, 0.9), 0.5)
    r = fr.Renderer(vol, tf, model="interval", reconstruction=reconstruction, shading=True,
                    background=(0.1, 0.1, 0.2, 1.0))
    cpu = r.render(cam, (48, 40))
    assert (cpu[..., 3] > 0.5).sum() > 50
    g = r.render(cam, (48, 40), device="gpu")
    assert np.abs(g - cpu).max() < 2e-3
    exact = r.render(cam, (48, 40), device="gpu", gpu_filter="exact")
    assert np.abs(exact - cpu).max() < 2e-3
    part = r.render(cam, (48, 40), region=(5, 7, 40, 30), device="gpu")
    np.testing.assert_array_equal(part, g[7:30, 5:40])


@needs_gpu
@pytest.mark.parametrize("model", ["shadow", "ao", "ambient"])
def test_gpu_illumination_is_the_cpu_illumination(model):
    vol = fr.Volume(_ball(24), spacing=(1.0, 0.9, 1.2))
    cam = fr.Camera.orbit(vol, 35.0, elevation=20.0)
    lights = [fr.DirectionalLight((1.0, -0.5, -0.2), (1.0, 0.9, 0.8)),
              fr.PointLight((30.0, -5.0, 40.0), (0.3, 0.4, 0.9))]
    r = fr.Renderer(vol, "bands", model=model, lights=lights, radius=3.0, shading=True,
                    jitter=True, seed=2, background=(0.1, 0.1, 0.2, 1.0))
    cpu = r.render(cam, (48, 40))
    assert (cpu[..., 3] > 0.5).sum() > 50
    g = r.render(cam, (48, 40), device="gpu")
    assert np.abs(g - cpu).max() < 2e-3
    exact = r.render(cam, (48, 40), device="gpu", gpu_filter="exact")
    assert np.abs(exact - cpu).max() < 1e-4
    # The caches were built on the GPU, once: new lights rebuild only the
    # light caches (the AO model has none).
    light_cache = {"shadow": "transmittance", "ao": "occlusion", "ambient": "radiance"}[model]
    assert r.stats["gpu_extinction_builds"] == 1
    assert r.stats[f"gpu_{light_cache}_builds"] == 1
    r.set_lights([fr.DirectionalLight((-1.0, 0.3, -0.4))])
    cpu2, g2 = r.render(cam, (48, 40)), r.render(cam, (48, 40), device="gpu")
    assert np.abs(cpu2 - cpu).max() > (1e-2 if model != "ao" else 0.0)
    assert np.abs(g2 - cpu2).max() < 2e-3
    assert r.stats["gpu_extinction_builds"] == 1
    assert r.stats[f"gpu_{light_cache}_builds"] == (1 if model == "ao" else 2)


# -- PCG ------------------------------------------------------------------------------------

def _poisson_domain(shape=(14, 19, 23), outside="air"):
    from fieldray import poisson

    t = np.full(shape, poisson.FLUID, np.int8)
    t[..., 4:9, 6:11] = poisson.SOLID
    return poisson.Domain(t, spacing=(1.0, 0.8, 1.3)[: len(shape)][::-1], outside=outside)


def _rhs(shape):
    return np.random.default_rng(5).standard_normal(shape)


def test_gpu_solver_options_are_checked():
    from fieldray import poisson

    dom = _poisson_domain((6, 7, 8))
    b = _rhs(dom.shape)
    with pytest.raises(ValueError, match="dtype: the GPU solver works in float32"):
        poisson.solve(b, dom, dtype=np.float64, device="gpu")
    with pytest.raises(ValueError, match="precond: the GPU solver takes none, jacobi, ip, mg"):
        poisson.solve(b, dom, precond="ssor", dtype=np.float32, device="gpu")
    with pytest.warns(RuntimeWarning, match="float64 solve with precond='ip' runs on the CPU"):
        x, info = poisson.solve(b, dom, device="auto")
    assert info.dtype == "float64" and info.converged


@needs_gpu
@pytest.mark.parametrize("shape", [(14, 19, 23), (31, 40)])
@pytest.mark.parametrize("precond", ["none", "jacobi", "ip", "mg"])
def test_gpu_pcg_is_the_cpu_float32_pcg(shape, precond):
    from fieldray import poisson

    dom = _poisson_domain(shape)
    b = _rhs(shape)
    xc, ic = poisson.solve(b, dom, precond=precond, dtype=np.float32, rtol=1e-5)
    # (float32 is the GPU's default dtype.)
    xg, ig = poisson.solve(b, dom, precond=precond, rtol=1e-5, device="gpu")
    assert xg.dtype == np.float32
    assert ic.converged and ig.converged and ig.reason == ic.reason
    assert abs(ig.iterations - ic.iterations) <= 1  # summation order differs
    assert ig.true_residual <= ig.tolerance  # checked in float64, as on the CPU
    k = min(ic.iterations, ig.iterations, 12)
    np.testing.assert_allclose(ig.residuals[:k], ic.residuals[:k], rtol=1e-4)
    assert xg.dtype == np.float32
    assert np.abs(xg - xc).max() <= 1e-3 * np.abs(xc).max()
    # And against float64: the solution is right, not just equally wrong.
    x64, _ = poisson.solve(b, dom, precond=precond, rtol=1e-8)
    assert np.abs(xg - x64).max() <= 1e-3 * np.abs(x64).max()


@needs_gpu
def test_gpu_pcg_refuses_floating_regions_and_auto_uses_the_cpu():
    from fieldray import poisson

    dom = _poisson_domain((8, 9, 10), outside="solid")  # no Dirichlet contact: singular
    b = _rhs(dom.shape)
    with pytest.raises(ValueError, match="domain: 1 region.*floating"):
        poisson.solve(b, dom, dtype=np.float32, device="gpu")
    with pytest.warns(RuntimeWarning, match="floating regions runs on the CPU"):
        x, info = poisson.solve(b, dom, dtype=np.float32, device="auto")
    assert info.converged


# -- tomography projector ------------------------------------------------------------------

def _views(n=6):
    out = []
    for k in range(n):
        a = 0.5 * k + 0.2
        out.append(((np.cos(a), np.sin(a), 0.25 * (k - 2.5)), (0.0, 0.0, 1.0)))
    return out


@needs_gpu
@pytest.mark.parametrize("distance", [None, 50.0])
def test_gpu_projector_is_the_cpu_projector(distance):
    from fieldray import tomo

    shape, image = (9, 12, 14), (13, 16)
    cpu = tomo.Projector(shape, _views(), image, 0.9, distance=distance)
    g = tomo.Projector(shape, _views(), image, 0.9, distance=distance, device="gpu")
    rng = np.random.default_rng(2)
    for x in (rng.random(shape, np.float32), rng.random((*shape, 3), np.float32)):
        a, b = cpu.forward(x), g.forward(x)
        assert a.shape == b.shape and np.abs(a).max() > 1
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-5 * np.abs(a).max())
        y = rng.standard_normal(a.shape).astype(np.float32)
        at, bt = cpu.adjoint(y), g.adjoint(y)
        np.testing.assert_allclose(bt, at, rtol=0, atol=1e-5 * np.abs(at).max())
        # <Mx, y> = <x, Mᵀy> on the GPU's own results.
        lhs = float(np.dot(b.ravel().astype(np.float64), y.ravel()))
        rhs = float(np.dot(x.ravel().astype(np.float64), bt.ravel()))
        assert abs(lhs - rhs) <= 1e-6 * float(np.abs(b.ravel() * y.ravel()).sum())


@needs_gpu
def test_gpu_projector_axis_views_take_the_3d_path_and_auto_keeps_slices():
    from fieldray import tomo

    shape, image = (8, 10, 12), (8, 12)
    views = [((np.cos(a), np.sin(a), 0.0), (0.0, 0.0, 1.0)) for a in (0.0, 0.7, 1.9)]
    cpu = tomo.Projector(shape, views, image)
    assert cpu.slice_axis == "z"
    g = tomo.Projector(shape, views, image, device="gpu")
    x = np.random.default_rng(3).random(shape, np.float32)
    np.testing.assert_allclose(g.forward(x), cpu.forward(x), atol=2e-5 * cpu.forward(x).max())
    assert tomo.Projector(shape, views, image, device="auto").device == "cpu"
    assert tomo.Projector(shape, _views(), (8, 12), device="auto").device == "gpu"
    # reconstruct with a GPU projector iterates on the GPU (the 3D path),
    # not the CPU's slices: the device asked for is the device used.
    assert isinstance(tomo._operator(g, None), tomo._VolumeOperator)
    assert not isinstance(tomo._operator(cpu, None), tomo._VolumeOperator)
    assert not isinstance(tomo._operator(g, True), tomo._VolumeOperator)


@needs_gpu
def test_reconstruct_with_a_gpu_projector_is_the_cpu_reconstruction():
    from fieldray import tomo

    shape, image = (8, 9, 10), (10, 11)
    truth = np.zeros(shape, np.float32)
    truth[2:6, 3:7, 3:8] = 1.0
    cpu = tomo.Projector(shape, _views(5), image)
    g = tomo.Projector(shape, _views(5), image, device="gpu")
    b = cpu.forward(truth)
    xc, _ = tomo.reconstruct(b, cpu, iterations=15, lipschitz=1000.0)
    xg, _ = tomo.reconstruct(b, g, iterations=15, lipschitz=1000.0)
    assert np.abs(xc - truth).mean() < np.abs(truth).mean()  # it reconstructs something
    np.testing.assert_allclose(xg, xc, atol=1e-4 * np.abs(xc).max())


@needs_gpu
def test_cli_render_on_the_gpu(tmp_path):
    from PIL import Image

    from fieldray.cli import main

    for device in ("cpu", "gpu"):
        assert main(["render", "dataset:marschner_lobb:32", "-o", str(tmp_path / f"{device}.png"),
                     "--size", "48x40", "--shading", "--device", device, "-q"]) == 0
    a = np.asarray(Image.open(tmp_path / "cpu.png"), np.int16)
    b = np.asarray(Image.open(tmp_path / "gpu.png"), np.int16)
    assert a.shape == b.shape and a.shape[:2] == (40, 48) and a.max() > 50
    assert np.abs(a - b).max() <= 2  # 8-bit sRGB of images 2e-3 apart


@needs_gpu
@pytest.mark.parametrize("model", ["ea", "shadow", "ao", "ambient"])
def test_a_light_shining_at_the_eye_gives_no_nan(model):
    # An orthographic view along -y with the light travelling toward the
    # eye: the half vector of every pixel is zero (normalize() gave NaN).
    n = 16
    vol = fr.Volume(_ball(n))
    c = (n - 1) / 2
    cam = fr.Camera((c, -40.0, c), (c, c, c), up=(0, 0, 1), orthographic=True,
                    ortho_height=float(n))
    r = fr.Renderer(vol, "bands", model=model, shading=True, radius=2.0,
                    lights=[fr.DirectionalLight((0.0, -1.0, 0.0))])
    cpu = r.render(cam, (24, 24))  # (render checks that the image is finite)
    g = r.render(cam, (24, 24), device="gpu")
    assert np.isfinite(g).all() and cpu[..., 3].max() > 0.3
    assert np.abs(g - cpu).max() < 2e-3


@needs_gpu
def test_cli_poisson_and_nebula_on_the_gpu(tmp_path, capsys):
    from PIL import Image

    from fieldray.cli import main

    # poisson: float32 and its tolerance by default on the GPU; the
    # preconditioners it lacks are refused (gpu) or fall back (auto).
    assert main(["poisson", "--size", "16", "--precond", "ip,mg", "--device", "gpu"]) == 0
    out = capsys.readouterr().out
    assert out.count("converged") == 2, out
    assert main(["poisson", "--size", "16", "--precond", "ssor", "--device", "gpu"]) == 2
    assert "--precond: the GPU solver takes" in capsys.readouterr().err
    assert main(["poisson", "--size", "16", "--precond", "all", "--device", "gpu"]) == 0
    assert capsys.readouterr().out.count("converged") == 4  # none, jacobi, ip, mg
    assert main(["poisson", "--size", "16", "--dtype", "float64", "--device", "gpu"]) == 2
    captured = capsys.readouterr()
    assert "--dtype: the GPU solver works in float32" in captured.err and not captured.out
    assert main(["poisson", "--size", "16", "--precond", "ssor", "--device", "auto"]) == 0
    captured = capsys.readouterr()
    assert "converged" in captured.out and "runs on the CPU" in captured.err
    # nebula: a spherical reconstruction (the 3D projector) on the GPU is
    # the CPU's to float32 rounding.
    y, x = np.mgrid[0:24, 0:24].astype(np.float32)
    img = np.exp(-((x - 11.5) ** 2 + (y - 11.5) ** 2) / 30.0)
    Image.fromarray((img / img.max() * 255).astype(np.uint8)).save(tmp_path / "n.png")
    for device in ("cpu", "gpu"):
        assert main(["nebula", str(tmp_path / "n.png"), "-o", str(tmp_path / f"{device}.npy"),
                     "--symmetry", "spherical", "--views", "6", "--iterations", "5",
                     "--star-mask", "off", "--device", device, "-q"]) == 0
    a, b = np.load(tmp_path / "cpu.npy"), np.load(tmp_path / "gpu.npy")
    assert a.shape == b.shape and a.max() > 0
    assert np.abs(a - b).max() < 1e-3 * a.max()


@needs_gpu
def test_viewer_frames_on_the_gpu():
    from fieldray.viewer.area import ViewArea

    vol = fr.Volume(_ball(20))
    cpu = ViewArea(vol, "bands").render((40, 32))
    g = ViewArea(vol, "bands", device="gpu").render((40, 32))
    assert cpu[..., 3].max() > 0.3
    assert np.abs(g - cpu).max() < 2e-3


@needs_gpu
def test_gpu_pcg_callback_sees_every_iteration_and_can_stop():
    from fieldray import poisson

    dom = _poisson_domain((10, 12, 14))
    b = _rhs(dom.shape)
    seen = []
    x, info = poisson.solve(b, dom, dtype=np.float32, device="gpu",
                            callback=lambda k, res: seen.append((k, res)) or k < 4)
    assert [k for k, _ in seen] == [1, 2, 3, 4]
    assert info.iterations == 4 and not info.converged
    full, finfo = poisson.solve(b, dom, dtype=np.float32, device="gpu")
    np.testing.assert_array_equal(info.residuals, finfo.residuals[:5])



def test_viewer_state_round_trips_with_a_device():
    from fieldray.viewer.area import ViewArea

    a = ViewArea(fr.Volume(_ball(8)), "bands", device="cpu")
    b = ViewArea(fr.Volume(_ball(8)), "bands", device="auto")
    b.restore(a.state())
    assert b.device == "auto" and "device" not in a.state().get("options", {})


@needs_gpu
def test_auto_with_more_lights_than_the_gpu_takes_uses_the_cpu():
    lights = [fr.DirectionalLight((1.0, 0.1 * k, -0.5)) for k in range(9)]
    r = fr.Renderer(_ball(12), "bands", shading=True, lights=lights)
    with pytest.warns(RuntimeWarning, match="more than 8 lights") as caught:
        a = r.render(size=(16, 16), device="auto")
    assert caught[0].filename == __file__  # the notice points at the caller's line
    np.testing.assert_array_equal(a, r.render(size=(16, 16)))


@needs_gpu
def test_gpu_preintegrated_segments_longer_than_a_block_are_not_skipped():
    # A narrow band between empty blocks, crossed by 20-voxel segments
    # whose ends both lie in empty blocks.
    n = 48
    x = np.broadcast_to(np.linspace(0.0, 1.0, n, dtype=np.float32), (n, n, n)).copy()
    tf = fr.TransferFunction([(0.0, 1, 1, 1, 0.0), (0.565, 1, 1, 1, 0.0),
                              (0.57, 1, 0.5, 0.2, 50.0), (0.575, 1, 1, 1, 0.0),
                              (1.0, 1, 1, 1, 0.0)])
    c = (n - 1) / 2
    cam = fr.Camera((-60.0, c + 0.3, c + 0.2), (c, c, c), up=(0, 0, 1), orthographic=True,
                    ortho_height=20.0)
    r = fr.Renderer(x, tf, preintegrated=True, step=20.0)
    cpu = r.render(cam, (8, 8))
    assert cpu[..., 3].min() > 0.5
    np.testing.assert_allclose(r.render(cam, (8, 8), device="gpu"), cpu, atol=2e-3)


def test_auto_falls_back_when_the_gpu_fails_and_gpu_reraises():
    calls = []

    def work(device):
        calls.append(device)
        if device == "gpu":
            raise gpu.GpuError("out of memory")
        return device

    with pytest.warns(RuntimeWarning, match="the GPU failed \\(out of memory\\); solving on"):
        assert gpu.run("gpu", True, "solving", work) == ("cpu", "cpu")
    with pytest.raises(gpu.GpuError, match="out of memory"):
        gpu.run("gpu", False, "solving", work)
    assert calls == ["gpu", "cpu", "gpu"]
