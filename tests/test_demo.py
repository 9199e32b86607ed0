"""The demo's figure building (fieldray.demo)."""

from __future__ import annotations

import numpy as np

from fieldray.demo import label_font, labelled_strip


def _ink_width(img) -> int:
    """From the first to the last column the label's light text touches."""
    cols = np.flatnonzero(img[..., :3].max(axis=(0, 2)) > 0.2)
    return int(cols[-1] - cols[0] + 1)


def test_labels_scale_with_the_tile_and_keep_their_spaces():
    small, large = label_font(128), label_font(1024)
    assert large.getlength("ambient occlusion") > 3 * small.getlength("ambient occlusion")
    # A space has width (it vanished with the fixed 10 px font at 512 px tiles).
    f = label_font(512)
    assert f.getlength("ambient occlusion") > f.getlength("ambientocclusion") + 2
    black = np.zeros((512, 512, 4), np.float32)
    narrow = _ink_width(labelled_strip([(black, "ab")]))
    wide = _ink_width(labelled_strip([(black, "a b")]))
    assert wide > narrow + 3
