"""Thin slivers of background between regions: built as the spec says (grey 0), and warned of."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from stiacciato import pipeline
from stiacciato.cli import main
from stiacciato.scene import slivers
from conftest import poly, write_job
from test_review_refusals import BASE     # V = (300, 100), main = true on 'floor'

TOML = BASE + """[regions.temple]
type = "frontal"
on = "floor"
[regions.houses]
type = "frontal"
on = "floor"
"""


def scene(tmp_path, temple_x1: int, houses_x0: int, floor_y1: int = 399):
    """A 600x400 job: the floor below row 200, the temple left and the houses right above it."""
    shapes = [poly("floor", [[0, 200], [599, floor_y1]], "rectangle"),
              poly("temple", [[0, 0], [temple_x1, 199]], "rectangle"),
              poly("houses", [[houses_x0, 0], [599, 199]], "rectangle")]
    return write_job(tmp_path / "job", TOML, shapes)


def test_a_2_px_gap_between_two_regions_is_warned_naming_both(tmp_path):
    root = scene(tmp_path, 298, 301)        # columns 299 and 300 are background, rows 0..199
    result = pipeline.build(root, until="heightmap")
    w = ("background sliver 2 px wide and 200 px long between 'houses' and 'temple' at (299, 99) "
         "(x 299..300, y 0..199): a slot down to the base in the relief; close the gap or draw a "
         "region over it")
    assert result.report["warnings"] == [w]      # not the floor across its end, nor the frame
    report = json.loads((root / "out" / "report.json").read_text())
    assert report["warnings"] == [w]
    g = np.load(root / "out" / "heightmap.npy")  # the spec's heightmap: the slot stays 0
    assert report["background_pixels"] == 400 and np.all(g[0:200, 299:301] == 0.0)
    assert np.all(g[0:200, 298] > 0) and np.all(g[0:200, 301] > 0)
    for cmd in ("build", "check"):
        r = CliRunner().invoke(main, [cmd, str(root)] + (["--until", "heightmap", "--force"]
                                                         if cmd == "build" else []))
        assert r.exit_code == 0 and f"  warning: {w}" in r.output, r.output


@pytest.mark.parametrize("temple_x1, houses_x0", [(294, 305), (299, 300)],
                         ids=["10 px apart", "touching"])
def test_a_wide_gap_or_none_says_nothing(tmp_path, temple_x1, houses_x0):
    result = pipeline.build(scene(tmp_path, temple_x1, houses_x0), until="heightmap")
    assert result.report["background_pixels"] == 200 * (houses_x0 - temple_x1 - 1)
    assert result.report["warnings"] == []


def test_a_region_stopping_2_px_short_of_the_frame_is_warned_naming_the_frame(tmp_path):
    """Against the frame the sliver has one wall, but it is still a groove to the base along
    the relief's edge (and a slot once the relief is framed): warned, naming the frame last."""
    result = pipeline.build(scene(tmp_path, 299, 300, floor_y1=397), until="heightmap")
    assert result.report["warnings"] == [
        "background sliver 2 px wide and 600 px long between 'floor' and the frame at (299, 398) "
        "(x 0..599, y 398..399): a groove down to the base along the relief's edge; draw the "
        "region out to the picture's edge or a region over it"]


def _labels(gaps: list[tuple[int, int]], width: int = 1) -> np.ndarray:
    """Region 1 everywhere but `width`-px vertical gaps (column, length) from row 5 down."""
    labels = np.ones((200, 300), np.int32)
    for x, length in gaps:
        labels[5:5 + length, x:x + width] = 0
    return labels


def test_the_longest_are_listed_and_the_rest_counted():
    gaps = [(10 + 20 * i, 30 + 10 * i) for i in range(12)]      # 30..140 px long, 1 px wide
    lines = slivers.warnings(_labels(gaps), ["wall"])
    assert len(lines) == slivers.SLIVERS_LISTED + 1
    assert lines[0].startswith("background sliver 1 px wide and 140 px long along 'wall' at "
                               "(230, 74) (x 230..230, y 5..144): a slot")
    assert lines[9].startswith("background sliver 1 px wide and 50 px long along 'wall'")
    assert lines[-1] == "and 2 more background slivers (up to 3 px wide, at least 20 px long)"


@pytest.mark.parametrize("width, length, found", [
    (3, 40, [(3, 40)]), (4, 40, []), (1, slivers.SLIVER_MIN_LENGTH_PX, [(1, 20)]),
    (1, slivers.SLIVER_MIN_LENGTH_PX - 1, [])])
def test_width_and_length_thresholds(width, length, found):
    got = slivers.find(_labels([(100, length)], width), ["wall"])
    assert [(s["width_px"], s["length_px"]) for s in got] == found


def test_the_opening_is_the_union_of_the_discs_that_fit():
    """cv2 does not reflect the kernel when dilating; an even disc's opening must still be the
    union of every placement inside the mask (outside the array counts as outside the mask)."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        mask = (rng.random((18, 22)) < 0.7).astype(np.uint8)
        for d in (2, 3, 4, 5):
            disc = slivers._disc(d).astype(bool)
            want = np.zeros(mask.shape, bool)
            for i in range(mask.shape[0] - d + 1):
                for j in range(mask.shape[1] - d + 1):
                    if mask[i:i + d, j:j + d][disc].all():
                        want[i:i + d, j:j + d] |= disc
            assert np.array_equal(slivers.opening(mask, d).astype(bool), want), d
