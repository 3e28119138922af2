"""The simulated cut's reach figures, against answers known from the geometry of a 3 mm ball.

A ball of radius R with its tip at t leaves t + p(r) at r from its axis, p(r) = R - sqrt(R^2 -
r^2) (`ball_rise`). What no path of the ball can reach is the opening of the target by it; what
the finish leaves above that is the scallop between its scan lines.
"""

from __future__ import annotations

import numpy as np
import pytest

from stiacciato.fab import simulate, toolpath
from fab_helpers import ball_rise, cnc, grooves, relief, tool

MM = 0.1
NEAR = 0.1          # the report's "within" threshold, mm


def run(rel, stepover=None):
    c = cnc(tool("ball", 3.0))                      # finish only: no roughing pass
    tp = toolpath.plan(rel, c, toolpath.Settings(stepover_mm=stepover))
    assert [p.role for p in tp.passes] == ["finish"]
    return tp, simulate.simulate(rel, tp, c.tolerance_mm).report


def test_unreachable_is_every_pixel_the_ball_cannot_enter_to_the_threshold():
    """Three grooves the length of a plate, 3 mm ball, 0.1 mm a pixel.

    A slot 10 px (1 mm) wide and 2 mm deep: the ball's tip descends only p(0.5 mm) = 0.086 mm
    into it (its nearest plate pixel is 5 px from any slot pixel), so all of it is out of
    reach. Two grooves 9 px wide: at the middle column the ball's tip, and so its reach, is
    p(0.5) below the plate (the walls' pixels are 5 px away), one column aside p(0.5) - p(0.1)
    below it, 0.003 mm less deep. Cut p(0.5) + 0.0995 mm deep, the middle column is within
    0.1 mm of the reach and only the 8 others are unreachable; cut p(0.5) + 0.1005 mm deep, all
    9 are. Reach raised or lowered by 0.001 mm, or the threshold moved as much, flips a
    middle column."""
    rows = 40
    deep = float(ball_rise(0.5))
    rel, where = grooves((10, 9, 9), (2.0, deep + NEAR - 0.0005, deep + NEAR + 0.0005),
                         MM, rows)
    _, rep = run(rel)
    unreachable = rows * (10 + 8 + 9)
    assert rep["unreachable_area_mm2"] == round(unreachable * MM * MM, 1) == 10.8
    assert rep["unreachable_share"] == round(unreachable / rel.z.size, 4)


def tilted_plane(rows: int, cols: int, rise_px: float) -> np.ndarray:
    """Work Z of a plane rising `rise_px` mm a pixel along x to the stock top at its last
    column (float64, as the geometry has it)."""
    return -rise_px * (cols - 1 - np.arange(cols, dtype=np.float64))[None, :].repeat(rows, 0)


def zigzag_left(plane: np.ndarray, lines: np.ndarray, radius: float = 1.5) -> np.ndarray:
    """What a ball leaves of the stock (Z 0 at the top) riding on a tilted plane along the
    rows `lines`, stepping between them along the relief's side (the right after line 0, then
    alternately left and right), its tip on the plane where it goes: the lowest of its
    surface over every place the tip visits, by brute force over those places."""
    rows, cols = plane.shape
    tips = np.full(plane.shape, np.inf)
    tips[lines] = plane[lines]
    for k, (a, b) in enumerate(zip(lines[:-1], lines[1:])):
        e = cols - 1 if k % 2 == 0 else 0
        tips[a: b + 1, e] = plane[a: b + 1, e]
    rr, cc = np.nonzero(np.isfinite(tips))
    ii, jj = np.mgrid[0:rows, 0:cols]
    left = np.zeros(plane.shape)
    for r, c in zip(rr, cc):
        d = np.hypot(ii - r, jj - c) * MM
        inside = d <= radius + 1e-9
        np.minimum(left, np.where(inside, tips[r, c] + ball_rise(np.minimum(d, radius), radius),
                                  np.inf), out=left)
    return left


@pytest.mark.parametrize("stepover, step_px, deepest", [(0.7, 7, 0.3), (1.3, 13, 0.6)])
def test_left_by_stepover_is_the_scallop_between_scan_lines(stepover, step_px, deepest):
    """A plane rising 0.003 mm a pixel (slope 0.03): gentler than the ball's p(0.1 mm) / 0.1 mm
    = 0.033, so the ball's tip rests on it at every pixel and reaches all of it (nothing
    unreachable), and beside a scan line the ball's lowest point is straight across: the
    scallop at d from the nearest line is p(d), largest d px from both lines half a step-over
    apart (0.3 mm: 0.0303 mm; 0.6 mm: 0.1252 mm, the one case beyond the 0.1 mm threshold).
    The share beyond 0.1 mm is counted on the zigzag the planner makes: lines every step-over
    in whole pixels from row 0 plus the last row, the steps between them along the sides."""
    rows, cols, rise = 40, 120, 0.003
    plane = tilted_plane(rows, cols, rise)
    rel = relief((plane + 3.0).astype(np.float32), MM, 2.0)
    tp, rep = run(rel, stepover)
    assert rep["unreachable_share"] == 0 and rep["unreachable_area_mm2"] == 0
    # the planner's scan lines: every step_px rows from 0, and the last row
    lines = np.unique(np.append(np.arange(0, rows, step_px), rows - 1))
    ys = np.unique(np.round(tp.passes[0].runs[0][:, 1], 3))
    assert np.array_equal(ys, np.round((rows - 1 - lines[::-1]) * MM, 3))
    assert rep["left_by_stepover_max_mm"] == round(float(ball_rise(deepest)), 4)
    left = zigzag_left(plane, lines)
    assert rep["left_by_stepover_share"] == round(float(np.mean(left - plane > NEAR)), 5)
    if deepest > 0.5:
        assert rep["left_by_stepover_share"] > 0.1      # the rows farthest from the lines
