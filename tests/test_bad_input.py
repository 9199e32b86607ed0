"""Bad input gets a clear exception naming the argument; never a crash or a
silently wrong image."""

import numpy as np
import pytest

import fieldray as fr


@pytest.fixture
def vol():
    return fr.datasets.hydrogen(12)


@pytest.mark.parametrize("array, exc, match", [
    (np.zeros((4, 4)), ValueError, "^array: expected a 3-D"),
    (np.zeros((2, 3, 4, 5)), ValueError, "^array: expected a 3-D"),
    (np.zeros((0, 4, 4)), ValueError, "^array: expected at least 2"),
    (np.zeros((1, 4, 4)), ValueError, "^array: expected at least 2"),
    (np.array([[["a", "b"], ["c", "d"]]] * 2), TypeError, "^array: expected a numeric"),
    (np.zeros((3, 3, 3), bool), TypeError, "^array: expected a numeric"),
    (np.full((3, 3, 3), np.inf, np.float32), ValueError, "^array: expected finite"),
    (np.full((3, 3, 3), 1e300), ValueError, "^array: values overflow"),
])
def test_bad_arrays(array, exc, match):
    with pytest.raises(exc, match=match):
        fr.Volume(array)


@pytest.mark.parametrize("spacing", [(1, 0, 1), (1, -1, 1), (1, np.nan, 1), (1, 2), "abc"])
def test_bad_spacing(spacing):
    with pytest.raises((ValueError, TypeError), match="spacing"):
        fr.Volume(np.zeros((3, 3, 3), np.uint8), spacing=spacing)


def test_bad_origin():
    with pytest.raises(ValueError, match="origin"):
        fr.Volume(np.zeros((3, 3, 3), np.uint8), origin=(0, np.inf, 0))


def test_non_native_dtypes_are_converted_once_and_native_ones_are_not_copied():
    a = np.arange(27, dtype=np.int16).reshape(3, 3, 3)
    v = fr.Volume(a)
    assert v.dtype == np.float32
    b = np.zeros((3, 3, 3), np.uint16)
    assert np.shares_memory(fr.Volume(b).array, b)
    big = np.zeros((3, 3, 3), ">u2")
    assert fr.Volume(big).dtype == np.uint16
    strided = np.zeros((6, 6, 6), np.uint8)[::2, ::2, ::2]
    assert fr.Volume(strided).array.flags.c_contiguous


@pytest.mark.parametrize("points, match", [
    ([], "^points: expected a sequence"),
    ([(0, 1, 1, 1)], "^points: expected a sequence"),
    ([(0, 1, 1, 1, -1)], "^points: expected sigma_t >= 0"),
    ([(1, 1, 1, 1, 1), (0, 1, 1, 1, 1)], "^points: .*non-decreasing"),
    ([(0, 1, np.nan, 1, 1)], "^points: expected finite"),
    ([(0, -1, 1, 1, 1)], "^points: expected colours >= 0"),
    ("nonsense", "^points: expected a sequence"),
])
def test_bad_transfer_functions(points, match):
    with pytest.raises(ValueError, match=match):
        fr.TransferFunction.from_points(points)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match="^preset: unknown name 'nope'.*bands"):
        fr.TransferFunction.preset("nope")


def test_bad_json_transfer_function(tmp_path):
    p = tmp_path / "tf.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="tf.json: not valid JSON"):
        fr.TransferFunction.load(p)
    p.write_text('{"colors": []}')
    with pytest.raises(ValueError, match="tf.json: .*'points'"):
        fr.TransferFunction.load(p)


@pytest.mark.parametrize("kwargs, match", [
    ({"step": 0}, "step"),
    ({"step": -1}, "step"),
    ({"step": float("nan")}, "step"),
    ({"early_termination": 0}, "early_termination"),
    ({"background": (0, 0, 0, 2)}, "background"),
    ({"background": "no-such-colour"}, "background"),
    ({"shading": "yes"}, "shading"),
    ({"lights": [(0, 0, 1)]}, "lights"),
    ({"shading": fr.Shading(ambient=float("nan"))}, "shading.ambient"),
    ({"size": (0, 10)}, "size"),
    ({"size": "12xq"}, "size"),
    ({"threads": 0}, "threads"),
    ({"no_such_option": 1}, "unknown render option"),
])
def test_bad_render_parameters(vol, kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        fr.render(vol, "fire", **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"eye": (0, 0, 0), "target": (0, 0, 0)}, "target"),
    ({"eye": (0, 0, 5), "target": (0, 0, 0), "up": (0, 0, 1)}, "up"),
    ({"eye": (0, 0, np.nan)}, "eye"),
    ({"eye": (0, 0, 5), "fov": 0}, "fov"),
    ({"eye": (0, 0, 5), "fov": 200}, "fov"),
    ({"eye": (0, 5, 0), "orthographic": True, "ortho_height": -1}, "ortho_height"),
])
def test_bad_cameras(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fr.Camera(**kwargs)


def test_bad_camera_and_volume_arguments(vol):
    with pytest.raises(TypeError, match="camera"):
        fr.render(vol, "fire", camera="front")
    with pytest.raises(TypeError, match="volume"):
        fr.render([1, 2, 3], "fire")
    with pytest.raises(TypeError, match="tf"):
        fr.render(vol, 42)
    with pytest.raises(ValueError, match="elevation"):
        fr.Camera.orbit(vol, elevation=120)


def test_bad_images(tmp_path):
    with pytest.raises(ValueError, match="^img: expected an .height, width"):
        fr.save_image(np.zeros((4, 4)), tmp_path / "a.png")
    with pytest.raises(ValueError, match="^img: expected finite"):
        fr.save_image(np.full((4, 4, 4), np.nan), tmp_path / "a.png")
    with pytest.raises(ValueError, match="^path: unknown image extension"):
        fr.save_image(np.zeros((4, 4, 4)), tmp_path / "a.bmpx")
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_native_layer_rejects_bad_arrays_without_crashing():
    from fieldray import _native

    pts = [[0, 1, 1, 1, 1.0]]
    with pytest.raises(TypeError, match="^volume: .*uint8, uint16 or float32"):
        _native.Renderer(np.zeros((3, 3, 3), np.float64), (1, 1, 1), (0, 0, 0), pts)
    with pytest.raises(ValueError, match="^volume: expected a C-contiguous"):
        _native.Renderer(np.zeros((4, 4, 4), np.uint8)[::2], (1, 1, 1), (0, 0, 0), pts)
    with pytest.raises(ValueError, match="spacing"):
        _native.Renderer(np.zeros((3, 3, 3), np.uint8), (1, 0, 1), (0, 0, 0), pts)
    with pytest.raises(ValueError, match="^volume: expected at least 2"):
        _native.Renderer(np.zeros((1, 3, 3), np.uint8), (1, 1, 1), (0, 0, 0), pts)


def test_a_light_is_checked_where_it_is_made():
    with pytest.raises(ValueError, match="lights.direction"):
        fr.DirectionalLight((0, 0, 0))
    with pytest.raises(ValueError, match="lights.color"):
        fr.PointLight((1, 2, 3), (1, -1, 0))
    with pytest.raises(TypeError, match="lights.position"):
        fr.PointLight("here")
