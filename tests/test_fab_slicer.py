"""FDM: PrusaSlicer slices the relief; layer count, estimates, bed fit, missing executable."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import trimesh
from click.testing import CliRunner

from stiacciato import profiles
from stiacciato.cli import main
from stiacciato.errors import StiacciatoError
from stiacciato.fab import slicer, stage

needs_slicer = pytest.mark.skipif(shutil.which("prusa-slicer") is None,
                                  reason="prusa-slicer not installed (CI installs it with apt)")


def stepped_plate(path: Path, size=(30.0, 20.0), base=2.0, step=1.2) -> tuple[float, float, float]:
    """A plate with a raised block on half of it: the smallest step is `step`."""
    plate = trimesh.creation.box((size[0], size[1], base))
    plate.apply_translation((size[0] / 2, size[1] / 2, base / 2))
    block = trimesh.creation.box((size[0] / 2, size[1], step))
    block.apply_translation((size[0] * 0.75, size[1] / 2, base + step / 2 - 1e-3))
    mesh = trimesh.util.concatenate([plate, block])
    mesh.export(path)
    return size[0], size[1], base + step


def ctx_for(tmp_path: Path, profile: str):
    out = tmp_path / "stage"
    out.mkdir(exist_ok=True)
    return SimpleNamespace(profile=profiles.load(profile), options={},
                           config=SimpleNamespace(path=tmp_path / "job.toml", title="t",
                                                  tables={}),
                           stage_dir=out, out_dir=out, progress=lambda m, f=None: None)


@needs_slicer
@pytest.mark.parametrize("profile", ["prusa-mk4", "ender-3"])
def test_prusaslicer_layers_match_the_relief_height(tmp_path, profile):
    stl = tmp_path / "relief.stl"
    size = stepped_plate(stl)
    ctx = ctx_for(tmp_path, profile)
    verts = trimesh.load(stl).vertices
    prog, section = stage.run(ctx, SimpleNamespace(stl=stl, vertices=verts, relief=None))
    g = section["gcode"]
    layer = ctx.profile.fdm.layer_height_mm
    assert prog.kind == "fdm" and prog.files[0].is_file()
    assert g["layers"] == slicer.expected_layers(size[2], layer, g["first_layer_height_mm"])
    assert g["first_layer_height_mm"] + (g["layers"] - 1) * layer == pytest.approx(size[2], abs=layer)
    assert g["print_time_s"] > 0 and g["filament_mm"] > 0 and g["filament_g"] > 0
    # the part sits in the middle of the bed
    (x0, y0, x1, y1), _ = slicer.bed(ctx.profile, slicer.read_ini(ctx.profile.fdm.slicer_config))
    bx = g["bounds_mm"]["X"]
    assert x0 <= bx[0] and bx[1] <= x1


@needs_slicer
def test_a_relief_that_fits_only_turned_is_turned(tmp_path):
    stl = tmp_path / "relief.stl"
    size = stepped_plate(stl, size=(200.0, 240.0), base=1.0, step=0.6)   # MK4 bed: 250 x 210
    rep = slicer.slice_solid(stl, tmp_path / "r.gcode", profiles.load("prusa-mk4"), size)
    assert rep["rotated_90"] is True


@needs_slicer
def test_a_relief_that_keeps_its_margins_only_turned_is_turned(tmp_path):
    """205 mm fits the MK4's 210 mm y as it is, but not the 194 mm its 8 mm margins leave."""
    stl = tmp_path / "relief.stl"
    size = stepped_plate(stl, size=(190.0, 205.0), base=1.0, step=0.6)
    rep = slicer.slice_solid(stl, tmp_path / "r.gcode", profiles.load("prusa-mk4"), size)
    assert rep["rotated_90"] is True
    small = stepped_plate(stl, size=(100.0, 80.0), base=1.0, step=0.6)
    assert slicer.slice_solid(stl, tmp_path / "s.gcode", profiles.load("prusa-mk4"),
                              small)["rotated_90"] is False


def test_refuses_a_relief_larger_than_the_bed(tmp_path):
    with pytest.raises(StiacciatoError, match="does not fit the prusa-mk4 bed"):
        slicer.slice_solid(tmp_path / "x.stl", tmp_path / "x.gcode", profiles.load("prusa-mk4"),
                           (300.0, 240.0, 5.0))
    assert not (tmp_path / "x.gcode").exists()


def test_refuses_layers_too_thick_for_the_smallest_step(tmp_path):
    with pytest.raises(StiacciatoError, match="at least two layers"):
        slicer.slice_solid(tmp_path / "x.stl", tmp_path / "x.gcode", profiles.load("ender-3"),
                           (50.0, 50.0, 5.0), smallest_step_mm=0.3)


def test_refuses_when_prusaslicer_is_missing(tmp_path):
    prof = profiles.load("prusa-mk4")
    with pytest.raises(StiacciatoError, match="apt-get install prusa-slicer"):
        slicer.find_executable(prof, env={"PATH": str(tmp_path)})
    with pytest.raises(StiacciatoError, match="not found at '/nowhere/prusa-slicer'"):
        slicer.find_executable(prof, env={"PATH": "", slicer.ENV: "/nowhere/prusa-slicer"})
    stl = tmp_path / "relief.stl"
    size = stepped_plate(stl)
    with pytest.raises(StiacciatoError, match="PrusaSlicer is not installed"):
        slicer.slice_solid(stl, tmp_path / "r.gcode", prof, size, env={"PATH": str(tmp_path)})
    assert not (tmp_path / "r.gcode").exists()


def test_gcode_info_reads_lines_bounds_and_time(tmp_path):
    f = tmp_path / "t.gcode"
    f.write_text("(square)\nG21 G90\nG0 Z5\nG0 X0 Y0\nG1 Z-1 F60\nG1 X10 F600\nY10\nX0\nY0\n"
                 "G0 Z5\nG4 P2\nM30\n")
    result = CliRunner().invoke(main, ["gcode-info", str(f), "--rapid", "600"])
    assert result.exit_code == 0, result.output
    assert "12 lines" in result.output
    from stiacciato.fab.info import info
    i = info(f, rapid_mm_min=600)
    assert i["bounds_mm"] == {"X": [0, 10], "Y": [0, 10], "Z": [-1, 5]}
    assert i["feed_length_mm"] == 46.0
    # 6 mm plunge at 60 + 40 mm at 600 mm/min, 11 mm of rapids at 600, a 2 s dwell
    assert i["estimated_time_s"] == pytest.approx(6 + 4 + 1.1 + 2, abs=0.05)


def test_gcode_info_on_a_missing_file_is_one_line(tmp_path):
    result = CliRunner().invoke(main, ["gcode-info", str(tmp_path / "none.gcode")])
    assert result.exit_code == 2
    assert result.stderr.startswith("stiacciato: error: ")


def test_expected_layers_round_the_top_to_the_nearest_layer():
    """PrusaSlicer 2.5 at 0.2 mm first + 0.15 mm layers, measured on boxes of these heights."""
    made = {0.2: 1, 0.25: 1, 0.3: 2, 2.0: 13, 2.05: 13, 2.1: 14, 2.2: 14, 3.07: 20, 3.125: 21,
            5.0: 33}
    assert {h: slicer.expected_layers(h, 0.15, 0.2) for h in made} == made


@needs_slicer
@pytest.mark.parametrize("height", [2.05, 3.125])
def test_prusaslicer_makes_the_layers_expected_between_two_layer_tops(tmp_path, height):
    stl = tmp_path / "box.stl"
    trimesh.creation.box((20.0, 20.0, height)).apply_translation((10, 10, height / 2)).export(stl)
    ctx = ctx_for(tmp_path, "prusa-mk4")
    verts = trimesh.load(stl).vertices
    g = stage.run(ctx, SimpleNamespace(stl=stl, vertices=verts, relief=None))[1]["gcode"]
    assert g["layers"] == g["expected_layers"] == {2.05: 13, 3.125: 21}[height]


def test_a_first_layer_given_as_a_share_of_the_layer_is_that_share():
    from stiacciato.fab import slicer

    # PrusaSlicer's ini takes first_layer_height in mm or as a percentage of layer_height
    assert slicer.first_layer({"first_layer_height": "150%"}, 0.2) == pytest.approx(0.3)
    assert slicer.first_layer({"first_layer_height": "0.25"}, 0.2) == 0.25
    assert slicer.first_layer({}, 0.15) == 0.2
    assert slicer.expected_layers(2.05, 0.15, slicer.first_layer({"first_layer_height": "0.2"}, 0.15)) == 13
