"""The fab code made faster gives what the code it replaced gave, to the value: each old
version is kept here, verbatim, as the reference, and both run on random surfaces, ties
(quantised heights, flats), edges and band seams."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stiacciato.fab import toolpath, tools
from stiacciato.fab.tools import BIG, Rings, padded, profile_mm, rings, tip_footprint
from fab_helpers import disk_rects, tool



def old_tips(surface, tool, mm_per_px, rows, cols, shift, chunk):
    """`tools._tips` before: a gather, a subtraction and a max per footprint offset (the
    footprint and the padding, `tip_footprint` and `padded`, are unchanged)."""
    w, offs_y, offs_x, _, heights = tip_footprint(tool, mm_per_px, shift)
    flat, width, rows, cols = padded(surface, w, rows, cols)
    out = np.full(len(rows), -np.inf, dtype=np.float32)
    for lo in range(0, len(rows), chunk):
        base = rows[lo: lo + chunk] * width + cols[lo: lo + chunk]
        acc = out[lo: lo + chunk]
        for oy, ox, h in zip(offs_y, offs_x, heights):
            np.maximum(acc, flat[base + (oy * width + ox)] - h, out=acc)
    return out


def old_morph(src, rg: Rings, dilate, where=None):
    """`tools._morph` as it was: each band's rings over its halo rows too, then the band's own
    rows cut out of the result (the band loop itself is unchanged, so it is reused)."""
    real = tools._rings
    tools._rings = lambda part, rg, dilate, top, bottom: old_rings(part, rg, dilate)[top:bottom]
    try:
        return tools._morph(src, rg, dilate, where)
    finally:
        tools._rings = real


def old_rings(part, rg, dilate):
    """`tools._rings` before: every row of the band, its halo too."""
    acc = None
    for kernel, h in zip(rg.kernels, rg.heights):
        if dilate:
            d = cv2.dilate(part, kernel, borderType=cv2.BORDER_REPLICATE)
            if h:
                cv2.subtract(d, h, dst=d)
            acc = d if acc is None else cv2.max(acc, d, dst=acc)
        else:
            d = cv2.erode(part, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float(BIG))
            if h:
                cv2.add(d, h, dst=d)
            acc = d if acc is None else cv2.min(acc, d, dst=acc)
    return acc


def old_line_sweep(at, off, tool, mm_per_px):
    """`toolpath._line_sweep` before: at + rise summed afresh for each side."""
    radius_px = tool.diameter_mm / 2.0 / mm_per_px
    out = np.full(at.shape, np.inf, dtype=np.float32)
    if off > radius_px:
        return out
    n = at.shape[1]
    span = int(np.floor(np.sqrt(max(radius_px * radius_px - off * off, 0.0)) + 1e-9))
    for dx in range(0, min(span, n - 1) + 1):
        rise = np.float32(profile_mm(tool, np.hypot(off, dx) * mm_per_px))
        np.minimum(out[:, dx:], at[:, : n - dx] + rise, out=out[:, dx:])
        if dx:
            np.minimum(out[:, : n - dx], at[:, dx:] + rise, out=out[:, : n - dx])
    return out


def surface(kind: str, shape, rng) -> np.ndarray:
    if kind == "random":
        return (rng.random(shape) * -6).astype(np.float32)
    if kind == "ties":                  # few distinct heights: many equal maxima
        return (rng.integers(-4, 1, shape) * 0.5).astype(np.float32)
    if kind == "flat":
        return np.zeros(shape, np.float32)
    z = np.zeros(shape, np.float32)     # walls: a raised box and a pit, cliffs either way
    z[shape[0] // 4: shape[0] // 2, shape[1] // 3: 2 * shape[1] // 3] = 4.0
    z[3 * shape[0] // 5:, : shape[1] // 5] = -3.0
    return z


KINDS = ("random", "ties", "flat", "walls")
# (shape, diameter, mm per pixel): a radius of whole pixels, fractional ones, a V and a flat
TOOLS = [("ball", 3.0, 0.1), ("ball", 3.0, 460 / 6842), ("ball", 1.0, 0.1), ("ball", 2.0, 0.13),
         ("v", 2.0, 0.1), ("flat", 2.0, 0.1)]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("shape,d,mm", TOOLS)
@pytest.mark.parametrize("shift", [0.0, 0.5])
def test_tips_are_the_per_offset_gathers(kind, shape, d, mm, shift):
    rng = np.random.default_rng(hash((kind, shape, d, shift)) % 2**32)
    t = tool(shape, d, angle=90.0) if shape == "v" else tool(shape, d)
    z = surface(kind, (57, 83), rng)
    n = 700
    rr, cc = rng.integers(0, 57, n), rng.integers(0, 82, n)
    rr[:8] = [0, 0, 56, 56, 0, 28, 56, 28]          # the corners and edges: padding read
    cc[:8] = [0, 81, 0, 81, 40, 0, 40, 81]
    for chunk in (16384, 97):                       # one chunk, and a ragged last chunk
        want = old_tips(z, t, mm, rr, cc, shift, chunk)
        got = tools._tips(z, t, mm, rr, cc, shift, chunk)
        assert got.dtype == want.dtype and np.array_equal(got, want)
    assert len(tools._tips(z, t, mm, rr[:0], cc[:0], shift, 16384)) == 0


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("shape,d,mm", TOOLS[:5])
def test_ball_morphology_is_the_old_rings_over_the_halo(kind, shape, d, mm):
    rng = np.random.default_rng(hash((kind, shape, d, mm)) % 2**32)
    t = tool(shape, d, angle=90.0) if shape == "v" else tool(shape, d)
    rg = rings(t, mm)
    # taller than two old bands and than any new one's seams; a short one; one thinner than w
    for shp in ((3 * tools.BAND_ROWS + 37, 71), (19, 240), (5, 9)):
        z = surface(kind, shp, rng)
        assert np.array_equal(tools._morph(z, rg, True), old_morph(z, rg, True))
        where = rng.random(shp) < 0.002
        where[min(tools.BAND_ROWS, shp[0] - 1), -1] = where[0, 0] = True
        assert np.array_equal(tools._morph(z, rg, True, where), old_morph(z, rg, True, where))
        # a sweep's tips: sparse scan lines and lone visits, BIG elsewhere
        tips = np.full(shp, BIG, np.float32)
        tips[::7] = z[::7]
        tips[rng.random(shp) < 0.01] = -1.0
        tips[:, 30: 60] = BIG
        assert np.array_equal(tools._morph(tips, rg, False), old_morph(tips, rg, False))
        assert np.array_equal(tools._morph(np.full(shp, BIG, np.float32), rg, False),
                              np.full(shp, BIG, np.float32))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("d,mm", [(3.0, 0.1), (3.0, 460 / 6842), (1.0, 0.13)])
def test_line_sweep_is_the_old_one(kind, d, mm):
    rng = np.random.default_rng(hash((kind, d, mm)) % 2**32)
    t = tool("ball", d)
    for cols in (300, 7):                           # wider than the tool, and narrower
        at = surface(kind, (9, cols), rng)
        at[rng.random(at.shape) < 0.3] = np.inf     # where the level did not cut
        patch = np.full(at.shape, np.inf, np.float32)   # a few walls' feet inside the box
        patch[3:5, cols // 2: cols // 2 + 3] = at[3:5, cols // 2: cols // 2 + 3]
        patch[6, -1] = -2.0                         # and the last column
        for a in (at, patch, np.full(at.shape, np.inf, np.float32)):
            for off in (0, 1, 3, int(d / 2 / mm), int(d / 2 / mm) + 1):
                want = old_line_sweep(a, off, t, mm)
                got = toolpath._line_sweep(a, off, t, mm)
                assert got.dtype == want.dtype and np.array_equal(got, want)


def old_flat_morph(src, disk, dilate):
    """`tools._flat_morph` before: the disk as rectangles, each an OpenCV dilation (erosion)
    of the whole image."""
    acc = None
    for h, s in disk_rects(disk):
        kernel = np.ones((2 * h + 1, 2 * s + 1), np.uint8)
        if dilate:
            d = cv2.dilate(src, kernel, borderType=cv2.BORDER_REPLICATE)
            acc = d if acc is None else cv2.max(acc, d, dst=acc)
        else:
            d = cv2.erode(src, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float(BIG))
            acc = d if acc is None else cv2.min(acc, d, dst=acc)
    return acc


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("d,mm", [(6.0, 460 / 6842), (6.0, 0.1), (2.0, 0.1), (1.0, 0.13)])
def test_flat_morphology_is_the_old_rectangles(kind, d, mm):
    rng = np.random.default_rng(hash((kind, d, mm)) % 2**32)
    disk = rings(tool("flat", d), mm).kernels[0]
    # taller than two bands (seams), a short one, one thinner than the disk
    for shp in ((2 * tools.FLAT_BAND_ROWS + 41, 131), (23, 260), (6, 11)):
        z = surface(kind, shp, rng)
        assert np.array_equal(tools._flat_morph(z, disk, True), old_flat_morph(z, disk, True))
        tips = np.full(shp, BIG, np.float32)       # a roughing sweep's sparse tips
        tips[::9] = z[::9]
        tips[rng.random(shp) < 0.01] = -1.5
        tips[-1, -1] = -2.0
        assert np.array_equal(tools._flat_morph(tips, disk, False),
                              old_flat_morph(tips, disk, False))
