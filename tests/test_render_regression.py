"""Images are unchanged against the renderer before the render core was
restructured (every model and interval reconstruction; the reference images
were made by ``tests/render_scenes.py`` at commit e108e8f)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from render_scenes import render_all

REFERENCE = Path(__file__).parent / "data" / "render_regression.npz"

# The packets and the portable path agree to 2e-5 (the packet test in the
# core); the reference was made with the packets on an AVX2 CPU.
ATOL = 5e-5

# Changed on purpose since the reference: ambient occlusion with shading was
# lit only by k_a (its lights were dropped); it now has full Blinn-Phong.
CHANGED = {"ao_shaded"}


@pytest.fixture(scope="module")
def images():
    return render_all()


def test_every_reference_scene_is_rendered(images):
    ref = np.load(REFERENCE)
    assert set(ref.files) - CHANGED == set(images) - CHANGED
    assert len(ref.files) >= 14


@pytest.mark.parametrize("name", sorted(np.load(REFERENCE).files))
def test_images_match_the_previous_renderer(images, name):
    ref = np.load(REFERENCE)[name]
    got = images[name]
    assert got.shape == ref.shape
    assert ref[..., 3].max() > 0.05, "the scene shows something"
    np.testing.assert_allclose(got, ref, rtol=0, atol=ATOL, err_msg=name)
