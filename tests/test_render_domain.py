"""``domain=``: a window of a volume rendered with the whole volume's sample
lattice gives the whole volume's pixels wherever the window holds every
sample (the basis of sort-first rendering over bricks)."""

import numpy as np
import pytest

import fieldray as fr


def _window(v, i0, i1, j0, j1):
    a = v.array[:, j0:j1 + 1, i0:i1 + 1]
    origin = tuple(np.add(v.origin, np.multiply(v.spacing, (i0, j0, 0))))
    return fr.Volume(np.ascontiguousarray(a), v.spacing, origin)


@pytest.mark.parametrize("model, extra", [
    ("ea", {}), ("ea", {"preintegrated": True}), ("ea", {"shading": True}),
    ("ea", {"jitter": True, "seed": 3}), ("interval", {}),
])
def test_window_with_domain_equals_whole_volume(model, extra):
    v = fr.datasets.marschner_lobb(48)
    tf = fr.TransferFunction.preset("bands").resolve(v)
    c = v.center
    # Looking down z: the centre block of pixels sees only the window's columns.
    cam = fr.Camera(eye=(c[0] + 0.01, c[1] - 0.02, c[2] + 6), target=c, up=(0, 1, 0), fov=12)
    sub = _window(v, 12, 36, 6, 30)
    full = fr.Renderer(v, tf).render(cam, (96, 96), model=model, **extra)
    win = fr.Renderer(sub, tf).render(cam, (96, 96), domain=v, model=model, **extra)
    centre = (slice(36, 60), slice(36, 60))
    assert full[centre][..., 3].min() > 0.05  # the block sees the volume
    if model == "ea":  # the same numbers: bit for bit
        assert np.array_equal(full[centre], win[centre])
    else:  # the window's blocks (offset 12, 6) are not the whole grid's
        assert np.abs(full[centre] - win[centre]).max() <= 1e-5


def test_domain_keeps_the_lattice_of_the_whole_volume():
    # Empty top layers cut off the window: its rays enter lower, but with the
    # domain their samples stay where the whole volume's are.
    v = fr.datasets.marschner_lobb(48)
    a = v.array.copy()
    a[-7:] = a.min()
    v = fr.Volume(a, v.spacing, v.origin)
    tf = fr.TransferFunction.preset("bands").resolve(v)
    assert tf.evaluate(a.min())[1] == 0  # the cut-off layers are invisible
    sub = fr.Volume(np.ascontiguousarray(a[:-4]), v.spacing, v.origin)
    c = v.center
    cam = fr.Camera(eye=(c[0] + 0.01, c[1] - 0.02, c[2] + 6), target=c, up=(0, 1, 0), fov=12)
    full = fr.Renderer(v, tf).render(cam, (64, 64), step=0.7)
    win = fr.Renderer(sub, tf).render(cam, (64, 64), step=0.7, domain=v)
    off = fr.Renderer(sub, tf).render(cam, (64, 64), step=0.7)
    assert np.array_equal(full, win)
    assert np.abs(full - off).max() > 1e-3


def test_domain_is_checked():
    v = fr.datasets.marschner_lobb(16)
    r = fr.Renderer(v)
    with pytest.raises(TypeError, match="domain"):
        r.render(size=(8, 8), domain=(1, 2))
    with pytest.raises(ValueError, match="domain"):  # not inside the whole volume
        r.render(size=(8, 8), domain=((0, 0, 0), (8, 8, 8)))
    with pytest.raises(ValueError, match="domain"):  # off the whole volume's grid
        r.render(size=(8, 8), domain=((0.5, 0, 0), (32, 32, 32)))
    big = fr.Volume(np.zeros((16, 16, 32), np.float32))
    # The ao and ambient caches average across a window's faces (the shadow
    # model's cache over a window is the whole volume's: hybrid shadows).
    for model in ("ao", "ambient"):
        with pytest.raises(ValueError, match="ao and ambient"):
            fr.Renderer(fr.Volume(v.array[:, :, :8].copy())).render(
                size=(8, 8), model=model, domain=big)
