"""A technician's mistakes, found by running every command from a shell: each is one line
`stiacciato: error: ...` naming the file (or option), exit 2, no traceback, nothing written."""

from __future__ import annotations

import json
import os
import stat

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from stiacciato.cli import main
from conftest import poly, write_job

FLOOR = poly("floor", [[0, 101], [599, 101], [599, 399], [0, 399]])
BASE = """image = "painting.png"
[segmentation]
labelme = "regions.json"
[perspective]
vanishing_point = [300, 100]
[regions.floor]
main = true
"""


def run(*args) -> "object":
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(result, *needles: str) -> str:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.exception is None or \
        isinstance(result.exception, SystemExit), result.output
    err = result.stderr.strip()
    assert "\n" not in err, err
    assert err.startswith("stiacciato: error: "), err
    for n in needles:
        assert n in err, err
    return err


def job(tmp_path, toml: str = BASE, shapes=None, name: str = "job", **kw):
    return write_job(tmp_path / name, toml, [FLOOR] + (shapes or []), **kw)


def no_out(root) -> None:
    assert not (root / "out").exists(), sorted(p.name for p in (root / "out").iterdir())


# --- the segmentation ---------------------------------------------------------------------

@pytest.mark.parametrize("point, needle", [
    ([float("nan"), 3.0], "finite"),
    ([1e12, 3.0], "beyond"),
    (["10", "20"], "[x, y] numbers"),
    ([10 ** 400, 3], "beyond"),           # a JSON whole number no float holds: was OverflowError
])
def test_bad_polygon_points(tmp_path, point, needle):
    shapes = [{**poly("box", [[20, 300], [60, 300], [60, 350]]), }]
    shapes[0]["points"][0] = point
    root = job(tmp_path, BASE + '[regions.box]\ntype = "frontal"\nheight = 0.5\n', shapes)
    refused(run("build", root), "regions.json", "shape 1 ('box')", needle)
    no_out(root)


def test_a_perspective_line_point_far_beyond_any_picture(tmp_path):
    """[[1e300, 1e300], ...] overflowed the line's cross product: V was NaN, and the build ended
    in a traceback (ValueError: cannot convert float NaN to integer) from the horizon's row."""
    toml = BASE.replace("vanishing_point = [300, 100]",
                        "lines = [[[1e300, 1e300], [-1e300, 1e300]], [[0, 250], [200, 150]], "
                        "[[599, 249.5], [400, 150]]]")
    root = job(tmp_path, toml)
    for command in ("check", "build"):
        refused(run(command, root), "job.toml: 'perspective.lines[0][0]' is a point 1e+300 px "
                "away, beyond ±1e+06 px")
    no_out(root)
    # a line drawn past the frame, as a painting's edges run on, is fine
    ok = job(tmp_path, BASE.replace("vanishing_point = [300, 100]",
                                    "lines = [[[-900, 550], [0, 400]], [[599, 249.5], [400, 150]]]"),
             name="ok")
    assert run("check", ok).exit_code == 0


def test_a_perspective_line_refusal_names_the_end_point_that_is_wrong(tmp_path):
    """lines[1][1] = [400] read as "'perspective.lines[1]' must be a point", pointing at the
    whole line (which is a list of two) rather than its second end."""
    toml = BASE.replace("vanishing_point = [300, 100]",
                        "lines = [[[0, 250], [200, 150]], [[599, 249.5], [400]]]")
    root = job(tmp_path, toml)
    refused(run("check", root), "job.toml: 'perspective.lines[1][1]' must be a point [x, y], "
            "not [400]")
    toml = BASE.replace("vanishing_point = [300, 100]",
                        "lines = [[['a', 250], [200, 150]], [[599, 249.5], [400, 150]]]")
    refused(run("check", job(tmp_path, toml, name="j2")), "'perspective.lines[0][0]' must be")


def test_a_region_outside_the_picture(tmp_path):
    shapes = [poly("box", [[700, 300], [760, 350]], "rectangle")]
    root = job(tmp_path, BASE + '[regions.box]\ntype = "frontal"\nheight = 0.5\n', shapes)
    refused(run("build", root), "job.toml region 'box'", "outside the picture")
    no_out(root)


def test_an_empty_shapes_list(tmp_path):
    root = write_job(tmp_path / "job", BASE, [])
    refused(run("build", root), "regions.json", "no regions yet")
    root2 = write_job(tmp_path / "job2", 'image = "painting.png"\n[segmentation]\n'
                      'labelme = "regions.json"\n', [])
    refused(run("check", root2), "painting.png", "no vanishing point")   # V is looked for first


def test_a_label_map_of_floats(tmp_path):
    root = write_job(tmp_path / "job", BASE.replace('labelme = "regions.json"',
                                                   'labels = "regions.tif"')
                     .replace("main = true", "main = true\nlabel = 1"))
    lab = np.zeros((400, 600), np.float32)
    lab[101:] = 1.0
    cv2.imwrite(str(root / "regions.tif"), lab)
    refused(run("build", root), "regions.tif", "8 or 16 bit", "float32")
    no_out(root)


def test_the_image_is_a_folder(tmp_path):
    root = job(tmp_path)
    (root / "painting.png").unlink()
    (root / "painting.png").mkdir()
    refused(run("build", root), "painting.png", "is a folder")


# --- job.toml values read by later stages -------------------------------------------------

@pytest.mark.parametrize("relief, needle", [
    ("width_mm = 0.001", "fingertip"),
    ("width_mm = inf", "finite"),
    ('width_mm = "180"', "must be a number"),
])
def test_relief_values(tmp_path, relief, needle):
    root = job(tmp_path, BASE + f"[relief]\n{relief}\n")
    refused(run("build", root), "job.toml", "[relief]", needle)
    no_out(root)


def test_check_reads_the_stage_tables_too(tmp_path):
    root = job(tmp_path, BASE + '[relief]\nwidth_mm = "180"\n')
    refused(run("check", root), "job.toml", "width_mm must be a number")
    root = job(tmp_path, BASE + "[relief]\nwidth_mm = 300\n", name="wide")
    refused(run("check", root), "job.toml", "66.00 mm over the prusa-mk4 work area less the 8 mm")
    root = job(tmp_path, BASE + "[solid]\nmax_error_mm = 0\n", name="solid")
    refused(run("check", root), "job.toml", "max_error_mm")


def test_check_takes_the_profile_the_build_will(tmp_path):
    """300 mm is too wide for the default printer and fine on the router; a finishing tool the
    router lacks is refused against it, as `build --profile grbl-router` would."""
    root = job(tmp_path, BASE + "[relief]\nwidth_mm = 300\n", name="wide")
    assert run("check", root, "--profile", "grbl-router").exit_code == 0
    root = job(tmp_path, BASE + '[gcode]\nfinish_tool = "T9"\n', name="tool")
    refused(run("check", root, "--profile", "grbl-router"), "no tool 'T9' in profile grbl-router")
    refused(run("check", root, "--profile", "nosuch"), "nosuch")


@pytest.mark.parametrize("gcode, needle", [
    ('direction = "z"', "gcode.direction must be one of x, y, both, not 'z'"),
    ("stepover_mm = 0", "gcode.stepover_mm must be a positive number"),
    ("allowance_mm = -1", "gcode.allowance_mm must be zero or more"),
    ("rapid_mm_min = 0", "gcode.rapid_mm_min must be a positive number"),
    ('finish_tool = "T9"', "no tool 'T9' in profile grbl-router"),
])
def test_gcode_values_name_job_toml(tmp_path, gcode, needle):
    root = job(tmp_path, 'profile = "grbl-router"\n' + BASE + f"[gcode]\n{gcode}\n")
    refused(run("check", root), "job.toml", needle)


def test_gcode_option_named(tmp_path):
    root = job(tmp_path, BASE + "[relief]\nwidth_mm = 120\n")
    refused(run("gcode", root, "--profile", "grbl-router", "--stepover", "0", "--no-sim"),
            "--stepover must be a positive number")
    refused(run("gcode", root, "--profile", "grbl-router", "--stepover", "0.01", "--no-sim"),
            "--stepover 0.01 is below 0.05 mm")


# --- profiles -----------------------------------------------------------------------------

def test_the_jobs_profile_does_not_exist(tmp_path):
    root = job(tmp_path, 'profile = "nonexistent"\n' + BASE)
    refused(run("check", root), "job.toml", "no profile 'nonexistent'")
    refused(run("build", root, "--until", "relief"), "job.toml", "no profile 'nonexistent'")
    no_out(root)


def test_an_empty_profile_option_is_refused_not_taken_for_the_default(tmp_path):
    """`--profile "$MACHINE"` with the variable unset built for the job's or the default
    printer without a word (job.toml's `profile = ""` was refused already)."""
    root = job(tmp_path, 'profile = "grbl-router"\n' + BASE)
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG0 X1\n")
    for args in (["check", root], ["build", root, "-q"], ["batch", root, "-q"],
                 ["send", nc, "--port", "sim://grbl", "-q"], ["jog", "--port", "sim://grbl",
                                                             "--move", "Z=1"]):
        refused(run(*args, "--profile", ""), "no profile '' (known: ")
    no_out(root)
    assert not (tmp_path / "x.nc.sim.journal").exists()


@pytest.mark.parametrize("old, new, needle", [
    # was blamed on the job: "[relief] depth_mm 8 is below the ... minimum perceivable relief (inf mm)"
    ("min_relief_mm = 0.4", "min_relief_mm = inf", "'min_relief_mm' must be a positive number, not inf"),
    ("safe_z_mm = 5.0", "safe_z_mm = inf", "'cnc.safe_z_mm' must be a positive number, not inf"),
    ("work_area_mm = [600.0, 400.0, 80.0]", "work_area_mm = [inf, 400.0, 80.0]",
     "work_area_mm must be three positive numbers"),
    # milliseconds meant: every M3 was followed by G4 P3000, 50 minutes of spinning in the air
    ("spinup_s = 3.0", "spinup_s = 3000", "cnc.spinup_s 3000 s is over 60 s"),
])
def test_a_profile_value_no_machine_has_is_refused(tmp_path, old, new, needle):
    from stiacciato.profiles import PROFILES_DIR
    text = (PROFILES_DIR / "grbl-router.toml").read_text()
    assert old in text
    machine = tmp_path / "machine.toml"
    machine.write_text(text.replace(old, new))
    root = job(tmp_path)
    refused(run("check", root, "--profile", machine), f"{machine}: {needle}")


def test_a_profile_path_to_a_folder_or_binary(tmp_path):
    root = job(tmp_path)
    (tmp_path / "machine.toml").mkdir()
    refused(run("build", root, "--profile", tmp_path / "machine.toml"), "is a folder")
    (tmp_path / "bin.toml").write_bytes(bytes(range(256)))
    refused(run("build", root, "--profile", tmp_path / "bin.toml"), "bin.toml", "not UTF-8")
    refused(run("send", tmp_path / "x.nc", "--port", "sim://grbl", "--profile",
                tmp_path / "bin.toml"), "not UTF-8")


# --- the output folder --------------------------------------------------------------------

def test_out_is_a_file_or_below_one(tmp_path):
    root = job(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(run("build", root, "--out", afile), "afile", "is a file")
    refused(run("build", root, "--out", afile / "sub"), "cannot write the output folder")
    assert afile.read_text() == "x"


def test_symbolic_links_that_lead_nowhere_say_so(tmp_path):
    """A link in a loop read as 'file not found' (it is there, in ls) and, for out/, as
    'cannot write the output folder: File exists'."""
    root = job(tmp_path)
    (root / "out").symlink_to("out")
    refused(run("build", root), f"{root / 'out'}: the output folder is a symbolic link to out "
            "that loops back on itself")
    (root / "out").unlink()
    (root / "out").symlink_to(tmp_path / "gone")
    refused(run("build", root), "the output folder is a symbolic link to", "gone, which does "
            "not exist")
    (root / "out").unlink()
    # --out the same: resolving it was a RuntimeError traceback for a loop and, for a missing
    # target, the build made that target instead of naming the link
    (tmp_path / "out-loop").symlink_to("out-loop")
    refused(run("build", root, "--out", tmp_path / "out-loop"), f"{tmp_path / 'out-loop'}: the "
            "output folder is a symbolic link to out-loop that loops back on itself")
    refused(run("build", root, "--out", tmp_path / "out-loop" / "sub"),
            "the output folder's path runs through a symbolic link that loops back on itself")
    (tmp_path / "out-gone").symlink_to(tmp_path / "gone" / "deeper")
    refused(run("build", root, "--out", tmp_path / "out-gone"), "the output folder is a "
            "symbolic link to", "deeper, which does not exist")
    assert not (tmp_path / "gone").exists()
    (root / "regions.json").unlink()
    (root / "regions.json").symlink_to("regions.json")
    refused(run("check", root), f"{root / 'regions.json'}: is a symbolic link to regions.json "
            "that loops back on itself")
    (tmp_path / "loop").symlink_to("loop")
    refused(run("build", tmp_path / "loop"), "loop: is a symbolic link to loop that loops back")
    refused(run("send", tmp_path / "loop", "--port", "sim://grbl", "-q"), "loops back on itself")
    assert not (tmp_path / "gone").exists()


def test_out_cannot_be_written(tmp_path, monkeypatch):
    import stiacciato.pipeline as pipeline

    def denied(*a, **kw):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(pipeline.tempfile, "mkdtemp", denied)
    root = job(tmp_path)
    refused(run("build", root), "out", "cannot write the output folder: Permission denied")
    no_out(root)


def test_out_never_overwrites_an_input(tmp_path):
    toml = BASE.replace('labelme = "regions.json"', 'labels = "labels.png"') \
        .replace("main = true", "main = true\nlabel = 1")
    root = write_job(tmp_path / "job", toml)
    lab = np.zeros((400, 600), np.uint8)
    lab[101:] = 1
    cv2.imwrite(str(root / "labels.png"), lab)
    before = (root / "labels.png").read_bytes()
    refused(run("build", root, "--out", root, "--until", "heightmap"),
            "labels.png", "overwrite the job's input")
    assert (root / "labels.png").read_bytes() == before
    assert not (root / "heightmap.png").exists()


def test_outputs_are_not_private_files(tmp_path):
    root = job(tmp_path)
    old = os.umask(0o022)
    try:
        assert run("build", root, "--until", "heightmap", "--quiet").exit_code == 0
    finally:
        os.umask(old)
    mode = stat.S_IMODE((root / "out" / "heightmap.png").stat().st_mode)
    assert mode & 0o044, oct(mode)      # readable by the group and others, like any file


# --- usage mistakes are one line too -------------------------------------------------------

def test_usage_errors_are_one_line(tmp_path):
    nc = tmp_path / "x.nc"
    nc.write_text("G0 X1\n")
    refused(run("send", nc, "--port", "sim://grbl", "--baud", "abc"), "--baud", "send --help")
    refused(run("batch", tmp_path, "-j", "0"), "--jobs")
    refused(run("frobnicate"), "No such command")


# --- send, gcode-info, vp, init, batch -----------------------------------------------------

def test_send_refusals(tmp_path):
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG0 X1\n")
    refused(run("send", nc, "--port", "sim://grbl", "--baud", "0", "-q"), "--baud", "positive")
    refused(run("send", nc, "--port", "sim://grbl", "--baud", "-5", "-q"), "--baud", "positive")
    refused(run("send", tmp_path, "--port", "sim://grbl", "-q"), "is a folder")
    refused(run("send", nc, "--port", "sim://grbl", "--journal", tmp_path, "-q"),
            "journal path is a folder")
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(run("send", nc, "--port", "sim://grbl", "--journal", afile / "j", "-q"),
            "cannot write the journal")


@pytest.mark.parametrize("option, value, needle", [
    ("--window", "0", "--window must be 1 or more"),
    ("--rx-buffer", "0", "--rx-buffer must be a positive"),
    ("--safe-z", "-5", "--safe-z must be a positive height"),
    ("--safe-z", "nan", "--safe-z must be a positive height"),
])
def test_send_tuning_options(tmp_path, option, value, needle):
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG0 X1\n")
    refused(run("send", nc, "--port", "sim://grbl", option, value, "-q"), needle)
    assert not (tmp_path / "x.nc.journal").exists()


def test_gcode_info_refusals(tmp_path):
    empty = tmp_path / "empty.gcode"
    empty.write_bytes(b"")
    refused(run("gcode-info", empty), "empty.gcode", "empty")
    binary = tmp_path / "bin.gcode"
    binary.write_bytes(b"G0 X1\n\x00\x01\x02\xff")
    refused(run("gcode-info", binary), "bin.gcode:2", "binary")
    ok = tmp_path / "ok.gcode"
    ok.write_text("G1 X10 F100\n")
    refused(run("gcode-info", ok, "--rapid", "0"), "--rapid")
    toml = tmp_path / "job.toml"                 # was read as '68 lines, 2 moves, 1 pause'
    toml.write_text('title = "x"\n[perspective]\nlines = [[[0, 580], [360, 436]]]\n')
    refused(run("gcode-info", toml), "job.toml", "not G-code")
    assert run("gcode-info", ok).exit_code == 0
    numbered = tmp_path / "n.gcode"
    numbered.write_text("; a comment\nN10 G21\n  m3 s1000\n")
    assert run("gcode-info", numbered).exit_code == 0


def test_vp_refusals(tmp_path):
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((60, 80, 3), 128, np.uint8))
    refused(run("vp", flat), "flat.png", "no vanishing point")
    refused(run("vp", tmp_path), "is a folder")
    picture = tmp_path / "lines.png"
    img = np.zeros((200, 300, 3), np.uint8)
    for k in range(-6, 7):
        cv2.line(img, (150, 60), (150 + 40 * k, 199), (255, 255, 255), 2)
    cv2.imwrite(str(picture), img)
    out = tmp_path / "sub"
    out.mkdir()
    for target, needle in ((out, "is a folder"), (tmp_path / "vp.xyz", "'.xyz' image")):
        r = run("vp", picture, "--out", target)
        if r.exit_code == 2 and "no vanishing point" in r.stderr:
            pytest.skip("the synthetic picture gave no V")
        refused(r, needle)
    assert list(out.iterdir()) == [] and not list(tmp_path.glob(".*tmp*"))


def test_init_below_a_file(tmp_path):
    picture = tmp_path / "p.png"
    cv2.imwrite(str(picture), np.zeros((20, 30, 3), np.uint8))
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(run("init", picture, afile / "job", "--no-detect"), "cannot make the job folder")


def test_batch_json_is_a_folder(tmp_path):
    root = job(tmp_path)
    refused(run("batch", root, "--json", tmp_path, "--quiet"), "--json must name a file")
    no_out(root)            # said before building anything
    refused(run("batch", root, "--json", tmp_path / "nowhere" / "b.json", "-q"),
            f"--json: the folder {tmp_path / 'nowhere'} does not exist")
    assert not (tmp_path / "nowhere").exists()
    no_out(root)


def test_batch_record_in_a_read_only_folder_is_refused_before_building(tmp_path, monkeypatch):
    # a batch run from a read-only share (the default --json is ./batch.json) built every job,
    # then ended on "batch.json: cannot write here" with exit 2, its summary never printed
    import errno
    import tempfile
    root = job(tmp_path)
    share = tmp_path / "share"
    share.mkdir()
    real = tempfile.mkstemp

    def mkstemp(*args, **kw):
        if os.path.realpath(kw.get("dir") or ".") == str(share.resolve()):
            raise OSError(errno.EROFS, "Read-only file system")
        return real(*args, **kw)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    refused(run("batch", root, "--json", share / "batch.json", "-q"),
            "cannot write the batch record here: Read-only file system")
    no_out(root)            # said before building anything


def test_job_toml_types_a_technician_gets_wrong(tmp_path):
    shapes = [poly("box", [[20, 300], [60, 350]], "rectangle")]
    cases = [
        ("[regions.floor]\nmain = true\n", "[regions.floor]\nmain = [true]\n", "'main'"),
        ("[regions.floor]\nmain = true\n",
         '[regions.floor]\nmain = true\n[regions.box]\ntype = "frontal"\non = "floor"\n'
         "contact = [1]\n", "'contact' must be a point"),
        ("[regions.floor]\nmain = true\n",
         '[regions.floor]\nmain = true\n[regions.box]\ntype = "frontal"\nheight = "0.3"\n',
         "height must be a grey"),
        ("[regions.floor]\nmain = true\n",
         '[regions]\nbox = "x"\n[regions.floor]\nmain = true\n', "must be a table"),
    ]
    for i, (old, new, needle) in enumerate(cases):
        root = job(tmp_path, BASE.replace(old, new), shapes, name=f"j{i}")
        refused(run("build", root), "job.toml", needle)
        no_out(root)
    uni = job(tmp_path, BASE + '[regions."uccello—🐦"]\ntype = "frontal"\nheight = 0.3\n',
              [poly("uccello—🐦", [[20, 300], [60, 350]], "rectangle")], name="uni")
    assert run("build", uni, "--until", "heightmap", "--quiet").exit_code == 0
    rep = json.loads((uni / "out" / "report.json").read_text(encoding="utf-8"))
    assert "uccello—🐦" in rep["regions"]


def test_a_byte_order_mark_is_not_a_mistake(tmp_path):
    """Windows editors (Notepad) save UTF-8 with a BOM: the job must read the same."""
    root = job(tmp_path)
    for name in ("job.toml", "regions.json"):
        p = root / name
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    r = run("build", root, "--until", "heightmap", "--quiet")
    assert r.exit_code == 0, r.output


def test_livewire_refusals_name_the_labelme_file(tmp_path):
    box = poly("box", [[20, 300], [60, 350]], "rectangle")
    box["flags"] = {"livewire": True}
    root = job(tmp_path, BASE + '[regions.box]\ntype = "frontal"\nheight = 0.5\n', [box])
    refused(run("build", root), "regions.json region 'box'", "livewire applies to polygons")
    no_out(root)
    loose = poly("box", [[20, 300], [60, 300], [40, 350]])
    loose["flags"] = {"livewire": "yes"}               # was taken silently as a plain polygon
    root = job(tmp_path, BASE + '[regions.box]\ntype = "frontal"\nheight = 0.5\n', [loose],
               name="loose")
    refused(run("check", root), "regions.json", "('box'): flags.livewire must be true or false, "
            'not "yes"')
    no_out(root)


def test_a_mistyped_huge_size_reads_short(tmp_path):
    root = job(tmp_path, BASE + "[relief]\nwidth_mm = 1e308\n")
    err = refused(run("check", root), "job.toml", "1e+308 mm is 1e+308 mm over")
    assert len(err) < 300, err


def test_usage_errors_before_the_command_are_one_line_too():
    refused(run("--bogus"), "No such option '--bogus'")
    refused(run("build", "x", "--until"), "'--until' requires an argument", "build --help")


@pytest.mark.parametrize("program, protocol, refusal", [
    ("G21\nG90\nM104 S200\nG1 X1 E0.5\n", "grbl",
     "'M104S200' is 3D-printer G-code, which GRBL cannot run: send it to the printer "
     "(--protocol marlin)"),
    # a mill's program on a printer: the spindle word means nothing there, its dwell G4 P3
    # (3 s on GRBL) would be 3 ms, and Z would plunge into the bed
    ("G21\nG90\nM3 S20000\nG4 P3\nG1 Z-10 F300\nM30\n", "marlin",
     "'M3 S20000' starts a mill's spindle: this is CNC G-code, which a 3D printer must not "
     "run: send it to the mill (--protocol grbl)"),
])
def test_the_other_machine_s_gcode_is_refused_before_the_port_opens(tmp_path, program,
                                                                     protocol, refusal):
    from click.testing import CliRunner
    from stiacciato.cli import main

    f = tmp_path / "job.gcode"
    f.write_text(program)
    r = CliRunner().invoke(main, ["send", str(f), "--port", "/dev/does-not-exist",
                                  "--protocol", protocol, "-q"])
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [f"stiacciato: error: {f}:3: {refusal}"]


@pytest.mark.parametrize("profile, port, message", [
    ("prusa-mk4", "sim://grbl", "profile prusa-mk4 is an fdm machine, which speaks marlin, not grbl"),
    ("grbl-router", "/dev/ttyACM0 --protocol marlin",
     "profile grbl-router is a cnc machine, which speaks grbl, not marlin"),
    ("polyjet", "sim://grbl", "profile polyjet is a mesh machine, export only: there is no machine"),
])
def test_a_profile_for_another_kind_of_machine_is_refused(tmp_path, profile, port, message):
    from click.testing import CliRunner
    from stiacciato.cli import main

    f = tmp_path / "a.gcode"
    f.write_text("G21\nG90\nG0 X1\n")
    r = CliRunner().invoke(main, ["send", str(f), "--port", *port.split(), "--profile", profile,
                                  "-q"])
    assert r.exit_code == 2 and message in r.stderr and r.stderr.count("\n") == 1


@pytest.mark.parametrize("table, needle", [
    ("[relief]\ndept_mm = 5\n", "unknown key 'dept_mm'"),
    ("[solid]\nerror = 0.1\n", "unknown key 'error'"),
    ("[gcode]\nstepover = 0.3\n", "unknown key 'gcode.stepover'"),
    ("[relief]\nwidth_mm = -5\n", "width_mm"),
])
def test_later_stages_tables_are_checked_by_a_heightmap_build_too(tmp_path, table, needle):
    """The spec: unknown keys are errors, not silently ignored; a build that stops at the
    heightmap does not read [relief], [solid] or [gcode], but a typo there is still refused."""
    root = job(tmp_path, BASE + table)
    refused(run("build", root, "--until", "heightmap"), str(root / "job.toml"), needle)
    no_out(root)


@pytest.mark.parametrize("data, line, byte", [
    (b"G21\nG0 X1\x18\nG0 X2\n", 2, "0x18"),     # Ctrl-X: GRBL's soft reset, the job stops dead
    (b"G21\nG0 X1\x00\n", 2, "0x00"),            # a NUL went out as 'G0X1\x00': GRBL error:1
    (b"G21\n\x1a", 2, "0x1a"),                    # DOS's end-of-file mark
    (b"G21\r\nG0 X1\r\nG0\x18\r\n", 3, "0x18"),    # CRLF lines
    (b"G21\rG0 X1\rG0\x18\r", 3, "0x18"),          # an old Mac's CR lines: were all 'line 1'
])
def test_a_control_byte_in_gcode_is_refused_before_the_port_opens(tmp_path, data, line, byte):
    f = tmp_path / "job.nc"
    f.write_bytes(data)
    refused(run("send", f, "--port", "sim://grbl", "-q"), f"{f}:{line}: control byte {byte}")
    assert not (tmp_path / "job.nc.sim.journal").exists()         # nothing was sent
    refused(run("gcode-info", f), f"{f}:{line}: binary data (byte {byte})")


def test_a_grbl_realtime_character_in_a_line_is_refused(tmp_path):
    """GRBL takes '!' as a feed hold wherever it arrives, so 'G0 X2!' would hold the machine;
    in a comment it is stripped before sending, so it does no harm there."""
    f = tmp_path / "job.nc"
    f.write_text("G21\nG0 X1 ; stop!\nG0 X2!\n")
    refused(run("send", f, "--port", "sim://grbl", "-q"),
            f"{f}:3: '!' in 'G0X2!' is a GRBL realtime command")
    f.write_text("G21\nG0 X1 ; stop!\n(done?)\n")
    assert run("send", f, "--port", "sim://grbl", "-q").exit_code == 0


@pytest.mark.parametrize("command", [["send", "PROGRAM", "-q"], ["jog", "--move", "Z=1"]])
@pytest.mark.parametrize("baud", ["99999999999", "0"])
def test_baud_rates_no_serial_line_runs(tmp_path, command, baud):
    """99999999999 overflowed pyserial's C int (a traceback); jog took 0 as 'the default'."""
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG0 X1\n")
    args = [str(nc) if a == "PROGRAM" else a for a in command]
    refused(run(*args, "--port", "sim://grbl", "--baud", baud),
            f"--baud must be a positive whole number up to 10,000,000, not {baud}")


def test_a_record_to_a_pipe_or_device_is_written_into_it_not_renamed_over(tmp_path, monkeypatch):
    """`batch --json /dev/null` renamed a plain file over /dev/null (as root: every program's
    /dev/null was a file since); a FIFO stands in for it here. vp --out takes the same path."""
    import threading
    root = job(tmp_path)
    fifo = tmp_path / "record"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    monkeypatch.chdir(tmp_path)
    r = run("batch", root, "--json", fifo, "-q")
    reader.join(timeout=30)
    assert r.exit_code == 0, r.output
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert json.loads(got[0])["counts"] == {"built": 1}
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".record")]


def _import_cli_with(finder: str, after: str) -> "object":
    """A fresh Python importing stiacciato.cli with `finder`'s find_spec body run for
    stiacciato.cli.vp (one of the commands' modules), then `after`."""
    import subprocess
    import sys
    code = ("import os, signal, sys\n"
            "class Finder:\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'stiacciato.cli.vp':\n"
            f"            {finder}\n"
            "sys.meta_path.insert(0, Finder())\n" + after)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})


def test_ctrl_c_while_the_commands_load_is_no_traceback():
    """Ctrl-C in the second the modules take to load printed a KeyboardInterrupt traceback
    from deep in importlib; it now ends the process as the signal does, saying nothing (nothing
    is written yet), and the handler is Python's again once they are loaded."""
    import signal
    r = _import_cli_with("os.kill(os.getpid(), signal.SIGINT)",
                         "import stiacciato.cli\nprint('not reached')\n")
    assert (r.returncode, r.stdout, r.stderr) == (-signal.SIGINT, "", "")
    from stiacciato.cli import main as loaded
    assert loaded is main and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_command_module_that_fails_to_load_gives_ctrl_c_back():
    """A program importing the CLI (a notebook, a script that catches the ImportError) kept
    SIG_DFL for Ctrl-C when a command module failed to load: its next Ctrl-C killed it."""
    r = _import_cli_with("raise ImportError('vp is broken')",
                         "try:\n    import stiacciato.cli\nexcept ImportError:\n    pass\n"
                         "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)\n")
    assert (r.returncode, r.stdout) == (0, "True\n"), r.stderr


@pytest.mark.parametrize("z", ["nan", "inf", "1e9"])
def test_jog_z_beyond_any_mill_is_refused_before_the_port_opens(z):
    """--z is the work Z set where the tool touches (G10 L20): with --probe, nan went out as
    'G21G10L20P0Znan' (GRBL error:2) and 1e9 was set, the tool then at Z1000000005.991."""
    r = run("jog", "--port", "sim://grbl?speed=50&probe_z=-5", "--z", z, "--probe", "1")
    refused(r, "Invalid value for '--z': give the touch-off height in mm, within ±1000")


@pytest.mark.parametrize("protocol", ["grbl", "marlin"])
@pytest.mark.parametrize("writes", [0, 2])
def test_a_journal_the_disk_cannot_take_stops_the_job_in_one_line(tmp_path, monkeypatch,
                                                                   protocol, writes):
    """A full disk under the journal ended `send` in an OSError traceback (errno 27 under
    `ulimit -f`), the machine left running what it had buffered; now it is stopped as for any
    other stop, and no resume is promised from a journal that could not be kept."""
    import errno
    from stiacciato.send import journal as journal_mod
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG90\n" + "".join(f"G1 X{i % 50} Y{i // 50} F3000\n" for i in range(400)))
    real, synced = os.fsync, []

    def fsync(fd: int) -> None:
        if os.readlink(f"/proc/self/fd/{fd}").endswith(".journal"):
            synced.append(fd)
            if len(synced) > writes:
                raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)

    monkeypatch.setattr(journal_mod.os, "fsync", fsync)
    r = run("send", nc, "--port", f"sim://{protocol}?speed=0.5", "-q")
    err = refused(r, "x.nc.sim.journal: cannot write the journal: No space left on device")
    assert "--resume" not in err and ("lines up to" in err) == (writes > 0)


def test_a_record_to_dev_stdout_sent_to_a_file_goes_through_the_descriptor(tmp_path, capfd):
    """`batch --json /dev/stdout > record.json`: /dev/stdout is then a link to a plain file
    (here a link of our own to /proc/self/fd/1, with pytest's file on fd 1). Renamed over, the
    link became a plain file (as root, /dev/stdout for the whole machine) and nothing reached
    the shell's file; opened anew, the file was truncated under the process's own output."""
    root = job(tmp_path)
    link = tmp_path / "stdout"
    link.symlink_to("/proc/self/fd/1")
    print("before", flush=True)
    r = run("batch", root, "--json", link, "-q")
    assert r.exit_code == 0, r.output
    print("after", flush=True)
    assert link.is_symlink()
    out = capfd.readouterr().out
    assert out.startswith("before\n{") and out.endswith("}\nafter\n")
    assert json.loads(out[len("before\n"): -len("after\n")])["counts"] == {"built": 1}


@pytest.mark.parametrize("protocol", ["grbl", "marlin"])
def test_a_journal_full_at_the_stop_keeps_the_reason_the_job_stopped(tmp_path, monkeypatch,
                                                                      protocol):
    """The machine reset mid-job and the disk took no more when the stop was journalled: the
    one line said 'cannot write the journal', not that the machine had reset nor what ran."""
    import errno
    from stiacciato.send import journal as journal_mod
    nc = tmp_path / "x.nc"
    nc.write_text("G21\nG90\n" + "".join(f"G1 X{i % 50} Y{i // 50} F3000\n" for i in range(400)))
    real = os.fsync

    def fsync(fd: int) -> None:
        path = os.readlink(f"/proc/self/fd/{fd}")
        if path.endswith(".journal") and '"kind":"stop"' in open(path).read().splitlines()[-1]:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)

    monkeypatch.setattr(journal_mod.os, "fsync", fsync)
    r = run("send", nc, "--port", f"sim://{protocol}?speed=50&reset_after=100", "-q")
    err = refused(r, f"{nc}:", "reset", "cannot write the journal: No space left on device "
                  "(x.nc.sim.journal: no resume from it)", "lines up to")
    assert "--resume" not in err


def test_a_non_ascii_byte_in_a_cr_lines_file_is_named_by_its_line(tmp_path):
    """The line of a refused byte is counted as the sender splits lines (a lone CR ends one
    too), for a non-ASCII byte as for a control byte: it was always 'line 1' in such a file."""
    f = tmp_path / "job.nc"
    f.write_bytes("G21\rG0 X1\rG0 X\u00e9\r".encode("latin-1"))
    refused(run("send", f, "--port", "sim://grbl", "-q"), f"{f}:3: G-code must be plain ASCII")


def test_a_shape_wholly_outside_the_picture_is_warned_of_and_still_left_out(tmp_path):
    """A rectangle pasted from another image's file, its label's other shape inside: it painted
    nothing and nothing said so (a label with no shape inside is refused, above)."""
    from stiacciato import pipeline

    toml = BASE + '[regions.box]\ntype = "frontal"\nheight = 0.5\n'
    inside = poly("box", [[100, 200], [150, 250]], "rectangle")
    partly = poly("box", [[580, 300], [650, 350]], "rectangle")        # the frame cuts it: fine
    root = job(tmp_path, toml, [inside, partly, poly("box", [[700, 300], [760, 350]],
                                                     "rectangle")])
    result = run("check", root)
    assert result.exit_code == 0, result.output
    said = ("warning: regions.json: shape 3 ('box') lies wholly outside the 600x400 picture "
            "(x 700..760, y 300..350) and paints nothing; region 'box' is its other shapes")
    assert said in result.output and result.output.count("lies wholly outside") == 1
    built = pipeline.build(root, until="heightmap")
    assert [w for w in pipeline.report_warnings(built.report) if "wholly outside" in w] == \
        [said.removeprefix("warning: ") + ": drawn on another image, or a mistyped coordinate?"]
    # the heightmap is the one without it, as before
    plain = pipeline.build(job(tmp_path, toml, [inside, partly], name="plain"), until="heightmap")
    g = np.load(built.out_dir / "heightmap.npy")
    assert np.array_equal(g, np.load(plain.out_dir / "heightmap.npy"))
    assert not [w for w in pipeline.report_warnings(plain.report) if "outside" in w]
