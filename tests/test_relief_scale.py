"""Size, depth and base: the default fills machine and arms; too big says by how much."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from stiacciato import profiles
from stiacciato.errors import StiacciatoError
from stiacciato.relief import scale, stage
from stiacciato.relief.settings import parse

import synth_scene


def test_default_size_fills_the_work_area_keeping_the_aspect():
    import dataclasses
    prusa = profiles.load("prusa-mk4")                        # 250 x 210
    edge = dataclasses.replace(prusa, fdm=dataclasses.replace(prusa.fdm, margin_mm=0.0))
    s = scale.fit((301, 401), parse({}), edge)                # 400 x 300 sample pitches
    assert s.width_mm == pytest.approx(250.0)
    assert s.height_mm == pytest.approx(187.5)
    assert not s.turned and s.limit == "prusa-mk4 work area x (250 mm)"
    s = scale.fit((401, 301), parse({}), edge)                # portrait: larger turned 90 deg
    assert s.turned
    assert s.height_mm == pytest.approx(250.0)                # along the bed's 250 mm x
    assert s.width_mm == pytest.approx(187.5)
    assert s.limit == "prusa-mk4 work area x (250 mm), turned 90 degrees"


def test_fdm_default_size_leaves_the_margin_for_skirt_and_purge_line():
    prusa = profiles.load("prusa-mk4")                        # 8 mm margins: 234 x 194
    assert prusa.part_area_mm == (234.0, 194.0)
    s = scale.fit((301, 401), parse({}), prusa)
    assert (s.width_mm, s.height_mm) == pytest.approx((234.0, 175.5))
    assert s.limit == "prusa-mk4 work area less the 8 mm margins x (234 mm)"
    assert profiles.load("grbl-router").part_area_mm == (600.0, 400.0)   # a mill needs none


def test_portrait_on_a_landscape_bed_is_turned_only_when_that_makes_it_larger():
    router = profiles.load("grbl-router")                    # 600 x 400 area, span 600
    s = scale.fit((601, 401), parse({}), router)             # 400 wide, 600 tall in pitches
    assert s.turned and s.mm_per_px == pytest.approx(1.0)    # 400 x 600 mm: fills it turned
    assert (s.width_mm, s.height_mm) == pytest.approx((400.0, 600.0))
    square = scale.fit((401, 401), parse({}), router)        # a tie: never turned
    assert not square.turned and square.height_mm == pytest.approx(400.0)
    asked = scale.fit((601, 401), parse({"height_mm": 500}), router)   # 500 > 400 upright
    assert asked.turned and asked.width_mm == pytest.approx(500 * 400 / 600)
    assert scale.fits(300, 500, (600, 400)) is True
    assert scale.fits(500, 300, (600, 400)) is False
    assert scale.fits(500, 500, (600, 400)) is None


def test_default_size_clamps_to_the_arms_span():
    router = profiles.load("grbl-router")                    # 600 x 400 area, span 600
    wide = scale.fit((101, 1001), parse({}), router)
    assert wide.width_mm == pytest.approx(600.0)
    import dataclasses
    small_span = dataclasses.replace(router, max_span_mm=450.0)
    s = scale.fit((101, 1001), parse({}), small_span)
    assert s.width_mm == pytest.approx(450.0)
    assert s.limit.startswith("max_span_mm")


def test_size_larger_than_the_machine_is_refused_with_the_excess():
    prusa = profiles.load("prusa-mk4")
    with pytest.raises(StiacciatoError, match=r"width 300.00 mm is 66.00 mm over the prusa-mk4"
                                              r" work area less the 8 mm margins \(234 mm\), "
                                              r"and it does not fit turned 90 degrees either"):
        scale.fit((301, 401), parse({"width_mm": 300}), prusa, file="job.toml")
    import dataclasses
    big = dataclasses.replace(profiles.load("polyjet"), work_area_mm=(1000.0, 1000.0, 200.0))
    with pytest.raises(StiacciatoError, match=r"is 40.00 mm over max_span_mm"):
        scale.fit((101, 101), parse({"width_mm": 640}), big)


def test_a_size_that_misses_only_turned_says_by_how_much_turned():
    """A portrait a hair too big for the bed turned is told that hair, not how far it is over
    upright (it said 40.23 mm over for a part 0.23 mm too tall turned)."""
    prusa = profiles.load("prusa-mk4")                        # 234 x 194 less the margins
    # 1014 x 571 pitches: 131.9 mm wide is 234.23 mm tall, 0.23 mm over the bed's x turned
    with pytest.raises(StiacciatoError, match=r"height 234.23 mm is 0.23 mm over the prusa-mk4 "
                                              r"work area less the 8 mm margins \(its x 234 mm\) "
                                              r"turned 90 degrees, and it does not fit upright "
                                              r"either; give a smaller width_mm"):
        scale.fit((1015, 572), parse({"width_mm": 131.9}), prusa, file="job.toml")


def test_depth_beyond_the_stock_is_refused():
    router = profiles.load("grbl-router")                    # 20 mm stock
    with pytest.raises(StiacciatoError, match="over the grbl-router stock thickness"):
        scale.fit((101, 101), parse({"depth_mm": 18, "base_mm": 3}), router)


@pytest.mark.parametrize("table, words", [
    ({"depth_mm": -2.0}, "depth_mm must be positive"),
    ({"base_mm": 0}, "base_mm must be positive"),
    ({"dept_mm": 5}, "unknown key 'dept_mm'"),
    ({"operator": "cubic"}, "operator must be one of"),
    ({"width_mm": 100, "height_mm": 80}, "not both"),
    ({"stiacciato": {"foreground": 1.5}}, "stiacciato.foreground"),
    ({"stiacciato": {"hardness": 2}}, "unknown key 'stiacciato.hardness'"),
    ({"stiacciato": {"compression": 0.5}}, "compression must be >= 1"),
    ({"lift": "yes"}, "lift must be true or false"),
])
def test_bad_relief_tables_are_refused(table, words):
    with pytest.raises(StiacciatoError, match=words) as err:
        parse(table, file=Path("jobs/x/job.toml"))
    assert str(err.value).startswith("jobs/x/job.toml: [relief]")


def test_depth_below_the_minimum_relief_is_refused():
    with pytest.raises(StiacciatoError, match="below the prusa-mk4 minimum perceivable relief"):
        scale.fit((101, 101), parse({"depth_mm": 0.3}), profiles.load("prusa-mk4"))


def test_cli_options_override_the_table():
    s = parse({"depth_mm": 5.0, "operator": "linear"},
              {"depth_mm": 7.0, "operator": None, "lift": False})
    assert s.depth_mm == 7.0 and s.operator == "linear" and s.lift is False


def _ctx(tmp_path: Path, table: dict, profile: str = "prusa-mk4"):
    cfg = SimpleNamespace(path=tmp_path / "job.toml", tables={"relief": table}, title="t")
    return SimpleNamespace(config=cfg, profile=profiles.load(profile), options={},
                           stage_dir=tmp_path, out_dir=tmp_path,
                           progress=lambda m, f=None: None)


def test_stage_writes_float32_mm_and_loads_back(tmp_path: Path):
    import json

    hm = synth_scene.piazza()
    relief, section = stage.run(_ctx(tmp_path, {"width_mm": 200.0, "depth_mm": 6.0}), hm)
    assert relief.z.dtype == np.float32
    assert relief.width_mm == pytest.approx(200.0)
    assert relief.z.min() == pytest.approx(3.0)              # background on the base
    assert relief.z.max() == pytest.approx(9.0, abs=1e-5)    # base + depth
    for name in ("relief.npy", "relief_labels.npy", "preview.png"):
        assert (tmp_path / name).is_file()
    (tmp_path / "report.json").write_text(json.dumps(section))
    again = stage.load(_ctx(tmp_path, {}))
    assert np.array_equal(again.z, relief.z) and again.mm_per_px == relief.mm_per_px
    assert again.names == relief.names



def test_a_relief_finer_than_the_finest_pitch_is_sampled_at_it(tmp_path: Path):
    # 640 x 480 samples sized to 23.96 mm wide: 0.0375 mm pixels, finer than 0.05 mm
    hm = synth_scene.piazza(rows=480, cols=640)
    fine = dict(width_mm=639 * 0.0375, depth_mm=2.0, operator="linear")
    relief, section = stage.run(_ctx(tmp_path, fine), hm)
    assert scale.FINEST_PITCH_MM == 0.05
    cols = int(639 * 0.0375 // 0.05) + 1                       # 480 samples, 479 pitches
    assert relief.z.shape[1] == cols and relief.width_mm == pytest.approx(639 * 0.0375)
    assert relief.mm_per_px == pytest.approx(639 * 0.0375 / (cols - 1))
    assert relief.mm_per_px >= 0.05
    rep = section["relief"]
    assert rep["sampled_from"] == [480, 640] and rep["samples"] == list(relief.z.shape)
    assert abs(relief.height_mm - 479 * 0.0375) < relief.mm_per_px / 2     # samples stay square
    # nearest samples: each is a pixel of the painting's heightmap, its label with it
    c = np.rint(np.linspace(0, 639, cols)).astype(int)
    r = np.minimum(np.rint(np.arange(relief.z.shape[0]) * relief.mm_per_px / 0.0375), 479
                   ).astype(int)
    assert np.array_equal(relief.labels, hm.labels[np.ix_(r, c)])
    size = scale.fit(hm.g.shape, parse(fine), profiles.load("prusa-mk4"))
    coarse, coarse_size = scale.coarsen(hm, size)
    assert np.array_equal(coarse.g, hm.g[np.ix_(r, c)])
    assert coarse_size.mm_per_px == relief.mm_per_px
    # coarse enough already: untouched
    wide = scale.fit(hm.g.shape, parse({"width_mm": 200.0}), profiles.load("prusa-mk4"))
    assert scale.coarsen(hm, wide)[0] is hm
    assert "sampled_from" not in stage.run(_ctx(tmp_path, {"width_mm": 200.0}), hm)[1]["relief"]


def test_the_limits_themselves_are_allowed():
    """The paper's 'at least 0.4 mm': a depth of exactly the minimum is taken, 0.399 is not;
    base + depth exactly the router's 20 mm stock fits, 0.01 mm more does not."""
    prusa, router = profiles.load("prusa-mk4"), profiles.load("grbl-router")
    assert prusa.tactile_min_mm == 0.4
    assert scale.fit((101, 101), parse({"depth_mm": 0.4}), prusa).depth_mm == 0.4
    with pytest.raises(StiacciatoError, match="depth_mm 0.399 is below"):
        scale.fit((101, 101), parse({"depth_mm": 0.399}), prusa)
    s = scale.fit((101, 101), parse({"depth_mm": 17.0, "base_mm": 3.0}), router)
    assert (s.base_mm, s.depth_mm) == (3.0, 17.0)
    with pytest.raises(StiacciatoError, match=r"= 20.01 mm is 0.01 mm over the grbl-router stock"):
        scale.fit((101, 101), parse({"depth_mm": 17.01, "base_mm": 3.0}), router)


def test_a_strip_thinner_than_a_fingertip_is_refused_by_its_smaller_side():
    """1000 x 10 pitches at 200 mm wide is 2 mm tall: the smaller side decides (10 mm)."""
    with pytest.raises(StiacciatoError, match=r"200 x 2 mm: a side under 10 mm"):
        scale.fit((11, 1001), parse({"width_mm": 200.0}), profiles.load("prusa-mk4"))


def test_a_square_on_a_square_tie_names_the_upright_limit():
    """401 x 401 samples on the router's 600 x 400 area: 1 mm a pitch either way round; a tie
    is not turned, and the limit named is the upright y side."""
    s = scale.fit((401, 401), parse({}), profiles.load("grbl-router"))
    assert not s.turned and s.limit == "grbl-router work area y (400 mm)"


def test_coarsened_rows_round_to_the_nearest_pitch():
    """481 x 640 samples of 0.0375 mm: 23.9625 x 18 mm. 0.05 mm gives 480 columns at
    23.9625 / 479 = 0.0500261 mm; 18 / 0.0500261 = 359.81 pitches, rounded 360, so 361 rows
    and a height 18.009 mm (flooring to 359 pitches would be 17.96 mm, 0.81 of a pitch off)."""
    hm = synth_scene.piazza(rows=481, cols=640)
    size = scale.fit(hm.g.shape, parse({"width_mm": 639 * 0.0375, "depth_mm": 2.0}),
                     profiles.load("prusa-mk4"))
    assert size.height_mm == pytest.approx(18.0)
    coarse, csize = scale.coarsen(hm, size)
    pitch = 639 * 0.0375 / 479
    assert coarse.g.shape == (361, 480) and csize.mm_per_px == pytest.approx(pitch)
    assert csize.height_mm == pytest.approx(360 * pitch)
    assert abs(csize.height_mm - 18.0) < pitch / 2
