"""Depth-compression operators (paper 2.7, Weyrich et al. 2007): monotone, depth budget met."""

from __future__ import annotations

import numpy as np
import pytest

from stiacciato.relief import compress
from stiacciato.relief.settings import ReliefSettings, Stiacciato, parse

import synth_scene

OPERATORS = ("linear", "stiacciato", "gradient")


def _neighbour_inversions(g: np.ndarray, h: np.ndarray) -> int:
    return compress.inversions(g, h)[0]


@pytest.mark.parametrize("operator", OPERATORS)
def test_operator_is_monotone_and_meets_the_budget(operator: str):
    hm = synth_scene.piazza()
    g = hm.g.astype(np.float64)
    h = compress.compress(g, parse({"operator": operator}))
    assert h.dtype == np.float64
    assert h.min() >= 0.0
    assert h.max() == pytest.approx(1.0)                 # the nearest point uses the whole depth
    assert np.all(h[g == 0] == 0.0)                      # the background stays at the base
    assert _neighbour_inversions(g, h) == 0              # the order a hand feels is kept
    if operator != "gradient":                           # pointwise maps: globally monotone
        order = np.argsort(g.ravel(), kind="stable")
        assert np.all(np.diff(h.ravel()[order]) >= -1e-12)
    depth = 7.5
    z = depth * h
    assert z.max() == pytest.approx(depth) and z.min() >= 0.0


def test_stiacciato_keeps_the_foreground_and_shrinks_the_background():
    g = np.linspace(0.0, 1.0, 1001)[None, :]
    st = compress.stiacciato(g, foreground=0.6, compression=4.0)
    slope = np.diff(st[0]) / np.diff(g[0])
    assert np.allclose(slope[g[0, :-1] >= 0.6 + 1e-9], 1.0)           # foreground keeps depth
    assert np.allclose(slope[g[0, 1:] <= 0.6 - 1e-9], 0.25)           # background / 4
    assert np.all(np.diff(st[0]) > 0)


def test_gradient_shrinks_steps_more_than_ramps():
    """A ramp and a step of the same height: after gradient compression the ramp keeps most of
    its rise relative to the step (steps between layers shrink, ramps keep their shape)."""
    rows, cols = 40, 200
    g = np.zeros((rows, cols))
    g[:, 20:100] = np.linspace(0.0, 0.4, 80)[None, :]    # a ramp rising 0.4
    g[:, 100:] = 0.8                                     # a step of 0.4 at column 100
    h = compress.gradient(g, alpha=0.1)
    ramp_rise = h[20, 99] - h[20, 20]
    step = h[20, 100] - h[20, 99]
    assert ramp_rise > 0 and step > 0
    assert ramp_rise / step > 3.0                        # was 0.4 / 0.4 = 1 before
    ramp = h[20, 25:95]
    assert np.allclose(np.diff(ramp), np.diff(ramp).mean(), rtol=0.05)   # still a straight ramp
    assert _neighbour_inversions(g, h) == 0


def test_poisson_solver_inverts_the_laplacian():
    rng = np.random.default_rng(1)
    u = rng.standard_normal((30, 40))
    u -= u.mean()
    lap = np.zeros_like(u)
    p = np.pad(u, 1, mode="edge")                        # zero-flux borders
    lap = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4 * u
    assert np.allclose(compress.poisson_neumann(lap), u, atol=1e-9)


def test_settings_defaults():
    s = parse(None)
    assert s.operator == "stiacciato" and s.lift is True
    assert s.stiacciato == Stiacciato()
    assert isinstance(s, ReliefSettings)


def test_gradient_keeps_every_piece_of_background_on_the_base():
    """Background left and right: the Neumann solve leaves them at different levels; the
    harmonic correction pins both at 0 while the ramp stays straight and nothing is clipped."""
    g = np.zeros((40, 200))
    g[:, 20:100] = np.linspace(0.05, 0.4, 80)[None, :]
    g[:, 100:180] = 0.8
    h = compress.gradient(g, alpha=0.1)
    assert np.all(h[g == 0] == 0.0)
    assert np.all(h[g > 0] > 0.0)                        # no region flattened onto the base
    ramp = h[20, 22:98]
    assert np.all(np.diff(ramp) > 0)
    assert np.allclose(np.diff(ramp), np.diff(ramp).mean(), rtol=0.05)
    assert compress.inversions(g, h)[0] == 0


def test_a_ramp_the_solve_turned_backwards_is_made_monotone_by_least_squares():
    """A wall's gentle ramp (G up 0.001 a pixel) where the reconstructed h runs backwards over
    a long stretch: each row becomes its isotonic regression, the least change that restores
    the order, not a diffusion of pair means (which took tens of minutes on the School of
    Athens and moved h much further)."""
    from scipy.optimize import isotonic_regression

    cols = 300
    x = np.arange(cols, dtype=np.float64)
    g = np.tile(0.2 + 0.001 * x, (40, 1))
    back = 0.004 * np.clip(x - 100.0, 0.0, 100.0)        # h falls 0.003 a pixel over 100
    h = g - np.tile(back, (40, 1)) * np.linspace(0.5, 1.5, 40)[:, None]
    assert compress.inversions(g, h)[0] >= 3000
    out = compress.keep_neighbour_order(g, h)
    assert compress.inversions(g, out)[0] == 0
    for r in (0, 17, 39):
        np.testing.assert_allclose(out[r], isotonic_regression(h[r]).x, atol=1e-12)


def test_stiacciato_exact_values_with_the_readme_defaults():
    """README: foreground 0.5, compression 4. Behind f: h = G / 4; in front: h = f/4 + (G - f).
    G = 0, 0.25, 0.5, 0.75, 1 -> 0, 0.0625, 0.125, 0.375, 0.625; normalised by 0.625 to meet
    the depth: 0, 0.1, 0.2, 0.6, 1 (the background takes 0.2 of the depth instead of 0.5)."""
    g = np.array([[0.0, 0.25, 0.5, 0.75, 1.0]])
    np.testing.assert_allclose(compress.stiacciato(g), [[0, 0.0625, 0.125, 0.375, 0.625]],
                               atol=1e-15)
    np.testing.assert_allclose(compress.compress(g, parse(None)), [[0, 0.1, 0.2, 0.6, 1.0]],
                               atol=1e-15)
    # a table's own values: f = 0.6, c = 2 -> 0, 0.125, 0.25, 0.3 + 0.15, 0.3 + 0.4, over 0.7
    s = parse({"stiacciato": {"foreground": 0.6, "compression": 2}})
    np.testing.assert_allclose(compress.compress(g, s), [[0, 0.125 / 0.7, 0.25 / 0.7,
                                                          0.45 / 0.7, 1.0]], atol=1e-15)
