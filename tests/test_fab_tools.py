"""Tool compensation against analytic tool-tip heights (ball, flat, V) and its dual, the sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stiacciato.fab.tools import BIG, compensate, rings, sweep
from fab_helpers import disk_rects, tool

MM = 0.1


def ball_p(r: float, radius: float) -> float:
    return radius - math.sqrt(radius * radius - r * r)


def test_ball_over_a_single_spike_is_the_sphere_below_it():
    h, radius = 2.0, 1.5
    z = np.zeros((61, 61), np.float32)
    z[30, 30] = h
    tip = compensate(z, tool("ball", 2 * radius), MM)
    for i, j in [(30, 30), (30, 35), (30, 44), (40, 30), (39, 38), (30, 45), (30, 50), (52, 30)]:
        r = math.hypot(i - 30, j - 30) * MM
        want = max(0.0, h - ball_p(r, radius)) if r <= radius + 1e-9 else 0.0
        assert tip[i, j] == pytest.approx(want, abs=1e-5), (i, j)


def test_ball_over_a_step_rolls_down_the_edge():
    hstep, radius = 3.0, 1.5
    z = np.zeros((21, 80), np.float32)
    z[:, 40:] = hstep
    tip = compensate(z, tool("ball", 2 * radius), MM)
    for j in range(20, 80):
        d = (40 - j) * MM            # horizontal distance to the step's top edge
        want = hstep if d <= 0 else (hstep - ball_p(d, radius) if d <= radius + 1e-9 else 0.0)
        assert tip[10, j] == pytest.approx(max(want, 0.0), abs=1e-5), j


def test_flat_and_v_over_a_spike():
    z = np.zeros((41, 41), np.float32)
    z[20, 20] = 1.0
    flat = compensate(z, tool("flat", 2.0), MM)
    assert flat[20, 30] == pytest.approx(1.0) and flat[20, 31] == 0.0   # radius 1 mm = 10 px
    v = compensate(z, tool("v", 2.0, angle=90.0), MM)                   # p(r) = r
    assert v[20, 25] == pytest.approx(0.5, abs=1e-5)
    assert v[27, 20] == pytest.approx(0.3, abs=1e-5)
    assert v[20, 31] == 0.0


def test_the_swept_tool_never_cuts_below_the_surface_it_was_compensated_for():
    rng = np.random.default_rng(1)
    z = rng.random((60, 70)).astype(np.float32) * 2
    for t in (tool("ball", 2.0), tool("flat", 1.0), tool("v", 2.0, angle=60.0)):
        left = sweep(compensate(z, t, MM), t, MM)
        assert (left - z).min() >= -1e-5


def test_tip_half_way_between_pixels_over_a_spike():
    from stiacciato.fab.tools import tip_between

    z = np.zeros((41, 60), np.float32)
    z[20, 30] = 2.0
    radius = 1.5
    cols = np.array([24, 27, 29, 30, 33, 45])
    got = tip_between(z, tool("ball", 2 * radius), MM, np.full(len(cols), 20), cols)
    for c, g in zip(cols, got):
        d = abs(c + 0.5 - 30) * MM
        floor = -ball_p(0.5 * MM, radius)        # the nearest flat samples are half a pixel away
        want = max(floor, 2.0 - ball_p(d, radius)) if d <= radius else floor
        assert g == pytest.approx(want, abs=1e-5), c


def _brute(z: np.ndarray, disk: np.ndarray, dilate: bool) -> np.ndarray:
    """max (min) over the disk's offsets, borders as `compensate` (edge) and `sweep` (BIG) have."""
    w = disk.shape[0] // 2
    pad = np.pad(z, w, mode="edge") if dilate else np.pad(z, w, constant_values=BIG)
    out = np.full(z.shape, -np.inf if dilate else np.inf, np.float32)
    for dy, dx in zip(*np.nonzero(disk)):
        part = pad[dy: dy + z.shape[0], dx: dx + z.shape[1]]
        out = np.maximum(out, part) if dilate else np.minimum(out, part)
    return out


@pytest.mark.parametrize("diameter", [1.0, 1.37, 2.45])
def test_a_flat_tool_is_its_disk_to_the_bit(diameter):
    # the flat tool goes by rectangles (fast on big reliefs): the same set of offsets as its disk
    t = tool("flat", diameter)
    disk = rings(t, MM).kernels[0]
    union = np.zeros_like(disk)
    w = disk.shape[0] // 2
    rects = disk_rects(disk)
    for h, s in rects:
        union[w - h: w + h + 1, w - s: w + s + 1] = 1
    assert np.array_equal(union, disk)
    assert len(rects) == len(set(((disk.sum(axis=1) - 1) // 2).tolist()))
    rng = np.random.default_rng(7)
    z = rng.random((37, 53)).astype(np.float32) * 3
    tips = compensate(z, t, MM)
    assert np.array_equal(tips, _brute(z, disk, True))
    field = np.full((37, 53), BIG, np.float32)
    field[5::9, 3:50] = tips[5::9, 3:50]         # sparse scan lines, as a toolpath leaves them
    assert np.array_equal(sweep(field, t, MM), _brute(field, disk, False))


def _brute_ball(field: np.ndarray, t, mm: float) -> np.ndarray:
    """min over the footprint of field + p, offset by offset (the sweep's definition)."""
    rg = rings(t, mm)
    w = rg.half_px
    pad = np.pad(field, w, constant_values=BIG)
    out = np.full(field.shape, np.inf, np.float32)
    for kernel, h in zip(rg.kernels, rg.heights):
        for dy, dx in zip(*np.nonzero(kernel)):
            part = pad[2 * w - dy: 2 * w - dy + field.shape[0], 2 * w - dx: 2 * w - dx + field.shape[1]]
            out = np.minimum(out, part + np.float32(h))
    return out


def test_a_sweep_of_a_few_visits_is_the_full_sweep_to_the_bit():
    # the sweep erodes only the columns within a radius of a visited pixel, band by band
    t = tool("ball", 1.5)
    field = np.full((150, 400), BIG, np.float32)
    field[20, 30:60] = 0.25
    field[140, 380] = -1.0                         # another band, near the right edge
    field[70:75, 200] = np.arange(5, dtype=np.float32)
    got = sweep(field, t, MM)
    assert np.array_equal(got, _brute_ball(field, t, MM))
    assert got[20, 45] == np.float32(0.25) and got[100, 100] == BIG


def test_a_sweep_of_visits_apart_in_one_band_is_the_full_sweep_to_the_bit():
    # visits far apart in a band are eroded as spans side by side; a seam must read BIG, as
    # the gap does: spans 2w + 1 apart (split, seam w + w BIG), 2w apart (one span), and at
    # the image's left and right edges
    t = tool("ball", 1.5)
    w = rings(t, MM).half_px
    field = np.full((40, 16 * w), BIG, np.float32)
    cols = [0, 2 * w + 1, 4 * w + 1, 8 * w, 12 * w + 3, 16 * w - 1]
    for k, c in enumerate(cols):
        field[10 + k, c] = np.float32(0.1 * k - 0.2)
    field[30, 6 * w: 6 * w + 3] = np.float32([0.3, -0.4, 0.05])
    got = sweep(field, t, MM)
    assert np.array_equal(got, _brute_ball(field, t, MM))
    assert got[30, 6 * w + 1] == np.float32(-0.4) and got[20, 10 * w] == BIG


def test_compensation_where_a_mask_says_is_the_full_one_there_to_the_bit():
    # spans of the mask apart in one band, at the edges and 8w + 1 apart (split), each read
    # with its halo; outside the bands and spans the surface is left
    t = tool("ball", 1.5)
    w = rings(t, MM).half_px
    z = np.random.default_rng(3).random((150, 20 * w)).astype(np.float32) * 0.1
    where = np.zeros(z.shape, bool)
    where[3, 0] = where[5, 8 * w + 1] = where[7, 20 * w - 1] = True
    where[100:104, 10 * w: 10 * w + 5] = True
    z[5, 7 * w + 1] = z[5, 9 * w + 1] = z[101, 9 * w] = z[102, 11 * w + 4] = 5.0  # a radius out
    got = compensate(z, t, MM, where=where)
    full = compensate(z, t, MM)
    assert np.array_equal(got[where], full[where])
    assert not np.array_equal(got, full) and np.array_equal(got[140:], z[140:])


def test_compensation_where_a_mask_says_is_exact_on_the_rows_either_side_of_a_band_seam():
    # a mask pixel on a band's last row and one on the next band's first row, each with a
    # spike exactly a radius away across the seam: the band's own rows, its halo rows and its
    # mask rows must all reach the seam (a mask read one row short, or a halo one row short,
    # left the spike out)
    from stiacciato.fab.tools import BAND_ROWS
    t = tool("ball", 1.5)
    w = rings(t, MM).half_px
    z = np.zeros((3 * BAND_ROWS, 12 * w), np.float32)
    where = np.zeros(z.shape, bool)
    last, first = BAND_ROWS - 1, BAND_ROWS                 # either side of the first seam
    where[last, 2 * w] = where[first, 6 * w] = where[first, 10 * w] = True
    z[last + w, 2 * w] = 5.0                               # below the band, w rows down
    z[first - w, 6 * w] = 5.0                              # above the band, w rows up
    z[first - w + 1, 10 * w] = 5.0                         # inside the halo, one row nearer
    got = compensate(z, t, MM, where=where)
    full = compensate(z, t, MM)
    assert np.array_equal(got[where], full[where])
    assert (got[where] > 0).all()                          # each really saw its spike
