"""fieldray: compute and visualize scalar fields on uniform grids.

Volumes are NumPy arrays indexed ``[z, y, x]`` with ``spacing = (sx, sy, sz)``
and ``origin = (ox, oy, oz)`` in world units; render parameters such as
``step`` are in voxels. See the README for a tour.
"""

import os as _os

# rayon's global pool reads RAYON_NUM_THREADS on first use; FIELDRAY_THREADS is ours.
if "FIELDRAY_THREADS" in _os.environ and "RAYON_NUM_THREADS" not in _os.environ:
    _os.environ["RAYON_NUM_THREADS"] = _os.environ["FIELDRAY_THREADS"]

from . import ambient, datasets, gpu  # noqa: E402
from ._native import __version__, cpu_paths  # noqa: E402
from .camera import Camera  # noqa: E402
from .image import save_animation, save_image, to_srgb8, tone_map  # noqa: E402
from .io import FormatError, load, save  # noqa: E402
from .render import DirectionalLight, PointLight, Renderer, Shading, render  # noqa: E402
from .transfer import TransferFunction  # noqa: E402
from .volume import Volume  # noqa: E402


def view(volume, tf="bands", **kwargs):
    """Explore ``volume`` in the browser (``fieldray view``); in a notebook,
    inline. See :func:`fieldray.viewer.view`."""
    from .viewer import view as _view

    return _view(volume, tf, **kwargs)


__all__ = [
    "Camera",
    "DirectionalLight",
    "FormatError",
    "PointLight",
    "Renderer",
    "Shading",
    "TransferFunction",
    "Volume",
    "__version__",
    "cpu_paths",
    "ambient",
    "datasets",
    "gpu",
    "load",
    "render",
    "save",
    "save_animation",
    "save_image",
    "to_srgb8",
    "tone_map",
    "view",
]
