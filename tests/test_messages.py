"""Refusals that say where the mistake is: job.toml for region errors (check and build alike),
the near-miss label for a misspelt one, the option for a size given on the command line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from stiacciato.job.names import did_you_mean
from stiacciato.relief.settings import parse
from conftest import REPO, poly
from test_review_refusals import BASE, job, refused, run   # the same small job, the same checks

BOX = [[100, 200], [150, 250]]


# --- 1. every region refusal of the scene names job.toml, from check as from build ----------

REGION_MISTAKES = {
    "cycle (hierarchy)": (
        '[regions.a]\ntype = "frontal"\non = "b"\n[regions.b]\ntype = "frontal"\non = "a"\n',
        [poly("a", BOX, "rectangle"), poly("b", [[300, 200], [350, 250]], "rectangle")],
        "region 'a'", "touching planes form a cycle: a on b on a"),
    "master not in the segmentation (hierarchy)": (
        '[regions.a]\ntype = "frontal"\non = "ghost"\n', [poly("a", BOX, "rectangle")],
        "region 'a'", "stands on 'ghost'"),
    "unclassifiable (classify)": (
        '[regions.a]\non = "floor"\n', [poly("a", [[20, 300], [60, 350]], "rectangle")],
        "region 'a'", "cannot be classified"),
    "no pixel on its side of V (contacts)": (
        '[regions.a]\ntype = "vertical-left"\non = "floor"\n',
        [poly("a", [[400, 200], [450, 250]], "rectangle")],
        "region 'a'", "no pixel on the left of V"),
    "reference on the horizon (planes)": (
        '[regions.a]\ntype = "horizontal-lower"\nheight = 0.5\n',
        [poly("a", [[400, 50], [450, 100]], "rectangle")],
        "region 'a'", "lies on the horizon"),
    "reference on the vertical through V (planes)": (
        '[regions.a]\ntype = "vertical-left"\nheight = 0.5\n',
        [poly("a", [[300, 200], [350, 250]], "rectangle")],
        "region 'a'", "lies on the vertical through V (x = 300)"),
    "vertical slave of a plane other than the main one (heightmap)": (
        '[regions.w]\ntype = "vertical-left"\nheight = 0.5\n'
        '[regions.s]\ntype = "vertical-left"\non = "w"\n',
        [poly("w", [[20, 150], [120, 250]], "rectangle"),
         poly("s", [[40, 170], [80, 210]], "rectangle")],
        "region 's'", "is a vertical-left plane on 'w' (not the main plane): no rule gives"),
    "no contact rule (heightmap)": (
        '[regions.f]\ntype = "frontal"\non = "floor"\n'
        '[regions.t]\ntype = "horizontal-lower"\non = "f"\n',
        [poly("f", [[400, 260], [500, 320]], "rectangle"),
         poly("t", [[400, 240], [500, 259]], "rectangle")],
        "region 't'", "give contact = [x, y]"),
    "height_at outside (heightmap)": (
        '[regions.a]\ntype = "frontal"\nheight_at = [900, 10]\n', [poly("a", BOX, "rectangle")],
        "region 'a'", "lies outside the image"),
    "label without a table (heightmap)": (
        "", [poly("a", BOX, "rectangle")], "region 'a'", "has no table in job.toml"),
}


@pytest.mark.parametrize("command", ["check", "build"])
@pytest.mark.parametrize("mistake", list(REGION_MISTAKES))
def test_region_refusals_name_job_toml(tmp_path, mistake, command):
    tables, shapes, region, needle = REGION_MISTAKES[mistake]
    root = job(tmp_path, BASE + tables, shapes)
    refused(run(command, root), f"{root / 'job.toml'} {region}: ", needle)


def test_parallel_lines_drawn_in_labelme_name_regions_json(tmp_path):
    """V's lines were all drawn in LabelMe: job.toml holds none of them, so it is not named."""
    toml = BASE.replace("vanishing_point = [300, 100]\n", "")
    lines = [poly("vanishing", [[0, 300], [200, 200]], "line"),
             poly("vanishing", [[0, 350], [200, 250]], "line")]
    root = job(tmp_path, toml, lines)
    refused(run("check", root), f"{root / 'regions.json'}: ", "parallel")


@pytest.mark.parametrize("typed, meant", [("flor", "floor"), ("Floor", "floor"),
                                          ("floor ", "floor")])
def test_a_misspelt_master_gets_did_you_mean(tmp_path, typed, meant):
    toml = BASE + f'[regions.boy]\ntype = "frontal"\non = "{typed}"\n'
    root = job(tmp_path, toml, [poly("boy", BOX, "rectangle")])
    err = refused(run("check", root), f"{root / 'job.toml'} region 'boy': ",
                  f"stands on {typed!r}" if typed != typed.strip() else f"stands on '{typed}'",
                  f"did you mean {meant!r}?")
    assert err.count("did you mean") == 1


def test_no_suggestion_when_nothing_is_close(tmp_path):
    toml = BASE + '[regions.boy]\ntype = "frontal"\non = "zzzzzz"\n'
    err = refused(run("check", job(tmp_path, toml, [poly("boy", BOX, "rectangle")])),
                  "stands on 'zzzzzz'")
    assert "did you mean" not in err


# --- 2. a table whose label LabelMe spells differently ---------------------------------------

def test_a_trailing_space_in_the_labelme_label(tmp_path):
    toml = BASE + '[regions.bird]\ntype = "frontal"\nheight = 0.35\n'
    root = job(tmp_path, toml, [poly("bird ", BOX, "rectangle")])
    refused(run("check", root), f"{root / 'job.toml'} region 'bird': ",
            "has a table in job.toml but no shape in regions.json",
            "its labels without a table: 'bird '", "did you mean 'bird '?")


def test_a_misspelt_labelme_label_lists_the_labels_without_a_table(tmp_path):
    toml = BASE + '[regions.bird]\ntype = "frontal"\nheight = 0.35\n'
    shapes = [poly("brid", BOX, "rectangle"), poly("tree", [[300, 200], [350, 250]], "rectangle")]
    refused(run("build", job(tmp_path, toml, shapes)),
            "its labels without a table: 'brid', 'tree'", "did you mean 'brid'?")


def test_a_table_too_many_when_every_label_has_one(tmp_path):
    toml = BASE + '[regions.bird]\ntype = "frontal"\nheight = 0.35\n'
    err = refused(run("check", job(tmp_path, toml)), "region 'bird'",
                  "every label in regions.json has a table")
    assert "did you mean" not in err


def test_did_you_mean():
    assert did_you_mean("flor", ["floor", "wall"]) == "; did you mean 'floor'?"
    assert did_you_mean("bird", ["bird ", "birds"]).startswith("; did you mean 'bird '?")
    assert did_you_mean("bird", ["bird"]) == ""          # itself is no suggestion
    assert did_you_mean("xyz", ["floor"]) == ""
    # a name cut short: the one candidate it begins (difflib finds 'grbl' too far from it)
    assert did_you_mean("grbl", ["ender-3", "grbl-router", "polyjet"]) == \
        "; did you mean 'grbl-router'?"
    assert did_you_mean("pr", ["prusa-mk4"]) == ""              # too short to say
    assert did_you_mean("mar", ["marlin-printer", "marble-mill"]) == ""   # two begin so


# --- 3. a contact point far outside the picture (jobs/piazza, 1200 x 800) --------------------

LAMP = "contact = [600, 65.71]"


@pytest.fixture
def piazza(tmp_path) -> Path:
    root = tmp_path / "piazza"
    shutil.copytree(REPO / "jobs" / "piazza", root, ignore=shutil.ignore_patterns("out"))
    assert LAMP in (root / "job.toml").read_text()
    return root


def _lamp_contact(root: Path, point: str) -> None:
    toml = root / "job.toml"
    toml.write_text(toml.read_text().replace(LAMP, f"contact = {point}"))


@pytest.mark.parametrize("command", ["check", "build"])
@pytest.mark.parametrize("point, shown, why", [
    ("[6000, 65.71]", "[6000, 65.71]", "x = 6000 is beyond -1200..2400"),
    ("[-1300, 65.71]", "[-1300, 65.71]", "x = -1300 is beyond -1200..2400"),
    ("[600, 1700]", "[600, 1700]", "y = 1700 is beyond -800..1600"),
    ("[600, -6571]", "[600, -6571]", "y = -6571 is beyond -800..1600"),
    # beyond cv2's int32: `check` warned, `build` ended in a traceback drawing the overview
    ("[1e12, 65.71]", "[1e+12, 65.71]", "x = 1e+12 is beyond -1200..2400"),
])
def test_a_mistyped_contact_far_outside_is_built_and_warned(piazza, command, point, shown, why):
    """The spec bounds no contact (the master's function is evaluated anywhere), so an outside
    implementation builds it: so does this one, naming the likely typo in the warnings."""
    _lamp_contact(piazza, point)
    result = run(command, piazza, *(["--until", "heightmap"] if command == "build" else []))
    assert result.exit_code == 0, result.output
    warning = (f"warning: region 'lamp': contact {shown} lies farther outside the 1200x800 "
               f"picture than its own size ({why}): a mistyped coordinate?")
    assert warning in result.output, result.output
    if command == "build":
        rep = json.loads((piazza / "out" / "report.json").read_text())
        assert rep["regions"]["lamp"]["contact"] == json.loads(shown)
        assert any("lies farther outside" in w for w in rep["warnings"])


@pytest.mark.parametrize("point", ["[600, -100]", "[-1200, 65.71]", "[2400, 65.71]"])
def test_a_contact_a_little_outside_the_frame_is_accepted(piazza, point):
    """The frame may cut what the region stands on: up to a picture's size outside is fine."""
    _lamp_contact(piazza, point)
    result = run("check", piazza)
    assert result.exit_code == 0, result.output
    assert "lies farther outside" not in result.output


# --- 4. sizes given on the command line are the option's, not job.toml's ---------------------

def test_width_and_height_options_name_the_options(tmp_path):
    root = job(tmp_path, BASE)                           # no [relief] table at all
    err = refused(run("build", root, "--width-mm", 300, "--height-mm", 300),
                  "give --width-mm or --height-mm, not both")
    assert "job.toml" not in err and "[relief]" not in err


@pytest.mark.parametrize("args, needle", [
    (["--depth-mm", 70, "--profile", "grbl-router"],
     "base_mm + --depth-mm = 73 mm is 53.00 mm over the grbl-router stock thickness (20 mm, its cnc.stock_thickness_mm)"),
    (["--depth-mm", 300], "base_mm + --depth-mm = 303 mm is 83.00 mm over the prusa-mk4"),
    (["--depth-mm", 0.1], "--depth-mm 0.1 is below the prusa-mk4 minimum perceivable relief"),
    (["--width-mm", 5000], "over max_span_mm (what two arms encompass) (600 mm); "
                           "give a smaller --width-mm"),
    (["--height-mm", 300], "does not fit turned 90 degrees either; give a smaller --height-mm"),
    (["--width-mm", 5], "smaller than a fingertip; give a larger --width-mm"),
])
def test_size_options_are_named_not_job_toml(tmp_path, args, needle):
    root = job(tmp_path, BASE)
    err = refused(run("build", root, "--until", "relief", *args), needle)
    assert "job.toml" not in err and "[relief]" not in err


def test_values_from_job_toml_still_name_it(tmp_path):
    root = job(tmp_path, BASE + "[relief]\ndepth_mm = 70\n")
    refused(run("build", root, "--profile", "grbl-router", "--until", "relief"),
            f"{root / 'job.toml'}: [relief] base_mm + depth_mm = 73 mm")
    root = job(tmp_path, BASE + "[relief]\nbase_mm = 15\n", name="base")
    refused(run("build", root, "--profile", "grbl-router", "--depth-mm", 10, "--until", "relief"),
            f"{root / 'job.toml'}: [relief] base_mm + --depth-mm = 25 mm")


def test_a_size_option_replaces_the_tables_size_whichever_side(tmp_path):
    """--height-mm on a job with width_mm: the user asks for that height, the aspect the rest."""
    root = job(tmp_path, BASE + "[relief]\nwidth_mm = 120\n")
    r = run("build", root, "--height-mm", 100, "--until", "relief")
    assert r.exit_code == 0, r.output
    rep = json.loads((root / "out" / "report.json").read_text())["relief"]
    assert rep["height_mm"] == pytest.approx(100.0) and rep["size_limited_by"] == "height_mm"
    assert parse({"width_mm": 120}, {"height_mm": 100}).width_mm is None


def test_an_option_overriding_the_table_is_named_when_refused(tmp_path):
    """--depth-mm replaces [relief] depth_mm: the refused value is the option's."""
    root = job(tmp_path, BASE + "[relief]\ndepth_mm = 8\n")
    err = refused(run("build", root, "--depth-mm", 300, "--until", "relief"),
                  "base_mm + --depth-mm = 303 mm")
    assert "job.toml" not in err


def test_the_settings_fingerprint_ignores_where_a_value_came_from():
    """Moving a size from job.toml to --width-mm builds the same relief: nothing to rebuild."""
    from stiacciato.fingerprint import digest

    from_table = parse({"width_mm": 120.0}, file="job.toml")
    from_option = parse({}, {"width_mm": 120.0})
    assert from_table == from_option and digest(from_table) == digest(from_option)
    assert from_option.sources.name("width_mm") == "--width-mm"
    assert from_table.sources.name("width_mm") == "width_mm"
    assert str(from_table.sources.refusal("too wide", ["width_mm"], "job.toml")) == \
        "job.toml: [relief] too wide"
    assert str(from_option.sources.refusal("too wide", ["width_mm"], "job.toml")) == "too wide"
