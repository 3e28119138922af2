"""Tactile limits (paper 2.7: 0.4 mm): steps caught and reported, lifting, refusals."""

from __future__ import annotations


import numpy as np
import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.relief import tactile
from stiacciato.scene.model import Heightmap

import synth_scene


def _plate_and_block(step_mm: float) -> tuple[Heightmap, np.ndarray]:
    hm = synth_scene.steps(0.25)
    z = np.zeros(hm.g.shape)
    z[hm.labels == 1] = 2.0
    z[hm.labels == 2] = 2.0 + step_mm
    return hm, z


def test_a_0_3_mm_step_is_caught_and_named():
    hm, z = _plate_and_block(0.3)
    with pytest.raises(StiacciatoError) as err:
        tactile.enforce(z, 3.0, 2.3, hm, 0.4, lift=False, file="job.toml")
    msg = str(err.value)
    assert msg.startswith("job.toml:")
    assert "'block' in front of 'plate' 0.300 mm" in msg
    assert "\n" not in msg


def test_a_0_4_mm_step_passes_and_every_pair_is_reported():
    hm, z = _plate_and_block(0.4)
    out = tactile.enforce(z, 3.0, 2.4, hm, 0.4, lift=False)
    rows = tactile.report(out.steps, ("background",) + hm.names, 0.4, out.declared)
    pairs = {(r["front"], r["back"]): r for r in rows}
    assert set(pairs) == {("plate", "background"), ("block", "plate")}
    assert pairs[("block", "plate")]["min_step_mm"] == pytest.approx(0.4)
    assert pairs[("block", "plate")]["max_step_mm"] == pytest.approx(0.4)
    assert pairs[("plate", "background")]["min_step_mm"] == pytest.approx(2.0)
    assert all(r["ok"] for r in rows)
    assert np.allclose(out.z, 3.0 + z)                      # nothing moved


def test_lifting_meets_the_limit_within_the_depth_budget():
    hm, z = _plate_and_block(0.1)
    depth = 2.1
    out = tactile.enforce(z, 3.0, depth, hm, 0.4, lift=True)
    assert out.steps.min_mm.min() >= 0.4 - 1e-6
    assert out.z.max() <= 3.0 + depth + 1e-6                # budget kept ...
    assert out.z.max() == pytest.approx(3.0 + depth, abs=1e-6)
    assert out.scale < 1.0                                  # ... by shrinking the rest
    assert out.lifts_mm[2] > 0                              # the block was lifted


def test_a_budget_that_cannot_hold_the_minimum_is_refused():
    hm, z = _plate_and_block(0.1)
    z *= 0.5 / z.max()
    with pytest.raises(StiacciatoError, match="cannot hold the 0.4 mm minimum relief"):
        tactile.enforce(z, 3.0, 0.5, hm, 0.4, lift=True)    # plate + block need 0.8 mm


def test_touching_pairs_are_exempt_where_they_meet():
    hm = synth_scene.piazza()
    z = 10.0 * hm.g.astype(np.float64)
    out = tactile.enforce(z, 3.0, 10.0, hm, 0.4, lift=True)
    names = ("background",) + hm.names
    rows = {(r["front"], r["back"]): r for r in tactile.report(out.steps, names, 0.4,
                                                                 out.declared)}
    fig = rows[("figure", "floor")]
    assert fig["touching"] and fig["meets"]
    assert fig["min_step_mm"] == pytest.approx(0.0, abs=1e-6)   # feet on the floor: no step
    assert fig["max_step_mm"] > 0.4
    for r in rows.values():
        assert r["meets"] or r["min_step_mm"] >= 0.4 - 1e-6


def test_pairs_grouping_is_exact():
    labels = np.array([[0, 0, 1], [2, 2, 1], [2, 2, 1]], dtype=np.int32)
    pairs = tactile.find_pairs(labels)
    got = sorted(zip(pairs.lo.tolist(), pairs.hi.tolist()))
    assert got == [(0, 1), (0, 2), (1, 2)]
    n = np.diff(np.append(pairs.starts, pairs.a.size))
    assert dict(zip(got, n.tolist())) == {(0, 1): 1, (0, 2): 2, (1, 2): 2}


def test_the_smallest_step_along_a_boundary_is_what_must_reach_the_limit():
    """A block whose step over its plate rises from 0.2 mm (its left column) to 0.6 mm (its
    right one): 0.6 would pass, but the paper's 0.4 mm holds everywhere, so it is refused at 0.2."""
    hm = synth_scene.steps(0.25)
    z = np.zeros(hm.g.shape)
    z[hm.labels == 1] = 2.0
    block = hm.labels == 2                                  # columns 25..54
    cols = np.nonzero(block)[1]
    z[block] = 2.0 + 0.2 + 0.4 * (cols - 25) / 29
    with pytest.raises(StiacciatoError, match="'block' in front of 'plate' 0.200 mm"):
        tactile.enforce(z, 3.0, 2.6, hm, 0.4, lift=False)


def _floor_wall_niche(niche_master: str | None) -> tuple[Heightmap, np.ndarray]:
    """Floor (rows 10..19) rising 0.1 mm a column; a wall on it (rows 0..9, columns 0..19),
    1 mm proud; a niche (rows 0..9, columns 20..29) meeting the floor 0.05 mm above it; the
    background in the corner. The niche stands on the wall, or on nothing."""
    labels = np.zeros((20, 40), np.int32)
    labels[10:] = 1
    labels[:10, :20] = 2
    labels[:10, 20:30] = 3
    x = np.arange(40, dtype=np.float64)[None, :].repeat(20, 0)
    z = np.zeros(labels.shape)
    z[labels == 1] = (0.1 * x)[labels == 1]
    z[labels == 2] = (0.1 * x + 1.0)[labels == 2]
    z[labels == 3] = (0.1 * x + 0.05)[labels == 3]
    n = lambda k: int((labels == k).sum())               # noqa: E731
    planes = (synth_scene._plane("floor", 1, "horizontal-lower", None, 1.0, n(1), main=True),
              synth_scene._plane("wall", 2, "vertical-left", "floor", 1.0, n(2), depth=1),
              synth_scene._plane("niche", 3, "frontal", niche_master, 0.5, n(3),
                                 depth=2 if niche_master else 0))
    return Heightmap(g=np.zeros(labels.shape, np.float32), labels=labels, planes=planes,
                     vanishing_point=(0.0, 0.0)), z


def test_a_region_of_the_same_tree_meeting_continuously_is_exempt_two_links_down():
    """The niche stands on the wall, which stands on the floor: niche and floor are one tree
    (two links). Their smallest step, 0.05 mm, is within the two regions' own one-sample
    slopes (0.1 + 0.1 mm): they meet, so no lift is needed and nothing moves."""
    hm, z = _floor_wall_niche("wall")
    out = tactile.enforce(z, 3.0, 5.0, hm, 0.4, lift=False)
    rows = {(r["front"], r["back"]): r for r in tactile.report(
        out.steps, ("background",) + hm.names, 0.4, out.declared)}
    niche = rows[("niche", "floor")]
    assert niche["meets"] and not niche["touching"] and niche["ok"]
    assert niche["min_step_mm"] == pytest.approx(0.05)
    assert np.array_equal(out.z, 3.0 + z)


def test_a_region_of_another_tree_is_held_to_the_limit_however_close():
    """The same niche standing on nothing: a constant lift could separate it from the floor,
    so its 0.05 mm step is refused."""
    hm, z = _floor_wall_niche(None)
    with pytest.raises(StiacciatoError, match="'niche' in front of 'floor' 0.050 mm"):
        tactile.enforce(z, 3.0, 5.0, hm, 0.4, lift=False)


def test_level_regions_put_the_smaller_in_front_and_never_the_background():
    """Plate and block level at 2 mm (step 0): the smaller, the block, is in front, so lifting
    raises it by 0.4 mm and not the plate around it (which would sink it in a hole). A plate
    flattened onto the base (z 0, larger than the background around it) is lifted 0.4 mm off
    it: the background is the base, never in front."""
    hm, z = _plate_and_block(0.0)
    out = tactile.enforce(z, 3.0, 5.0, hm, 0.4, lift=True)
    assert out.lifts_mm.tolist() == pytest.approx([0.0, 0.0, 0.4])
    g = np.zeros((60, 80), np.float32)
    labels = np.zeros((60, 80), np.int32)
    labels[5:55, 5:75] = 1                                  # 3500 samples, background 1300
    flat = Heightmap(g=g, labels=labels, vanishing_point=(40.0, -100.0),
                     planes=(synth_scene._plane("plate", 1, "frontal", None, 0.0, 3500),))
    out = tactile.enforce(np.zeros(g.shape), 3.0, 5.0, flat, 0.4, lift=True)
    assert out.lifts_mm.tolist() == pytest.approx([0.0, 0.4])
    assert out.z[labels == 1].min() == pytest.approx(3.4) and out.z[labels == 0].max() == 3.0
