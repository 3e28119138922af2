"""CNC milling: GRBL-clean G-code, simulated cuts within tolerance, the refusals."""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from stiacciato import pipeline, profiles
from stiacciato.errors import StiacciatoError
from stiacciato.files import write_json
from stiacciato.fab import gcode, simplify, simulate, stage, toolpath
from stiacciato.fab.info import parse
from stiacciato.relief.model import Relief
from fab_helpers import cnc, dome_and_box, relief, tool

REPO = Path(__file__).resolve().parents[1]
GRBL_G = {"0", "1", "2", "3", "4", "10", "17", "18", "19", "20", "21", "28", "30", "38.2",
          "40", "43.1", "49", "53", "54", "55", "56", "57", "58", "59", "61", "80", "90", "91",
          "92", "93", "94"}
GRBL_M = {"0", "1", "2", "3", "4", "5", "7", "8", "9", "30", "56"}


def assert_grbl(text: str) -> None:
    """An independent reading of GRBL 1.1's limits, line by line."""
    lines = text.splitlines()
    assert lines[-1] in ("M2", "M30")
    assert any(ln.startswith("G21 G90 G17") for ln in lines[:10])
    assert "M3 S" in text and "M5" in text
    for n, line in enumerate(lines, 1):
        assert len(line) <= 79, (n, line)
        code = re.sub(r"\([^)]*\)", "", line)
        assert "(" not in code and ")" not in code, (n, line)
        for letter, value in re.findall(r"([A-Z])([-+]?[\d.]+)", code):
            assert letter in "FGIJKLMNPRSTXYZ", (n, line)
            v = value.rstrip("0").rstrip(".") if "." in value else value
            if letter == "G":
                assert v in GRBL_G, (n, line)
            if letter == "M":
                assert v in GRBL_M, (n, line)
        leftover = re.sub(r"([A-Z])([-+]?[\d.]+)", "", code).strip()
        assert leftover == "", (n, line)


def replay(text: str) -> list[tuple[str, str, tuple[float, float, float], float | None]]:
    """Every line of a GRBL file as (line, motion mode, position after it, feed): an
    interpreter independent of the planner, so the file is checked, not the toolpath."""
    pos, mode, feed, out = [float("nan")] * 3, None, None, []
    for line in text.splitlines():
        code = re.sub(r"\([^)]*\)", "", line)
        for letter, value in re.findall(r"([A-Z])([-+]?[\d.]+)", code):
            if letter == "G" and value in ("0", "1"):
                mode = value
            elif letter == "F":
                feed = float(value)
            elif letter in "XYZ":
                pos["XYZ".index(letter)] = float(value)
        out.append((line, mode, tuple(pos), feed))
    return out


def assert_moves_follow_the_toolpath(text: str, tp) -> None:
    """Rapids only at the safe height; each run rapids over its start, drops to the clearance
    height, plunges at the plunge feed and cuts exactly the run's points (descents steeper than
    45 degrees at the plunge feed); the spindle stops and the tool is up before every M0 and at
    the end, which is over X0 Y0 at the safe height."""
    moves = replay(text)
    safe, clear = tp.safe_z_mm, min(1.0, tp.safe_z_mm)
    cuts, prev, spindle = [], None, "M5"
    for k, (line, mode, p, f) in enumerate(moves):
        if re.match(r"M[35](\D|$)", line):
            spindle = line[:2]
        if line in ("M0", "M30"):
            assert spindle == "M5" and prev[2] == safe, (k, line)
        if line.startswith("G0") and ("X" in line or "Y" in line):
            assert prev[2] == safe, (k, line)                    # never a rapid in the stock
        if line.startswith("G1 Z") and " F" in line and "X" not in line:   # a run's plunge
            assert moves[k - 1][0] == f"G0 Z{gcode.fmt(clear)}", (k, line)
            cuts.append([p])
        elif mode == "1" and cuts and line[0] in "XYZ":
            cuts[-1].append(p)
        if mode == "1" and cuts and prev is not None and line[0] in "GXYZ":
            d = np.subtract(p, prev)
            steep = d[2] < 0 and -d[2] > np.hypot(d[0], d[1])
            want = {q.tool.plunge_mm_min if (steep or line.startswith("G1 Z")) else
                    q.tool.feed_mm_min for q in tp.passes}
            assert f in want, (k, line, f)
        prev = p
    assert moves[-1][0] == "M30" and moves[-1][2][:2] == (0.0, 0.0)
    runs = [r for q in tp.passes for r in q.runs]
    assert len(cuts) == len(runs)
    for got, run in zip(cuts, runs):
        keep = np.concatenate(([True], np.any(np.diff(np.round(run, 3), axis=0) != 0, axis=1)))
        assert np.array_equal(np.array(got), np.round(run, 3)[keep])


@pytest.mark.parametrize("direction", ["x", "y", "both"])
def test_synthetic_relief_mills_within_tolerance(tmp_path, direction):
    rel = dome_and_box()
    c = cnc()
    tp = toolpath.plan(rel, c, toolpath.Settings(direction=direction))
    files = gcode.write(tp, tmp_path, "dome", split_tools=False)     # one file, M0 between
    text = files[0].read_text()
    assert_grbl(text)
    assert_moves_follow_the_toolpath(text, tp)
    changes = sum(a.tool != b.tool for a, b in zip(tp.passes, tp.passes[1:]))
    assert text.count("\nM0\n") == changes                      # a pause before each new tool
    assert changes == 1                                        # the flat roughs, the ball finishes
    sim = simulate.simulate(rel, tp, c.tolerance_mm)
    rep = sim.report
    assert rep["max_gouge_mm"] <= c.tolerance_mm
    # the ball cannot reach into the box's inner corners: that, and only that, is left over
    assert rep["within_0.1mm_share"] >= 1.0 - rep["unreachable_share"] - 0.02
    assert rep["left_by_stepover_share"] < 0.005
    # G-code bounds: inside the relief, never above the safe height
    info = parse(text)
    assert info["bounds_mm"]["X"][0] >= 0 and info["bounds_mm"]["X"][1] <= rel.width_mm + 1e-6
    assert info["bounds_mm"]["Z"][1] == c.safe_z_mm
    assert info["bounds_mm"]["Z"][0] >= -(rel.z.max() - rel.z.min()) - 1e-3


def test_one_file_per_tool_by_default_the_second_zeroed_where_roughing_left_the_top(tmp_path):
    """GRBL cannot be zeroed while held at an M0, so by default each tool gets its own file;
    the finishing file says where roughing left the stock top (Z0) to touch off on."""
    z = np.full((150, 200), 3.0, np.float32)
    z[40:90, 120:170] += 4.0                        # a 10 x 10 mm plateau, the highest part
    tp = toolpath.plan(relief(z, 0.2, 3.0), cnc(), toolpath.Settings(direction="both"))
    files = gcode.write(tp, tmp_path, "plateau")
    # finishing along X and then Y is one tool, so one file
    assert [f.name for f in files] == ["relief-1-rough.gcode", "relief-2-finish.gcode"]
    for f in files:
        assert_grbl(f.read_text())
        assert "\nM0\n" not in f.read_text()
    x, y, width, z0 = tp.touch_off_mm
    assert (x, y) == pytest.approx((29.0, 17.0), abs=0.3) and width == pytest.approx(10, abs=0.3)
    assert f"(MSG,Load ball3 3 mm ball; Z0 on the uncut top at X{x:g} Y{y:g})" in \
        files[1].read_text() and "Z0 on the stock top)" in files[0].read_text()
    # there the stock top survives: no roughing tip below Z0 within the flat's radius + width/2
    rough = tp.passes[0]
    pts = np.vstack(rough.runs)
    below = pts[pts[:, 2] < -1e-6]
    reach = np.hypot(below[:, 0] - x, below[:, 1] - y).min()
    assert width > 0 and reach >= rough.tool.diameter_mm / 2 + width / 2 - 2 * tp.mm_per_px
    assert z0 == 0.0                                 # 10 mm of stock top: zero on it
    # the dome and box peak at the box's corner: no top left to zero on, so the flat floor
    # roughing's last level leaves (the plate around them), at that level's Z
    peak = toolpath.plan(dome_and_box(), cnc())
    fx, fy, fwidth, fz = peak.touch_off_mm
    assert fz == pytest.approx(peak.passes[0].levels_mm[-1]) and fwidth >= 5.0
    text = gcode.write(peak, tmp_path / "peak", "dome")[1].read_text()
    assert f"(MSG,Load ball3 3 mm ball; Z{fz:g} on the floor at X{fx:g} Y{fy:g})" in text
    assert f"G10 L20 P0 Z{fz:g})" in text
    # and there the roughed surface (the roughing pass alone, simulated) is flat at that Z
    import dataclasses
    rel = dome_and_box()
    roughed = simulate.simulate(rel, dataclasses.replace(peak, passes=peak.passes[:1]), 0.05)
    mm = rel.mm_per_px
    rows = rel.z.shape[0]
    r0, c0 = round(rows - 1 - fy / mm), round(fx / mm)
    half = int(fwidth / 2 / mm) - 1
    yy, xx = np.mgrid[-half: half + 1, -half: half + 1]
    disc = yy ** 2 + xx ** 2 <= (half - 1) ** 2        # inside the patch, not on its rim
    patch = roughed.machined[r0 - half: r0 + half + 1, c0 - half: c0 + half + 1] - peak.z_top_mm
    assert np.abs(patch[disc] - fz).max() < 0.01
    # and with nothing to touch off on at all, the bed
    assert gcode.zero_hint(dataclasses.replace(peak, touch_off_mm=None)) == \
        "no top left: bed is Z-20"
    # a single tool is one file, relief.gcode, whatever the setting
    one = toolpath.plan(dome_and_box(), cnc(tool("ball", 3.0, stepdown_mm=50.0)),
                        toolpath.Settings(rough=False))
    assert [f.name for f in gcode.write(one, tmp_path / "one", "dome")] == ["relief.gcode"]
    assert one.touch_off_mm is None


def test_douglas_peucker_keeps_every_sample_within_tolerance():
    rng = np.random.default_rng(3)
    x = np.linspace(0, 20, 500)
    z = np.stack([np.sin(x * k) + 0.05 * rng.standard_normal(500) for k in (0.3, 1, 3)])
    z = np.vstack([z, np.zeros((1, 500)), np.where(x > 10, 2.0, 0.0)[None]])
    keep = simplify.simplify(z, 0.02)
    for row, k in zip(z, keep):
        cols = np.flatnonzero(k)
        assert cols[0] == 0 and cols[-1] == 499
        assert np.abs(np.interp(np.arange(500), cols, row[cols]) - row).max() <= 0.02 + 1e-6
    assert keep[3].sum() == 2 and keep[4].sum() <= 4


def test_douglas_peucker_keeps_a_gentle_curve_within_tolerance():
    """A smooth bend (the gradient operator's surfaces) turns by under 1e-5 mm a sample, so
    every sample looked collinear to the shortcut that skips straight runs, and one chord
    spanned the whole bend: 0.1 mm below the surface, a simulated gouge twice the tolerance."""
    x = np.arange(2000, dtype=np.float64)
    z = (-9.0 + 3.0 * (x / 2000) ** 2)[None].astype(np.float32)   # 1.5e-6 mm bend a sample
    keep = simplify.simplify(z, 0.025)
    cols = np.flatnonzero(keep[0])
    chord = np.interp(x, cols, z[0, cols].astype(np.float64))
    assert np.abs(chord - z[0]).max() <= 0.025 + 1e-6
    # the same through the flat sequence of several lines, a vertical move among them
    flat_x = np.concatenate([x, x]).astype(np.float32)
    flat_z = np.concatenate([z[0], z[0][::-1]])
    force = np.zeros(flat_x.size, bool)
    force[[0, 1999, 2000, 3999]] = True
    kept = np.flatnonzero(simplify.simplify_flat(flat_x, flat_z, force, 0.025))
    for lo, hi in ((0, 2000), (2000, 4000)):
        k = kept[(kept >= lo) & (kept < hi)]
        line = np.interp(np.arange(lo, hi), k, flat_z[k].astype(np.float64))
        assert np.abs(line - flat_z[lo:hi]).max() <= 0.025 + 1e-6


def example_relief(name: str, tmp_path: Path):
    """The example job's relief: from the relief stage, or (until it exists) its heightmap."""
    job = REPO / "jobs" / name
    if "relief" in pipeline.stage_names():
        res = pipeline.build(job, out=tmp_path / "out", until="relief", profile="grbl-router")
        return res.results["relief"]
    res = pipeline.build(job, out=tmp_path / "out", until="heightmap")
    g = res.results["heightmap"].g
    mm = min(400.0 / g.shape[1], 300.0 / g.shape[0])
    return relief(3.0 + 8.0 * g, mm, 3.0)


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "jobs").iterdir()
                                        if (p / "job.toml").is_file()))
def test_example_jobs_mill_without_gouging(tmp_path, name):
    try:
        rel = example_relief(name, tmp_path)
    except StiacciatoError as err:
        pytest.skip(f"example {name} does not build here: {err}")
    prof = profiles.load("grbl-router")
    tp = toolpath.plan(rel, prof.cnc, toolpath.Settings(), prof.work_area_mm)
    sim = simulate.simulate(rel, tp, prof.cnc.tolerance_mm)
    assert sim.report["max_gouge_mm"] <= prof.cnc.tolerance_mm, sim.report


def fake_ctx(tmp_path: Path, profile: str, gcode_table=None, options=None):
    stage_dir = tmp_path / "stage"
    stage_dir.mkdir(exist_ok=True)
    return SimpleNamespace(profile=profiles.load(profile), options={"gcode": options or {}},
                           config=SimpleNamespace(path=tmp_path / "job.toml", title="t",
                                                  tables={"gcode": gcode_table or {}}),
                           stage_dir=stage_dir, out_dir=stage_dir,
                           progress=lambda msg, frac=None: None)


def test_stage_writes_gcode_simulation_image_and_report(tmp_path):
    ctx = fake_ctx(tmp_path, "grbl-router", {"direction": "both"})
    prog, section = stage.run(ctx, SimpleNamespace(relief=dome_and_box()))
    g = section["gcode"]
    assert prog.kind == "cnc" and [p.name for p in prog.files] == ["relief-1-rough.gcode",
                                                                  "relief-2-finish.gcode"]
    assert (ctx.stage_dir / "cnc-sim.png").is_file()
    assert g["simulation"]["max_gouge_mm"] <= 0.05
    # beside the box's walls the 6 mm flat leaves a strip over 4 mm thick: the 3 mm ball
    # takes it in four rest levels of its 1 mm step-down, then finishes
    assert [p["role"] for p in g["passes"]] == ["rough"] + ["rest"] * 4 + ["finish"] * 2
    assert [p["below_contact_mm"] for p in g["passes"][1:5]] == [[1.0], [2.0], [3.0], [4.0]]
    assert g["note"]["rest"].startswith("4 level(s) of T2 3 mm ball nose where the stock left")
    cuts = g["simulation"]["cuts"]
    assert cuts[0]["role"] == "rough" and cuts[0]["removed_mm"] > 5.0
    for c in cuts[1:]:                     # no pass of the ball takes more than its step-down
        assert c["removed_mm"] <= c["stepdown_mm"] + 0.05, c
    assert max(c["removed_mm"] for c in cuts[1:5]) > 0.95     # each level does its share
    assert not g.get("warnings")
    assert g["cutting_time_s"] > 0 and g["lines"] > 100
    with pytest.raises(StiacciatoError, match="no G-code built yet"):
        stage.load(ctx)
    write_json(ctx.out_dir / "report.json", section)
    assert stage.load(ctx).files == prog.files


def test_stage_rejects_unknown_gcode_keys(tmp_path):
    ctx = fake_ctx(tmp_path, "grbl-router", {"stepover": 0.3})
    with pytest.raises(StiacciatoError, match="unknown key 'gcode.stepover'"):
        stage.run(ctx, SimpleNamespace(relief=dome_and_box()))


def test_mesh_profiles_make_no_gcode(tmp_path):
    prog, section = stage.run(fake_ctx(tmp_path, "polyjet"), SimpleNamespace())
    assert prog.kind == "none" and prog.files == ()


# --- refusals ------------------------------------------------------------------------------

def test_refuses_a_tool_larger_than_the_relief():
    small = relief(np.full((20, 30), 2.0, np.float32), 0.2)    # 5.8 x 3.8 mm
    with pytest.raises(StiacciatoError, match="larger than the relief"):
        toolpath.plan(small, cnc())


def test_plan_from_python_refuses_a_tool_the_profile_lacks():
    """The same check as the build's (which names job.toml), for callers of plan()."""
    with pytest.raises(StiacciatoError, match=r"no tool 'T9' in profile .*\(tools: "):
        toolpath.plan(dome_and_box(), cnc(), toolpath.Settings(finish_tool="T9"))


@pytest.mark.parametrize("stepover", [0.0, -1.0])
def test_refuses_a_stepover_of_zero(stepover):
    with pytest.raises(StiacciatoError, match="step-over must be positive"):
        toolpath.plan(dome_and_box(), cnc(tool("ball", 3.0, stepover_mm=stepover)))
    with pytest.raises(StiacciatoError, match="step-over must be positive"):
        toolpath.plan(dome_and_box(), cnc(), toolpath.Settings(stepover_mm=stepover))


def test_refuses_a_stepover_wider_than_the_tool():
    # scan lines farther apart than the tool is wide leave ridges no pass touches
    with pytest.raises(StiacciatoError, match=r"tool 'ball3': step-over 3.5 mm is wider than "
                                              r"the tool \(3 mm\)"):
        toolpath.plan(dome_and_box(), cnc(), toolpath.Settings(stepover_mm=3.5))
    toolpath.plan(dome_and_box(), cnc(), toolpath.Settings(stepover_mm=3.0, direction="x"))


def _deep_job(tmp_path: Path) -> Path:
    """A grbl-router job 16 mm deep on a 3 mm base: the stock takes it, the 12 mm flutes not."""
    from conftest import poly, write_job

    toml = ('image = "painting.png"\nprofile = "grbl-router"\n[segmentation]\n'
            'labelme = "regions.json"\n[perspective]\nvanishing_point = [150, 60]\n'
            '[regions.floor]\nmain = true\n[relief]\nwidth_mm = 60\ndepth_mm = 16\n'
            'base_mm = 3\n')
    return write_job(tmp_path / "job", toml, [poly("floor", [[0, 0], [299, 199]], "rectangle")],
                     size=(300, 200))


def test_a_relief_deeper_than_the_ball_reaches_names_the_depth_to_change(tmp_path: Path):
    """The stock takes base + depth = 19 mm, so the relief stage lets it through and only the
    toolpath finds the 12 mm flutes short; the refusal named neither job.toml nor the option,
    so the user was not told what to change."""
    job = _deep_job(tmp_path)
    with pytest.raises(StiacciatoError, match=r"job.toml: \[relief\] the relief needs a cut "
                       r"16.00 mm deep, beyond the reach of tool 'T2 3 mm ball nose' \(12 mm "
                       r"flutes\); give a smaller depth_mm \(16 mm now\)"):
        pipeline.build(job, until="gcode")
    assert not (job / "out").exists()
    with pytest.raises(StiacciatoError, match=r"^the relief needs a cut 17.00 mm deep.*; give a "
                                              r"smaller --depth-mm \(17 mm now\)"):
        pipeline.build(job, until="gcode", options={"depth_mm": 17.0, "base_mm": 2.0})


def test_the_reach_refusal_blames_where_the_relief_says_its_depth_came_from(tmp_path: Path):
    """The gcode stage learns where depth_mm was given from the Relief it is handed, not by
    parsing the relief stage's settings again from its own context: a relief made with
    --depth-mm is blamed on the option even by a context that holds no options; and a relief
    loaded from out/ carries this build's sources (the depth moved from job.toml to the option
    rebuilds no relief, yet the refusal names the option)."""
    from stiacciato.relief import stage as relief_stage
    from stiacciato.scene import stage as scene_stage

    job = _deep_job(tmp_path)
    root = job.resolve()

    def ctx(options: dict) -> pipeline.StageContext:
        from stiacciato.job import config

        return pipeline.StageContext(root=root, config=config.read(root / "job.toml"),
                                     out_dir=tmp_path / "o", stage_dir=tmp_path,
                                     options=options)

    made = ctx({"depth_mm": 16.0})
    hm, _, _ = scene_stage.compute(made.job)
    rel, _ = relief_stage.run(made, hm)
    assert rel.sources.options == {"depth_mm"}
    with pytest.raises(StiacciatoError, match=r"^the relief needs a cut 16.00 mm deep.*; give a "
                                              r"smaller --depth-mm \(16 mm now\)"):
        stage.run(ctx({}), rel)

    pipeline.build(job, until="solid")
    with pytest.raises(StiacciatoError, match=r"^the relief needs a cut 16.00 mm deep.*; give a "
                                              r"smaller --depth-mm \(16 mm now\)"):
        pipeline.build(job, until="gcode", options={"depth_mm": 16.0})


def test_refuses_a_relief_deeper_than_the_tools_reach():
    with pytest.raises(StiacciatoError, match="beyond the reach of tool"):
        toolpath.plan(dome_and_box(), cnc(tool("ball", 3.0, flute_length_mm=4.0)))
    with pytest.raises(StiacciatoError, match="beyond the reach of tool"):
        toolpath.plan(dome_and_box(), cnc(tool("flat", 6.0, flute_length_mm=3.0),
                                          tool("ball", 3.0)))


def test_refuses_a_relief_deeper_than_the_stock():
    with pytest.raises(StiacciatoError, match="deeper than the stock"):
        toolpath.plan(dome_and_box(), cnc(stock=8.0))


def test_refuses_a_relief_larger_than_the_machine():
    with pytest.raises(StiacciatoError, match="larger than the machine"):
        toolpath.plan(dome_and_box(), cnc(), work_area_mm=(40.0, 40.0, 50.0))


def test_refuses_gcode_grbl_rejects():
    with pytest.raises(StiacciatoError, match="79"):
        gcode.check_grbl(["G0 X1", "(" + "x" * 80 + ")"])
    with pytest.raises(StiacciatoError, match="G64"):
        gcode.check_grbl(["G21 G90", "G64 P0.01"])
    with pytest.raises(StiacciatoError, match="M6"):
        gcode.check_grbl(["T2 M6"])


@pytest.mark.parametrize("profile", ["grbl-router", "prusa-mk4"])
def test_gcode_command_end_to_end(tmp_path, profile):
    """`stiacciato gcode JOB` through every stage (once the pipeline has a gcode stage)."""
    if "gcode" not in pipeline.stage_names():
        pytest.skip("the pipeline has no gcode stage yet")
    if profile == "prusa-mk4" and shutil.which("prusa-slicer") is None:
        pytest.skip("prusa-slicer not installed")
    from click.testing import CliRunner

    from stiacciato.cli import main

    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["gcode", str(REPO / "jobs" / "piazza"), "--out", str(out),
                                       "--profile", profile])
    assert result.exit_code == 0, result.output
    rep = pipeline.read_report(out)["gcode"]
    if profile == "grbl-router":
        assert rep["files"] == ["relief-1-rough.gcode", "relief-2-finish.gcode"]
        assert (out / "cnc-sim.png").is_file()
        assert rep["simulation"]["max_gouge_mm"] <= 0.05
        for f in rep["files"]:
            assert_grbl((out / f).read_text())
        t = rep["touch_off"]
        assert f"after roughing, set Z{t['z_mm']:g} on the floor at X{t['x_mm']:g} " \
            f"Y{t['y_mm']:g}" in result.output      # piazza's top is a 1.5 mm strip: the floor
        assert f"a touch plate fits only within the {t['width_mm']:g} mm flat" in result.output
        # `build --until gcode` is the same build and tells the operator the same (it printed
        # neither the cutting time nor where to zero the finishing tool)
        built = CliRunner().invoke(main, ["build", str(REPO / "jobs" / "piazza"), "--out",
                                          str(out), "--profile", profile, "--until", "gcode"])
        assert built.exit_code == 0, built.output
        assert "(up to date: heightmap, relief, solid, gcode)" in built.output
        summary = result.output.split("\n", 3)[3]       # after the header and the two files
        assert summary and summary in built.output
        again = CliRunner().invoke(main, ["gcode", str(REPO / "jobs" / "piazza"), "--out",
                                          str(out), "--profile", profile, "--one-file"])
        assert again.exit_code == 0, again.output       # and the split files are gone
        assert sorted(f.name for f in out.glob("*.gcode")) == ["relief.gcode"]
        assert "\nM0\n" in (out / "relief.gcode").read_text()
        forced = CliRunner().invoke(main, ["gcode", str(REPO / "jobs" / "piazza"), "--out",
                                           str(out), "--profile", profile, "--force"])
        assert forced.exit_code == 0, forced.output     # --force drops the old file too
        assert sorted(f.name for f in out.glob("*.gcode")) == rep["files"]
    else:
        assert (out / "relief.gcode").is_file()
        assert rep["layers"] == rep["expected_layers"] and rep["print_time_s"] > 0


def test_moves_between_pixels_clear_the_surface_half_way():
    """At a wall the tip jumps between two pixels; the path climbs there instead of cutting."""
    from stiacciato.fab.tools import tip_between

    z = np.full((60, 200), 3.0, np.float32)
    z[:, 100:] = 6.0
    rel = relief(z, 0.1)
    ball = tool("ball", 3.0, stepdown_mm=4.0)   # one pass is allowed to reach 3 mm
    tp = toolpath.plan(rel, cnc(ball), toolpath.Settings(rough=False))
    run = tp.passes[0].runs[0]
    c = np.rint(run[:, 0] / 0.1).astype(int)
    r = np.rint((59 - run[:, 1] / 0.1)).astype(int)
    step = (np.abs(np.diff(c)) == 1) & (np.diff(r) == 0)
    i = np.flatnonzero(step)
    left = np.minimum(c[i], c[i + 1])
    mid = tip_between(z - z.max(), ball, 0.1, r[i], left)
    chord = (run[i, 2] + run[i + 1, 2]) / 2
    assert (chord - mid).min() >= -0.05
    assert (np.diff(c) == 0).any()          # some vertical moves


def test_turned_relief_puts_the_paintings_top_toward_x_plus():
    z = np.zeros((4, 6), np.float32)
    z[0, 0] = 1.0                                   # the painting's top-left sample: (0, H)
    t = relief(z, 1.0).turned()
    assert t.z.shape == (6, 4) and t.labels.shape == (6, 4)
    assert (t.width_mm, t.height_mm) == (3.0, 5.0)
    assert t.z[0, 3] == 1.0                         # lands at (H, W): top right, x = 3, y = 5


def test_a_part_that_fits_only_turned_is_milled_turned(tmp_path):
    import dataclasses
    ctx = fake_ctx(tmp_path, "grbl-router")
    ctx.profile = dataclasses.replace(ctx.profile, work_area_mm=(60.0, 40.0, 80.0))
    portrait = dome_and_box(rows=251, cols=151)     # 30 x 50 mm: taller than the bed's 40 mm
    prog, section = stage.run(ctx, SimpleNamespace(relief=portrait))
    g = section["gcode"]
    assert g["turned_90"] and "painting's top toward X+" in g["origin"]
    assert g["stock_mm"][:2] == pytest.approx([50.0, 30.0])
    finish = g["bounds_mm"][-1]                                 # one file per tool
    assert finish["X"] == pytest.approx([0.0, 50.0])           # the painting's height on X
    assert finish["Y"] == pytest.approx([0.0, 30.0])
    assert g["simulation"]["max_gouge_mm"] <= 0.05
    sim = cv2.imread(str(ctx.stage_dir / "cnc-sim.png"), cv2.IMREAD_GRAYSCALE)
    assert sim.shape[0] == 251 and sim.shape[1] < 2 * 151 + 10   # shown upright, as the painting
    (tmp_path / "b").mkdir()
    upright = fake_ctx(tmp_path / "b", "grbl-router")  # fits as it is: never turned
    assert not stage.run(upright, SimpleNamespace(relief=portrait))[1]["gcode"]["turned_90"]


@pytest.mark.parametrize("settings", [toolpath.Settings(rough=False), toolpath.Settings()])
def test_without_roughing_the_finishing_tool_takes_the_depth_in_step_downs(settings):
    """--no-rough on a deep relief (or a profile with only a ball) had the ball slot 7.8 mm deep
    at full feed in one pass: it now steps down from the stock top, as rest machining does."""
    deep = dome_and_box()
    c = cnc(tool("ball", 3.0))                             # step-down 2 mm; the box is 5.3 deep
    tp = toolpath.plan(deep, c, settings)
    assert [p.role for p in tp.passes] == ["rest", "rest", "finish"]
    assert [p.levels_mm for p in tp.passes[:2]] == [(-2.0,), (-4.0,)]
    assert "a flat end mill roughing first would be much faster" in tp.warnings[0]
    sim = simulate.simulate(deep, tp, c.tolerance_mm)
    assert all(cut["removed_mm"] <= 2.0 + c.tolerance_mm for cut in sim.report["cuts"])
    assert sim.report["cuts"][0]["removed_mm"] > 1.9          # each level its share
    assert sim.report["max_gouge_mm"] <= c.tolerance_mm
    # a shallow enough relief is finished in one pass
    tp = toolpath.plan(deep, cnc(tool("ball", 3.0, stepdown_mm=50.0)), settings)
    assert [p.role for p in tp.passes] == ["finish"] and not tp.warnings


def test_the_allowance_is_refused_deeper_than_the_finishing_step_down():
    with pytest.raises(StiacciatoError, match=r"allowance \(4 mm\) is more than the finishing "
                                              r"tool 'ball3' may cut in one pass"):
        toolpath.plan(dome_and_box(), cnc(), toolpath.Settings(allowance_mm=4.0))


def test_a_pocket_the_roughing_tool_fits_only_between_its_scan_lines():
    """A pocket 6.2 mm wide: the 6 mm flat fits on one or two pixel rows, none of them its
    scan lines. Planning crashed in the touch-off search on a roughing pass with no runs."""
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))
    for top in range(40, 52):
        z = np.full((150, 200), 10.0, np.float32)
        z[top: top + 31, 40:160] = 7.0
        rel = relief(z, 0.2, 3.0)
        tp = toolpath.plan(rel, c)
        if tp.passes[0].role != "rough":
            assert tp.report["roughing"] == ("skipped: the roughing tool fits on none of its "
                                             "scan lines")
            assert tp.touch_off_mm is None
        sim = simulate.simulate(rel, tp, c.tolerance_mm)
        assert all(cut["removed_mm"] <= 1.0 + c.tolerance_mm
                   for cut in sim.report["cuts"] if cut["role"] != "rough")
        assert sim.report["max_gouge_mm"] <= c.tolerance_mm


def test_a_coarse_heightmap_is_resampled_to_the_finishing_step_over(tmp_path):
    """800 px milled 600 mm wide is 0.75 mm a pixel: the scan lines stood 0.75 mm apart, not
    the ball's 0.3 mm, and nothing said so."""
    ctx = fake_ctx(tmp_path, "grbl-router")
    coarse = dome_and_box(mm=0.75, rows=60, cols=80)
    prog, section = stage.run(ctx, SimpleNamespace(relief=coarse))
    g = section["gcode"]
    assert g["resampled"]["from_mm_per_px"] == 0.75 and g["resampled"]["mm_per_px"] == 0.25
    finish = [p for p in g["passes"] if p["role"] == "finish"]
    assert finish and all(p["stepover_mm"] <= 0.3 for p in finish)
    assert g["simulation"]["max_gouge_mm"] <= 0.05
    assert g["stock_mm"][:2] == pytest.approx([coarse.width_mm, coarse.height_mm])
    (tmp_path / "fine").mkdir()
    fine = stage.run(fake_ctx(tmp_path / "fine", "grbl-router"),
                     SimpleNamespace(relief=dome_and_box(mm=0.2)))[1]["gcode"]
    assert "resampled" not in fine                        # already finer than the step-over


def test_a_long_tool_name_never_cuts_the_coordinates_off_the_message(tmp_path):
    """GRBL's 79 characters: the name was cut, then the coordinates with it (Y4 for Y40.2)."""
    z = np.full((150, 200), 3.0, np.float32)
    z[40:90, 120:170] += 4.0
    long_ball = tool("ball", 3.0, name="T2 3 mm ball nose, 2 flute carbide, upcut, long reach")
    tp = toolpath.plan(relief(z, 0.2, 3.0), cnc(tool("flat", 6.0), long_ball))
    x, y, _, _ = tp.touch_off_mm
    for split in (True, False):
        files = gcode.write(tp, tmp_path / str(split), "plateau", split_tools=split)
        msgs = [ln for f in files for ln in f.read_text().splitlines() if ln.startswith("(MSG,")]
        after = [m for m in msgs if "uncut top" in m]
        assert after and all(len(m) <= 79 for m in msgs)
        assert all(m.endswith(f"at X{x:g} Y{y:g})") or m.endswith(f"at X{x:g} Y{y:g}; resume)")
                   for m in after), after
        assert all("~" in m for m in after)                  # the name is what got shortened


def test_the_profile_s_spin_up_time_is_the_dwell_after_each_spindle_start(tmp_path):
    """A VFD spindle takes 5-10 s to reach speed; the dwell is the profile's `cnc.spinup_s`."""
    tp = toolpath.plan(dome_and_box(), cnc())
    for f in gcode.write(tp, tmp_path, "dome", spinup_s=8.0):
        text = f.read_text()
        assert "\nG4 P8\n" in text and "G4 P3" not in text
    assert profiles.load("grbl-router").cnc.spinup_s == 3.0


def test_programs_built_before_a_format_change_are_rebuilt(tmp_path, monkeypatch):
    """Same inputs, other G-code (one file per tool): the old program must not pass for up to
    date and be sent."""
    ctx = fake_ctx(tmp_path, "grbl-router")
    before = stage.fingerprint(ctx)
    monkeypatch.setattr(stage, "FORMAT", stage.FORMAT + 1)
    assert stage.fingerprint(ctx) != before


def test_a_touch_off_patch_at_the_stock_edge_stays_on_the_stock(tmp_path):
    """The edge passes through the outer samples: a patch against it is measured from there."""
    z = np.full((150, 200), 3.0, np.float32)
    z[10:140, 0:27] += 4.0                       # 5.4 mm wide, 26 mm tall, against the left edge
    tp = toolpath.plan(relief(z, 0.2, 3.0), cnc(), toolpath.Settings())
    x, y, width, z0 = tp.touch_off_mm
    assert z0 == 0.0 and width >= 5.0 and x - width / 2 >= -1e-6     # not past the edge


def test_a_floor_patch_is_one_the_roughing_really_cut_down_to(tmp_path):
    """Roughing runs on scan lines 2.4 mm apart: a slot just wider than the 6 mm flat, centred
    between two lines, is never roughed to the floor, though every pixel of it could be. Taken
    for the floor, it had the operator zero 6 mm too deep (the finish would have crashed)."""
    import dataclasses

    mm, rows, cols = 0.15, 321, 481
    z = np.full((rows, cols), 9.0, np.float32)              # a field at work Z -2
    yy, xx = np.mgrid[0:rows, 0:cols]
    z[(yy - 160) ** 2 + (xx - 60) ** 2 <= (0.5 / mm) ** 2] = 11.0     # a 1 mm peak: Z0
    z[(yy - 64) ** 2 + (xx - 400) ** 2 <= (3.25 / mm) ** 2] = 3.0      # a pocket on a scan line
    z[(np.abs(yy - 248) <= 3.4 / mm) & (xx > 120) & (xx < 320)] = 3.0  # a slot between lines
    rel = relief(z, mm, 3.0)
    tp = toolpath.plan(rel, cnc(), toolpath.Settings())
    x, y, width, fz = tp.touch_off_mm
    assert fz == tp.passes[0].levels_mm[-1] and width >= 3.0 + 2.0      # room for the ball
    roughed = simulate.simulate(rel, dataclasses.replace(tp, passes=tp.passes[:1]), 0.05)
    r0, c0 = round(rows - 1 - y / mm), round(x / mm)
    half = int(width / 2 / mm) - 1
    yy, xx = np.mgrid[-half: half + 1, -half: half + 1]
    patch = roughed.machined[r0 - half: r0 + half + 1, c0 - half: c0 + half + 1] - tp.z_top_mm
    assert np.abs(patch[yy ** 2 + xx ** 2 <= half ** 2] - fz).max() < 0.01


def test_without_rest_machining_the_build_warns_of_the_heavy_finish(tmp_path, monkeypatch):
    """The simulated cut stays the judge: were rest machining to leave a thick strip, the
    build says where the finish cuts deeper than its step-down."""
    monkeypatch.setattr(toolpath, "_rest", lambda *a, **k: ([], None))
    ctx = fake_ctx(tmp_path, "grbl-router")
    _, section = stage.run(ctx, SimpleNamespace(relief=dome_and_box()))
    g = section["gcode"]
    assert [p["role"] for p in g["passes"]] == ["rough", "finish"]
    assert g["simulation"]["cuts"][1]["removed_mm"] > 2.0
    assert any(w.startswith("a finish pass with T2 3 mm ball nose cuts up to") for w in g["warnings"])


def slot_relief(mm: float = 0.2) -> Relief:
    """A 12 mm plateau cut by two slots 4 mm wide and 5 mm deep, one along Y (across the scan
    lines) and one along X: wide enough for the 3 mm ball, too narrow for the 6 mm flat."""
    z = np.full((200, 250), 12.0, np.float32)
    z[20:180, 100:120] = 7.0
    z[140:160, 130:230] = 7.0
    return relief(z, mm, 3.0)


@pytest.mark.parametrize("direction", ["x", "y", "both"])
def test_rest_machining_takes_a_slot_the_roughing_tool_cannot_enter_in_step_downs(tmp_path,
                                                                                   direction):
    rel = slot_relief()
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))
    tp = toolpath.plan(rel, c, toolpath.Settings(direction=direction))
    roles = [p.role for p in tp.passes]
    # the flat fits nowhere below the plateau; the rest levels run on the finish's own lines
    assert roles[:5] == ["rest"] * 4 + ["finish"]
    first = "x" if direction == "both" else direction
    assert [p.direction for p in tp.passes[:5]] == [first] * 5
    if direction == "both":      # the Y finish after X: whatever X left beside the X slot
        assert all(p.role == "rest" and p.direction == "y" for p in tp.passes[5:-1])
        assert tp.passes[-1].role == "finish" and tp.passes[-1].direction == "y"
    else:
        assert len(roles) == 5
    assert tp.report["roughing"].startswith("skipped")
    rest = [p for p in tp.passes[:4]]
    assert [p.levels_mm for p in rest] == [(-1.0,), (-2.0,), (-3.0,), (-4.0,)]
    assert all(p.tool.name == "ball3" for p in rest)
    # rest runs stay in and over the slots (the ball's radius round them), never on the plateau
    mm = rel.mm_per_px
    inside = np.zeros(rel.z.shape, bool)
    inside[20 - 8: 180 + 8, 100 - 8: 120 + 8] = True
    inside[140 - 8: 160 + 8, 130 - 8: 230 + 8] = True
    for p in rest:
        for run in p.runs:
            cols = np.rint(run[:, 0] / mm).astype(int)
            rows = np.rint(rel.z.shape[0] - 1 - run[:, 1] / mm).astype(int)
            assert inside[rows, cols].all()
    # neighbouring runs are joined (up, across, down) rather than retracted: few runs a level
    assert len(rest[0].runs) <= 10
    sim = simulate.simulate(rel, tp, c.tolerance_mm)
    assert len(sim.report["cuts"]) == len(tp.passes)
    cuts = sim.report["cuts"]
    for cut in cuts:
        assert cut["removed_mm"] <= 1.0 + c.tolerance_mm, cut
    assert sim.report["max_gouge_mm"] <= c.tolerance_mm
    # the slots' floors come out at the target
    got = sim.machined[60:140, 108:112]
    assert np.abs(got - 7.0).max() <= 0.05
    files = gcode.write(tp, tmp_path, "slots")
    assert [f.name for f in files] == ["relief.gcode"]          # one tool, one file
    text = files[0].read_text()
    assert_grbl(text)
    assert text.count("\nM0\n") == 0
    assert f"(rest with ball3 3 mm ball along {first.upper()})" in text


def test_no_rest_machining_where_roughing_reaches_everywhere():
    yy, xx = np.mgrid[0:150, 0:200] * 0.2
    bump = 5.0 * np.exp(-(np.hypot(xx - 20, yy - 15) / 6.0) ** 2)
    tp = toolpath.plan(relief(3.0 + bump, 0.2, 3.0), cnc(tool("flat", 6.0), tool("ball", 3.0)))
    assert [p.role for p in tp.passes] == ["rough", "finish"]    # a gentle hill: no walls
    assert "rest" not in tp.report


def test_the_second_finishing_direction_gets_rest_levels_for_what_the_first_left(monkeypatch):
    """Along a wall 15 degrees off X, the X finish leaves a fillet the Y finish would take
    2 mm thick in one pass; rest levels on the Y lines take it in step-downs first."""
    mm = 0.15
    yy, xx = np.mgrid[0: int(30 / mm), 0: int(40 / mm)] * mm
    z = np.full(yy.shape, 3.0, np.float32)
    z[(yy - 5) > np.tan(np.radians(15)) * (xx - 10)] += 3.5
    rel = relief(z, mm, 3.0)
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))

    def cuts(tp):
        return [(p.role, p.direction, cut["removed_mm"]) for p, cut in
                zip(tp.passes, simulate.simulate(rel, tp, c.tolerance_mm).report["cuts"])]

    tp = toolpath.plan(rel, c, toolpath.Settings(direction="both"))
    got = cuts(tp)
    assert [(r, d) for r, d, _ in got if r == "rest"] == [("rest", "x")] * 3 + [("rest", "y")] * 2
    assert all(m <= 1.0 + c.tolerance_mm for r, _, m in got if r != "rough"), got
    assert got[-1][:2] == ("finish", "y")
    # without the Y levels, the Y finish would take more than twice its step-down
    real = toolpath._rest
    monkeypatch.setattr(toolpath, "_rest", lambda *a, **k: ([], None) if a[-1] == "y" else real(*a, **k))
    assert cuts(toolpath.plan(rel, c, toolpath.Settings(direction="both")))[-1][2] > 2.0


def test_the_build_warns_when_the_ball_takes_the_whole_depth(tmp_path):
    ctx = fake_ctx(tmp_path, "grbl-router", options={"rough": False})
    _, section = stage.run(ctx, SimpleNamespace(relief=dome_and_box()))
    g = section["gcode"]
    assert g["files"] == ["relief.gcode"] and g["passes"][0]["role"] == "rest"
    assert any("a flat end mill roughing first would be much faster" in w for w in g["warnings"])
    assert not any("cuts up to" in w for w in g["warnings"])


def ball_cuts(rel, c, **settings):
    tp = toolpath.plan(rel, c, toolpath.Settings(**settings))
    sim = simulate.simulate(rel, tp, c.tolerance_mm)
    assert sim.report["max_gouge_mm"] <= c.tolerance_mm
    return tp, [cut["removed_mm"] for cut in sim.report["cuts"] if cut["role"] != "rough"]


@pytest.mark.parametrize("direction", ["y", "both"])
def test_rows_between_the_scan_lines_get_no_thicker_cut(direction):
    """At 0.1 mm pixels the 0.3 mm step-over leaves two rows between scan lines: beside a slot
    along X they hold a sliver 4 mm tall that a Y finish took in one pass (3.7-4.0 mm)."""
    z = np.full((200, 250), 12.0, np.float32)
    z[80:120, 30:220] = 7.0                        # 4 mm wide, 5 mm deep, along X
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))
    _, cuts = ball_cuts(relief(z, 0.1, 3.0), c, direction=direction)
    assert max(cuts) <= 1.0 + c.tolerance_mm, cuts


def test_the_finish_s_links_along_the_edge_take_no_more_than_a_step_down():
    """A slot open at the relief's edge: the finish steps from line to line along the edge,
    over rows no rest level visited (1.17 mm in one pass at a 1.5 mm step-over, before)."""
    z = np.full((160, 200), 12.0, np.float32)
    z[60:110, 0:120] = 7.0
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))
    _, cuts = ball_cuts(relief(z, 0.1, 3.0), c, stepover_mm=1.5)
    assert max(cuts) <= 1.0 + c.tolerance_mm, cuts


def test_rest_levels_stay_down_between_runs_however_deep():
    """A pocket 11.5 mm deep: each level's runs are chained round the walls and joined just
    over the stock the level before left, not climbing back to the roughed stock (which made
    the deepest levels' links rise 10 mm and more each, 52 minutes of rest machining)."""
    z = np.full((200, 250), 12.0, np.float32)
    z[50:150, 50:200] = 0.5
    c = cnc(tool("flat", 6.0), tool("ball", 3.0, stepdown_mm=1.0))
    tp, cuts = ball_cuts(relief(z, 0.2, 0.5), c)
    assert max(cuts) <= 1.0 + c.tolerance_mm
    rest = [p for p in tp.passes if p.role == "rest"]
    assert len(rest) == 11 and all(len(p.runs) <= 4 for p in rest)
    climbs = [sum(float(np.clip(np.diff(r[:, 2]), 0, None).sum()) for r in p.runs) for p in rest]
    assert max(climbs) < 2.0 * climbs[0], climbs
    assert sum(stage.pass_time(p, 5.0, 3000.0)[1] for p in rest) < 1200      # 3090 s before


def test_a_join_between_rest_runs_clears_every_pixel_it_passes_near():
    """A diagonal join whose pixels, rasterised one way, missed the one at a wall's top edge the
    simulation's rasterisation hit: it crossed 0.45 mm into the relief (found by fuzzing)."""
    mm, rows, cols = 0.2, 176, 179
    a, b = np.array([[34.6, 19.2, -1.0]]), np.array([[33.8, 18.8, -1.0]])
    tip = np.full((rows, cols), -5.0, np.float32)
    tip[80, 170] = -0.55                 # the wall's edge, on a pixel the simulation visits
    assert simulate.tip_field([np.vstack([a, b])], (rows, cols), mm)[80, 170] < 1e8
    stock = np.full((rows, cols), -5.0, np.float32)
    (run,) = toolpath._linked([a, b], stock, tip, (0, 0), rows, tool("ball", 2.0), mm, 10.0)
    assert run[1:3, 2].tolist() == [-0.55, -0.55]


def test_the_fingerprint_records_the_settings_as_given_not_the_defaults(tmp_path):
    """Builds made before the settings became a dataclass recorded [gcode] and the options as
    given. Recording every default as well changed every job's fingerprint with nothing
    changed (FORMAT is what marks other G-code from the same inputs): each job's G-code was
    rebuilt, a PrusaSlicer file with a new timestamp in it, so that the journal of a print
    stopped before the upgrade no longer matched it and `send --resume` refused."""
    ctx = fake_ctx(tmp_path, "grbl-router", {"stepover_mm": 1, "direction": "both"},
                   {"rough": False, "allowance_mm": None})
    assert stage.fingerprint(ctx)["settings"] == {"stepover_mm": 1, "direction": "both",
                                                  "rough": False}
    assert stage.settings(ctx).toolpath.stepover_mm == 1.0      # the settings still parsed
    for profile in ("grbl-router", "prusa-mk4"):
        assert stage.fingerprint(fake_ctx(tmp_path, profile))["settings"] == {}


def test_a_setting_given_at_its_default_or_unread_by_the_machine_keeps_the_gcode_up_to_date(
        tmp_path):
    """`gcode JOB --direction x` (or `--allowance 0.3`, `rough = true`, ...) makes the G-code
    that no option makes, but the record held it, so giving it and leaving it out in turn
    rebuilt the mill's toolpath and simulated cut every time (minutes on a 24 MP job); and a
    printer, which reads no [gcode] key, sliced again after a mill's `direction` was edited."""
    defaults = {"direction": "x", "allowance_mm": 0.3, "rough": True, "simulate": True,
                "rapid_mm_min": 3000}
    ctx = fake_ctx(tmp_path, "grbl-router", {"rapid_mm_min": 3000.0}, defaults)
    assert stage.fingerprint(ctx) == stage.fingerprint(fake_ctx(tmp_path, "grbl-router"))
    # other values still count, and split_tools at all (its default depends on the tools)
    ctx = fake_ctx(tmp_path, "grbl-router", {"split_tools": True}, {"direction": "y"})
    assert stage.fingerprint(ctx)["settings"] == {"split_tools": True, "direction": "y"}
    for profile in ("prusa-mk4", "polyjet"):
        ctx = fake_ctx(tmp_path, profile, {"direction": "both", "stepover_mm": 0.5})
        assert stage.fingerprint(ctx) == stage.fingerprint(fake_ctx(tmp_path, profile))
    with pytest.raises(StiacciatoError, match="gcode.direction"):   # and still checked
        stage.fingerprint(fake_ctx(tmp_path, "prusa-mk4", {"direction": "z"}))


def test_a_finish_cut_half_a_millimetre_too_deep_is_reported_as_a_gouge():
    """The simulation measures gouges, not only material left: the same finish 0.5 mm lower."""
    import dataclasses

    rel, c = dome_and_box(), cnc()
    tp = toolpath.plan(rel, c, toolpath.Settings(direction="x"))
    before = simulate.simulate(rel, tp, c.tolerance_mm).report["max_gouge_mm"]
    assert before <= c.tolerance_mm
    low = tuple(dataclasses.replace(p, runs=tuple(r - [0.0, 0.0, 0.5] for r in p.runs))
                if p.role == "finish" else p for p in tp.passes)
    rep = simulate.simulate(rel, dataclasses.replace(tp, passes=low), c.tolerance_mm).report
    assert 0.5 <= rep["max_gouge_mm"] <= 0.5 + before + 1e-3
    assert not rep["gouges_within_tolerance"]


@pytest.mark.parametrize("direction", ["x", "y"])
def test_the_finish_reaches_both_edges_whatever_the_step_over(direction):
    """1 mm step-over on 0.2 mm pixels: every 5th row (column), and the last one too, though
    199 is no multiple of 5 (else a strip along the edge would keep its stock)."""
    rel = dome_and_box()
    tp = toolpath.plan(rel, cnc(), toolpath.Settings(direction=direction, stepover_mm=1.0))
    fin = [p for p in tp.passes if p.role == "finish"]
    assert len(fin) == 1 and fin[0].stepover_mm == pytest.approx(1.0)
    across = np.unique(np.concatenate(fin[0].runs)[:, 1 if direction == "x" else 0])
    n = rel.z.shape[0 if direction == "x" else 1]
    lines = np.append(np.arange(0, n, 5), n - 1)
    if direction == "x":                               # rows count down from Y's top edge
        lines = n - 1 - lines
    assert np.array_equal(across, np.round(np.sort(lines) * 0.2, 3))


def test_the_simulation_reuses_the_plan_s_finishing_tips_to_the_bit():
    # the reach (what the ball cannot remove) sweeps the plan's compensated tips instead of
    # compensating the target again: the same array, so the same report
    import dataclasses
    rel = dome_and_box()
    c = cnc()
    tp = toolpath.plan(rel, c, toolpath.Settings(direction="x"))
    work = np.asarray(rel.z, np.float32) - np.float32(tp.z_top_mm)
    from stiacciato.fab.tools import compensate
    assert np.array_equal(tp.finish_tips, compensate(work, tp.passes[-1].tool, tp.mm_per_px))
    again = simulate.simulate(rel, dataclasses.replace(tp, finish_tips=None), c.tolerance_mm)
    sim = simulate.simulate(rel, tp, c.tolerance_mm)
    assert sim.report == again.report and np.array_equal(sim.machined, again.machined)
    assert sim.report["unreachable_share"] > 0
