"""The fab code made faster gives what the code it replaced gave, to the value: each old
version is kept here, verbatim, as the reference, and both run on random surfaces, ties
(quantised heights, flats), edges and band seams."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stiacciato.fab import tools
from stiacciato.fab.tools import BIG, Rings, rings
from fab_helpers import tool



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
