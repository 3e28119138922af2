"""Machine profiles: every shipped one loads; unknown keys and impossible values are refused."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from stiacciato import profiles
from stiacciato.errors import StiacciatoError

SHIPPED = {"prusa-mk4": "fdm", "ender-3": "fdm", "marlin-printer": "fdm", "grbl-router": "cnc",
           "polyjet": "mesh"}


def test_shipped_profiles_load_with_their_figures():
    names = {p.stem for p in profiles.available()}
    assert set(SHIPPED) <= names
    for name, kind in SHIPPED.items():
        p = profiles.load(name)
        assert p.kind == kind
        assert p.min_relief_mm == pytest.approx(0.4)          # the paper, section 2.7
        assert p.tactile_min_mm >= 0.4
        assert p.max_span_mm > 0
    assert profiles.load("prusa-mk4").work_area_mm == (250.0, 210.0, 220.0)
    assert profiles.load("ender-3").work_area_mm[:2] == (220.0, 220.0)
    router = profiles.load("grbl-router")
    assert {t.shape for t in router.cnc.tools} == {"flat", "ball", "v"}
    assert router.serial.protocol == "grbl"
    assert profiles.load("marlin-printer").serial.protocol == "marlin"
    x, y, _ = profiles.load("polyjet").work_area_mm
    assert x >= 460 and y >= 240                              # the paper's Fig. 8 model fits


def test_fdm_tactile_minimum_spans_two_layers(tmp_path: Path):
    path = tmp_path / "thick.toml"
    path.write_text('kind = "fdm"\nwork_area_mm = [200, 200, 200]\n'
                    '[fdm]\nnozzle_mm = 0.6\nlayer_height_mm = 0.3\n')
    assert profiles.load(path).tactile_min_mm == pytest.approx(0.6)


CNC = ('kind = "cnc"\nwork_area_mm = [600, 400, 80]\n[cnc]\nsafe_z_mm = 5\n'
       'stock_thickness_mm = 20\n{extra}[[cnc.tools]]\nname = "T1"\nshape = "flat"\n'
       'diameter_mm = 6\nflute_length_mm = 22\nstepover_mm = 2.4\nfeed_mm_min = 1200\n'
       'spindle_rpm = 18000\n{tool}')


def _cnc_tool_defaults(text: str) -> str:
    """The CNC text with the tool keys a case does not set."""
    for key, value in (("stepdown_mm", "2"), ("plunge_mm_min", "300")):
        if f"{key} =" not in text:
            text += f"{key} = {value}\n"
    return text


@pytest.mark.parametrize("text, words", [
    ('kind = "fdm"\nwork_area_mm = [200, 200, 200]\ncolour = "red"\n'
     '[fdm]\nnozzle_mm = 0.4\nlayer_height_mm = 0.2\n', "unknown key 'colour'"),
    ('kind = "mesh"\nwork_area_mm = [200, 200]\n', "work_area_mm"),
    ('kind = "mesh"\nwork_area_mm = [200, 200, 200]\nmin_relief_mm = -0.4\n', "min_relief_mm"),
    ('kind = "laser"\nwork_area_mm = [200, 200, 200]\n', "kind must be"),
    ('kind = "fdm"\nwork_area_mm = [200, 200, 200]\n[fdm]\nnozzle_mm = 0.4\n'
     'layer_height_mm = 0.5\n', "thicker than the nozzle"),
    # it was taken and did nothing: PrusaSlicer places the part by its .ini's bed_shape
    ('kind = "fdm"\nwork_area_mm = [200, 200, 200]\n[fdm]\nnozzle_mm = 0.4\n'
     'layer_height_mm = 0.2\nbed_origin_mm = [10, 10]\n', "unknown key 'fdm.bed_origin_mm'"),
    ('kind = "fdm"\nwork_area_mm = [200, 200, 200]\n[fdm]\nnozzle_mm = 0.4\n'
     'layer_height_mm = 0.2\nmargin_mm = -1\n', "fdm.margin_mm' must be a number from 0"),
    ('kind = "fdm"\nwork_area_mm = [200, 200, 200]\n[fdm]\nnozzle_mm = 0.4\n'
     'layer_height_mm = 0.2\nmargin_mm = 50\n', "a quarter of the bed's smaller side, not 50"),
    (CNC.format(extra="spinup_s = -3\n", tool=""), "cnc.spinup_s' must be a positive number"),
    (CNC.format(extra="", tool="stepdown_mm = 30\n"), "stepdown_mm \\(30\\) is deeper than the flutes"),
    (CNC.format(extra="", tool="plunge_mm_min = 5000\n"), "faster than the cutting feed"),
    (CNC.format(extra="", tool="stepdown_mm = 0.001\n"), "stepdown_mm 0.001 is below 0.05 mm"),
    (CNC.format(extra="", tool="").replace("spindle_rpm = 18000", "spindle_rpm = 1e9"),
     "spindle_rpm 1e\\+09 is beyond any spindle"),
    (CNC.format(extra="", tool="").replace("stepover_mm = 2.4", "stepover_mm = 7"),
     "stepover_mm \\(7\\) is wider than the tool"),
])
def test_bad_profiles_are_refused(tmp_path: Path, text: str, words: str):
    path = tmp_path / "bad.toml"
    path.write_text(_cnc_tool_defaults(text) if text.startswith('kind = "cnc"') else text)
    with pytest.raises(StiacciatoError, match=words) as err:
        profiles.load(path)
    assert "bad.toml" in str(err.value)


def test_profiles_command_lists_every_profile():
    from stiacciato.cli import main

    result = CliRunner().invoke(main, ["profiles", "--plain"])
    assert result.exit_code == 0, result.output
    for name in SHIPPED:
        assert name in result.output
    assert "250 x 210 x 220" in result.output
    assert "\tPrusa MK4 FDM printer, 0.4 mm nozzle, 0.15 mm layers\n" in result.output
    table = CliRunner().invoke(main, ["profiles"])             # the table, then a line each
    assert table.exit_code == 0, table.output
    assert "grbl-router: GRBL CNC router, 600 x 400 x 80 mm, 20 mm MDF/hardwood stock" \
        in table.output


def test_the_table_never_breaks_a_profile_name_or_a_work_area(monkeypatch: pytest.MonkeyPatch):
    """On an 80-column terminal (or a pipe, which rich takes as 80) the table folded
    `marlin-printer` into `marlin-prin` over `ter`, and the work areas likewise: the name a
    user copies into --profile was not on any one line."""
    from stiacciato.cli import main

    monkeypatch.setenv("COLUMNS", "80")
    table = CliRunner().invoke(main, ["profiles"])
    assert table.exit_code == 0, table.output
    cells = [[c.strip() for c in line.split("│")[1:4]] for line in table.output.splitlines()
             if line.startswith("│ ") and not line.startswith("│  ")]
    assert [c[0] for c in cells] == sorted(SHIPPED)
    assert ["marlin-printer", "fdm", "235 x 235 x 250"] in cells
    assert max(len(line) for line in table.output.splitlines()) <= 80


def test_a_job_s_profile_path_is_the_job_folder_s_and_an_option_s_the_working_folder_s(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """What a job builds with must not depend on where it is built from."""
    from stiacciato import pipeline
    from conftest import write_job
    from test_heightmap import SHAPES, TOML

    text = (profiles.PROFILES_DIR / "polyjet.toml").read_text()
    job = write_job(tmp_path / "job", 'profile = "prof/p.toml"\n' + TOML, SHAPES)
    (job / "prof").mkdir()
    (job / "prof" / "p.toml").write_text(text.replace('name = "polyjet"', 'name = "job-s"'))
    (tmp_path / "prof").mkdir()
    (tmp_path / "prof" / "p.toml").write_text(text.replace('name = "polyjet"', 'name = "cwd-s"'))
    monkeypatch.chdir(tmp_path)
    assert pipeline.build(job, until="relief").report["relief"]["profile"] == "job-s"
    (job / "prof" / "p.toml").unlink()                   # not taken from the working folder
    with pytest.raises(StiacciatoError, match=r"prof/p.toml: no such profile file"):
        pipeline.build(job, until="relief")
    r = pipeline.build(job, until="relief", profile="prof/p.toml")      # an option: from here
    assert r.report["relief"]["profile"] == "cwd-s"


def test_profiles_ship_inside_the_package():
    """A plain `pip install` (not editable) carries only the package: the profiles must be in it
    and named in pyproject's package data."""
    import tomllib

    import stiacciato

    assert profiles.PROFILES_DIR.parent == Path(stiacciato.__file__).resolve().parent
    names = {p.name for p in profiles.PROFILES_DIR.iterdir()}
    assert {"prusa-mk4.toml", "prusa-mk4.ini", "grbl-router.toml"} <= names
    pyproject = tomllib.loads((Path(stiacciato.__file__).resolve().parents[2] / "pyproject.toml")
                              .read_text())
    data = pyproject["tool"]["setuptools"]["package-data"]["stiacciato"]
    assert {"profiles.d/*.toml", "profiles.d/*.ini"} <= set(data)


def test_a_misspelt_profile_gets_the_closest_name():
    with pytest.raises(StiacciatoError, match=r"no profile 'prusa-mk5'; did you mean "
                       r"'prusa-mk4'\? \(known: ender-3, grbl-router"):
        profiles.load("prusa-mk5")


def test_a_missing_profile_file_is_named_as_a_file(tmp_path):
    with pytest.raises(StiacciatoError, match=r"nope.toml: no such profile file"):
        profiles.load(tmp_path / "nope.toml")
