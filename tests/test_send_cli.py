"""`stiacciato send` as a user runs it: dry runs on sim://, one-line refusals with exit 2."""

from __future__ import annotations

from click.testing import CliRunner

from stiacciato.cli import main

from test_send_support import cnc_lines, printer_lines, write


def _run(*args: str):
    return CliRunner().invoke(main, ["send", *args])


def test_dry_run_grbl_and_marlin(tmp_path):
    nc = write(tmp_path, cnc_lines(300))
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "--quiet")
    assert r.exit_code == 0, r.output
    assert "sent 300 lines to grbl" in r.output
    assert (tmp_path / "job.nc.journal").is_file()
    gc = write(tmp_path, printer_lines(200), "p.gcode")
    r = _run(str(gc), "--port", "sim://marlin?speed=2000", "-q", "--no-journal")
    assert r.exit_code == 0, r.output
    assert "sent" in r.output and "marlin" in r.output
    assert not (tmp_path / "p.gcode.journal").exists()


def test_profile_supplies_the_protocol(tmp_path):
    nc = write(tmp_path, cnc_lines(100))
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "--profile", "grbl-router", "-q")
    assert r.exit_code == 0, r.output
    assert "to grbl" in r.output


def test_check_and_resume_flags(tmp_path):
    nc = write(tmp_path, cnc_lines(300))
    r = _run(str(nc), "--port", "sim://grbl?speed=2000&vanish_after=150", "-q")
    assert r.exit_code == 2 and "lost" in r.output and "--resume" in r.output
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "-q", "--resume", "--check")
    assert r.exit_code == 0, r.output
    assert "checked ($C)" in r.output and "resumed after line" in r.output


def test_refusals_are_one_line_exit_2(tmp_path):
    nc = write(tmp_path, cnc_lines(20))
    cases = [
        ([str(tmp_path / "missing.nc"), "--port", "sim://grbl"], "no such G-code file"),
        ([str(nc), "--port", "/dev/nonexistent-tty", "--protocol", "grbl"], "cannot open port"),
        ([str(nc), "--port", "sim://grbl", "--protocol", "tinyg"], "unknown protocol 'tinyg'"),
        ([str(nc), "--port", "/dev/ttyUSB9"], "which protocol?"),
        ([str(nc), "--port", "sim://cnc"], "unknown emulator"),
        ([str(nc), "--port", "sim://grbl", "--resume"], "no journal"),
        ([str(nc), "--port", "sim://grbl", "--profile", "no-such-machine"], "no profile"),
        ([str(nc), "--port", "sim://marlin", "--profile", "grbl-router"], "emulates marlin"),
    ]
    for args, text in cases:
        r = _run(*args, "-q")
        assert r.exit_code == 2, (args, r.output)
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("stiacciato: error:"), r.output
        assert text in lines[0]
        assert "Traceback" not in r.output
