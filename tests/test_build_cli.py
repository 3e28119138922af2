"""`stiacciato build`: options reach the stages, --send streams what was built."""

from __future__ import annotations

import errno
import json
import os

import pytest
from click.testing import CliRunner

from stiacciato import pipeline
from stiacciato.cli import main
from stiacciato.errors import StiacciatoError
from conftest import write_job
from test_heightmap import SHAPES, TOML


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_build_to_the_solid_by_default_with_relief_options(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    r = run("build", root, "--width-mm", 120, "--depth-mm", 6, "--operator", "linear", "--quiet")
    assert r.exit_code == 0, r.output
    rep = json.loads((root / "out" / "report.json").read_text())
    assert rep["stages"] == ["heightmap", "relief", "solid"]
    assert rep["relief"]["width_mm"] == 120 and rep["relief"]["operator"] == "linear"
    assert rep["relief"]["depth_mm"] == 6
    assert (root / "out" / "relief.stl").is_file() and "watertight: yes" in r.output
    # the same options again: nothing to do
    again = run("build", root, "--width-mm", 120, "--depth-mm", 6, "--operator", "linear", "--quiet")
    assert "built" in again.output and "up to date: heightmap, relief, solid" in again.output


def test_build_send_streams_the_program_to_the_emulator(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    r = run("build", root, "--profile", "grbl-router", "--width-mm", 60, "--send",
            "--port", "sim://grbl?speed=2000", "--quiet")
    assert r.exit_code == 0, r.output
    assert "gcode" in r.output and "sent" in r.output and "to grbl" in r.output
    # one file per tool: the roughing is sent; the finish waits for the operator's tool change
    out = root / "out"
    assert (out / "relief-1-rough.gcode.sim.journal").is_file()      # a dry run's own
    assert not list(out.glob("relief-2-finish.gcode*journal"))
    assert "next: load the tool that relief-2-finish.gcode names, set " in r.output
    msg = next(ln for ln in (out / "relief-2-finish.gcode").read_text().splitlines()
               if ln.startswith("(MSG,"))
    assert f"set {msg[:-1].split('; ', 1)[1]}" in r.output      # the file's own instruction
    rep = json.loads((out / "report.json").read_text())["gcode"]
    t = rep.get("touch_off")
    jog = (f"`stiacciato jog --port 'sim://grbl?speed=2000' --at {t['x_mm']:g},{t['y_mm']:g} "
           f"--z {t['z_mm']:g}` jogs there" if t else
           f"`stiacciato jog --port 'sim://grbl?speed=2000' --z -{rep['stock_mm'][2]:g}` jogs there")
    assert jog in r.output
    assert (f"`stiacciato send {out / 'relief-2-finish.gcode'} --port 'sim://grbl?speed=2000' "
            "--profile grbl-router`") in r.output
    # asked for one file: the tool change is an M0, which a dry run resumes by itself
    (root / "job.toml").write_text((root / "job.toml").read_text()
                                   + "\n[gcode]\nsplit_tools = false\n")
    r = run("build", root, "--profile", "grbl-router", "--width-mm", 60, "--send",
            "--port", "sim://grbl?speed=2000", "--quiet")
    assert r.exit_code == 0, r.output
    assert (out / "relief.gcode.sim.journal").is_file() and "next:" not in r.output
    assert "resumed (a dry run)" in r.stderr                   # the tool change's M0
    r = run("build", root, "--profile", "grbl-router", "--width-mm", 60, "--send",
            "--port", "sim://grbl?speed=2000", "--resume-pauses", "--quiet")
    assert r.exit_code == 0 and "resumed (--resume-pauses)" in r.stderr, r.output


def test_build_send_prints_next_commands_a_shell_can_run(tmp_path):
    """The `next:` jog and send lines are pasted into a shell: a folder with a space, or a port
    with `?` (zsh: no matches found) and `&` (bash: runs in the background), is quoted."""
    import shlex
    root = write_job(tmp_path / "Tactile Museum" / "job", TOML, SHAPES)
    port = "sim://grbl?speed=2000&latency_s=0"
    r = run("build", root, "--profile", "grbl-router", "--width-mm", 60, "--send",
            "--port", port, "--quiet")
    assert r.exit_code == 0, r.output
    line = next(ln for ln in r.output.splitlines() if ln.startswith("next:"))
    jog, send = line.split("`")[1], line.split("`")[3]
    assert shlex.split(jog)[:4] == ["stiacciato", "jog", "--port", port]
    assert shlex.split(send) == ["stiacciato", "send", str(root / "out" / "relief-2-finish.gcode"),
                                 "--port", port, "--profile", "grbl-router"]


def test_send_needs_a_port_and_a_port_needs_send(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    r = run("build", root, "--send")
    assert r.exit_code == 2 and "--port" in r.stderr
    r = run("build", root, "--port", "sim://grbl")
    assert r.exit_code == 2 and "--send" in r.stderr
    r = run("build", root, "--resume-pauses")
    assert r.exit_code == 2 and "--resume-pauses is for --send" in r.stderr
    r = run("build", root, "--send", "--port", "sim://grbl", "--until", "relief")
    assert r.exit_code == 2 and "--until relief" in r.stderr


def test_send_refuses_an_export_only_profile(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    r = run("build", root, "--profile", "polyjet", "--send", "--port", "sim://grbl", "--quiet")
    assert r.exit_code == 2 and "profile polyjet is a mesh machine, export only" in r.stderr
    assert not (root / "out").exists()                      # refused before building anything
    r = run("build", root, "--send", "--port", "sim://grbl", "--quiet")     # prusa-mk4: Marlin
    assert r.exit_code == 2 and "sim://grbl emulates grbl, but the protocol is marlin" in r.stderr
    assert not (root / "out").exists()
    r = run("build", root, "--profile", "polyjet", "--until", "gcode", "--quiet")
    assert r.exit_code == 0
    assert "  gcode      (none: profile polyjet prints from the STL/3MF: no G-code)" in r.output


def test_size_options_must_be_positive_finite_numbers(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    for opt, value in (("--width-mm", "nan"), ("--depth-mm", "-1"), ("--max-error-mm", "0"),
                       ("--base-mm", "inf")):
        r = run("build", root, opt, value)
        assert r.exit_code == 2, (opt, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and opt in lines[0] and "positive" in lines[0]
    assert not (root / "out").exists()


def test_a_full_disk_is_one_line_naming_the_file_and_publishes_nothing(tmp_path, monkeypatch):
    import stiacciato.files as files

    root = write_job(tmp_path / "job", TOML, SHAPES)
    assert run("build", root, "--until", "heightmap", "--quiet").exit_code == 0
    before = {p.name: p.read_bytes() for p in (root / "out").iterdir() if p.is_file()}

    def full(fh, array):
        fh.write(b"\x93NUMPY partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.np, "save", full)
    r = run("build", root, "--force", "--quiet")
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]          # one line, no traceback
    assert "cannot write: No space left on device" in r.stderr and ".npy" in r.stderr
    # named where it would have been published, not in the hidden staging folder
    assert r.stderr.startswith(f"stiacciato: error: {root / 'out' / 'heightmap.npy'}: ")
    assert ".build-" not in r.stderr
    after = {p.name: p.read_bytes() for p in (root / "out").iterdir() if p.is_file()}
    assert after == before                  # the last good build stands, nothing half-written
    assert not [p for p in (root / "out").iterdir() if p.name.startswith(".")]


def test_numpys_short_write_on_a_full_disk_says_the_disk_may_be_full(tmp_path, monkeypatch):
    """On a really full filesystem (a 2 MB tmpfs) np.save raises OSError('960000 requested and
    465888 written') with no errno: the line said only that, not why."""
    import stiacciato.files as files

    root = write_job(tmp_path / "job", TOML, SHAPES)

    def short(fh, array):
        fh.write(b"\x93NUMPY partial")
        raise OSError("960000 requested and 465888 written")

    monkeypatch.setattr(files.np, "save", short)
    r = run("build", root, "--until", "heightmap", "--quiet")
    assert r.exit_code == 2
    assert r.stderr == (f"stiacciato: error: {root / 'out' / 'heightmap.npy'}: cannot write: the "
                        "device took only part of it (960000 requested and 465888 written): is "
                        "the disk full?\n")


def test_a_failed_publish_is_one_line(tmp_path, monkeypatch):
    import stiacciato.pipeline as pipeline

    root = write_job(tmp_path / "job", TOML, SHAPES)
    real = os.replace

    def broken(src, dst):
        if str(dst).endswith("heightmap.png") and ".build-" not in str(dst):   # publishing
            raise OSError(errno.EIO, "Input/output error", str(dst))
        return real(src, dst)

    assert run("build", root, "--until", "heightmap", "--quiet").exit_code == 0
    monkeypatch.setattr(pipeline.os, "replace", broken)
    r = run("build", root, "--until", "heightmap", "--quiet", "--force")
    assert r.exit_code == 2 and "cannot publish the build: Input/output error" in r.stderr
    assert "heightmap.png" in r.stderr and "Traceback" not in r.stderr
    # half published (heightmap.npy is new, heightmap.png old): no report vouches for either, so
    # the next build redoes the stage instead of trusting the files
    assert not (root / "out" / "report.json").exists()
    monkeypatch.setattr(pipeline.os, "replace", real)
    again = pipeline.build(root, until="heightmap")
    assert again.ran == ("heightmap",)


def test_a_second_build_of_the_same_output_folder_is_refused_while_one_runs(tmp_path):
    """Two builds at once (two profiles, say) published a mix: one profile's G-code beside the
    other's report. The output folder is locked (flock on the folder itself) while one builds."""
    import fcntl

    root = write_job(tmp_path / "job", TOML, SHAPES)
    (root / "out").mkdir()
    fd = os.open(root / "out", os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)      # as a running build holds it
    try:
        r = run("build", root, "--until", "heightmap", "--quiet")
        assert r.exit_code == 2 and r.stderr.strip() == (
            f"stiacciato: error: {root / 'out'}: another build is writing this output folder "
            "right now: wait for it, or give another --out")
        assert list((root / "out").iterdir()) == []
    finally:
        os.close(fd)
    assert run("build", root, "--until", "heightmap", "--quiet").exit_code == 0


def test_check_is_a_library_call_that_writes_nothing(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    c = pipeline.check(root)
    assert len(c.heightmap.planes) == len(c.job.config.regions) and c.vp == c.heightmap.vanishing_point
    assert not (root / "out").exists()
    (root / "job.toml").write_text(TOML + "\n[solid]\nmax_error_mm = 5\n")
    with pytest.raises(StiacciatoError, match="max_error_mm"):
        pipeline.check(root)


def test_the_files_a_build_would_send_come_from_the_library(tmp_path):
    """What `build --send` streams, in order, is the build's answer, not the command's: a script
    calling `pipeline.build` sends the same files (the simulated cut's picture is no G-code)."""
    root = write_job(tmp_path / "job", TOML, SHAPES)
    result = pipeline.build(root, until="gcode", profile="grbl-router", options={"width_mm": 60})
    out = root / "out"
    assert "cnc-sim.png" in result.report["outputs"]["gcode"]
    assert result.gcode_files == (out / "relief-1-rough.gcode", out / "relief-2-finish.gcode")
    assert pipeline.build(root, until="solid", profile="polyjet").gcode_files == ()


def test_the_toolpaths_warnings_are_printed_by_gcode_and_build(tmp_path):
    """Without roughing the ball takes the whole depth in step-downs: the report warned, but
    `gcode --no-sim` printed nothing (only the simulation's section printed warnings) and
    `build --until gcode` never printed the G-code stage's warnings at all."""
    root = write_job(tmp_path / "job", TOML + "\n[relief]\nwidth_mm = 60\n", SHAPES)
    warning = "warning: the finishing tool takes all "
    r = run("gcode", root, "--profile", "grbl-router", "--no-rough", "--no-sim")
    assert r.exit_code == 0, r.output
    assert json.loads((root / "out" / "report.json").read_text())["gcode"]["warnings"]
    assert r.output.count(warning) == 1
    (root / "job.toml").write_text((root / "job.toml").read_text()
                                   + "\n[gcode]\nrough = false\nsimulate = false\n")
    r = run("build", root, "--profile", "grbl-router", "--until", "gcode", "--quiet")
    assert r.exit_code == 0, r.output
    assert r.output.count(warning) == 1


def test_gcode_prints_the_scenes_warnings_as_build_does(tmp_path):
    """`gcode JOB` is `build JOB --until gcode`, but printed only the G-code stage's warnings: a
    region flattened to the background, a slot down to the base, a V the detector disagrees
    with went unsaid by the command the README's G-code section starts with, and were milled."""
    toml = TOML.replace("height_at = [300, 250]", "height_at = [5, 2]")   # on background
    root = write_job(tmp_path / "job", toml + "\n[relief]\nwidth_mm = 60\n", SHAPES)
    warning = ("  warning: region 'bird' has reference grey 0 at (115.0, 320.0): all its 651 "
               "pixels lie at the background's level, so it has no relief: its height_at [5, 2] "
               "reads grey 0 there")
    r = run("gcode", root, "--profile", "grbl-router", "--no-sim")
    assert r.exit_code == 0, r.output
    assert r.output.count(warning) == 1
    r = run("build", root, "--profile", "grbl-router", "--until", "gcode", "--quiet")
    assert r.exit_code == 0, r.output
    assert "(up to date: heightmap, relief, solid" in r.output
    assert r.output.count(warning) == 1


def test_gcode_says_which_stages_ran_and_which_were_up_to_date(tmp_path):
    """`gcode` printed `gcode for JOB -> OUT (0.01 s)` whether it had built or found
    everything up to date; it says so now as `build` does."""
    root = write_job(tmp_path / "job", TOML + "\n[relief]\nwidth_mm = 60\n", SHAPES)
    head = f"gcode for {root} -> {root / 'out'}: "
    r = run("gcode", root, "--profile", "grbl-router", "--no-sim")
    assert r.exit_code == 0, r.output
    assert r.output.startswith(head + "heightmap, relief, solid, gcode in ")
    r = run("gcode", root, "--profile", "grbl-router", "--no-sim")
    assert r.output.startswith(head + "nothing (up to date: heightmap, relief, solid, gcode) in ")
    (root / "job.toml").write_text((root / "job.toml").read_text() + "[gcode]\ndirection = 'y'\n")
    r = run("gcode", root, "--profile", "grbl-router", "--no-sim")
    assert r.output.startswith(head + "gcode (up to date: heightmap, relief, solid) in ")


def test_a_depth_or_lift_from_the_command_line_is_named_by_its_option(tmp_path):
    """The tactile limit's refusals said `job.toml: depth_mm 0.5 cannot hold ...` for a
    `--depth-mm 0.5` job.toml never held, and `lift = true (or --lift)` for `--no-lift`."""
    root = write_job(tmp_path / "job", TOML, SHAPES)
    r = run("build", root, "--depth-mm", 0.5, "--quiet")
    assert r.exit_code == 2
    assert r.output.startswith("stiacciato: error: --depth-mm 0.5 cannot hold the 0.4 mm ")
    assert "job.toml" not in r.output
    r = run("build", root, "--depth-mm", 1, "--no-lift", "--quiet")
    assert r.exit_code == 2
    assert r.output.startswith("stiacciato: error: steps below the 0.4 mm minimum relief: ")
    assert r.output.endswith("; --lift raises regions in depth order\n")
    assert "job.toml" not in r.output
    # from job.toml, job.toml's key
    (root / "job.toml").write_text(TOML + "\n[relief]\ndepth_mm = 0.5\n")
    r = run("build", root, "--quiet")
    assert r.exit_code == 2
    assert r.output.startswith(f"stiacciato: error: {root / 'job.toml'}: [relief] depth_mm 0.5 "
                               "cannot hold the 0.4 mm ")


def test_steps_too_small_with_lift_off_in_job_toml_offer_both_cures(tmp_path):
    """`lift = false` in job.toml: the refusal offers its key and the option that overrides it."""
    root = write_job(tmp_path / "job", TOML + "\n[relief]\nlift = false\n", SHAPES)
    r = run("build", root, "--depth-mm", 1, "--quiet")
    assert r.exit_code == 2
    assert r.output.endswith("; lift = true (or --lift) raises regions in depth order\n")
