"""out/preview.png's layout: the caption in the corner under the side profile is whole."""

import numpy as np

from stiacciato.relief import preview


def test_the_caption_is_not_cut_off_when_the_middle_row_is_low():
    # a School of Athens job: walls near the base at the horizon (the mid row), figures high
    # below it; the mid section's strip was as tall as the mid row's highest point (4 px here)
    # and cut the caption "side profile, / mid section / z x…" off at the picture's edge
    z = np.full((300, 400), 3.0, np.float32)
    z[200:280, 100:300] = 13.0
    img = preview.render(z, 0.5)
    h, w, gap = 300, 400, 8
    corner = img[h + gap:, w + gap:]
    side_width = img.shape[1] - (w + gap)
    assert corner.shape == (side_width, side_width)          # both strips equally tall
    assert side_width == int(np.ceil(13.0 / 0.5 * (120 / 26.0))) + 4 == 124
    ink = corner < 1.0
    rows = np.flatnonzero(ink.any(axis=1))
    assert rows.size and 40 < rows.max() < corner.shape[0] - 4   # three lines, the last whole
    # the mid section itself still shows the mid row's height (3 mm x 4.6 = 14 px of dark)
    front = img[h + gap:, :w]
    assert (front[:, 0] < 1.0).sum() == int(np.ceil(3.0 / 0.5 * 120 / 26.0))
