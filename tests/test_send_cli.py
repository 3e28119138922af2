"""`stiacciato send` as a user runs it: dry runs on sim://, one-line refusals with exit 2, and
the operator asked at a pause on a terminal."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from stiacciato.cli import main

from stiacciato.send import Cancel, journal as jr

from test_send_support import (TOOL_CHANGE_MSG, cnc_lines, grbl, printer_lines, stopped_in_header,
                               tool_change_lines, write)


def _run(*args: str):
    return CliRunner().invoke(main, ["send", *args])


def test_dry_run_grbl_and_marlin(tmp_path):
    nc = write(tmp_path, cnc_lines(300))
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "--quiet")
    assert r.exit_code == 0, r.output
    assert "sent 300 lines to grbl" in r.output
    assert (tmp_path / "job.nc.sim.journal").is_file()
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
    # the journal vouches only for lines up to the last agreement, which a stop within the first
    # second may not have reached: then the file goes again from the start, and says so
    c = jr.read(tmp_path / "job.nc.sim.journal").complete
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "-q", "--resume", "--check")
    assert r.exit_code == 0, r.output
    assert "checked ($C)" in r.output
    assert (f"resumed after line {c}, " if c else "(again from the start, ") in r.output


def test_a_dry_run_resume_on_the_resetting_emulator_is_refused_and_its_hint_works(tmp_path):
    # each sim:// connection restarts the emulated board, counting its position from 0 where
    # the tool stood: refused, naming reset_on_open=0, which then resumes (the refusal, kept
    # in a real machine's journal, had been kept in the dry run's too, and the hint failed)
    nc = write(tmp_path, cnc_lines(600))
    r = _run(str(nc), "--port", "sim://grbl?speed=100&vanish_after=300", "-q")
    assert r.exit_code == 2 and "lost" in r.output
    assert jr.read(tmp_path / "job.nc.sim.journal").complete > 0
    r = _run(str(nc), "--port", "sim://grbl?speed=100", "-q", "--resume")
    assert r.exit_code == 2
    assert "GRBL restarted when the port opened" in r.output
    assert "the emulator keeps power with ?reset_on_open=0" in r.output
    r = _run(str(nc), "--port", "sim://grbl?speed=100&reset_on_open=0", "-q", "--resume")
    assert r.exit_code == 0, r.output
    assert "resumed after line" in r.output


def test_a_printer_resume_warns_before_it_prints_not_at_the_end(tmp_path):
    # "watch the first minutes" was only printed with the summary, once the print was done,
    # and never when the resumed print stopped
    gc = write(tmp_path, printer_lines(600), "p.gcode")
    r = _run(str(gc), "--port", "sim://marlin?speed=5000&vanish_after=300", "-q")
    assert r.exit_code == 2, r.output
    r = _run(str(gc), "--port", "sim://marlin?speed=5000&reset_on_open=0&vanish_after=100",
             "-q", "--resume", "--i-know-printer-resume")
    assert r.exit_code == 2, r.output
    assert "stiacciato: warning: resuming a print assumes" in r.output
    assert r.output.index("warning: resuming") < r.output.index("stiacciato: error:")
    r = _run(str(gc), "--port", "sim://marlin?speed=5000&reset_on_open=0", "-q", "--resume",
             "--i-know-printer-resume")
    assert r.exit_code == 0, r.output
    assert r.output.count("watch the first minutes") == 1
    assert r.output.index("watch the first minutes") < r.output.index("sent ")


def test_lowercase_line_numbers_are_g_code(tmp_path):
    # the not-G-code pattern took `N10` for a line number and not `n10`, which GRBL reads
    # alike: a lowercase program that streamed before was refused as "not G-code"
    nc = tmp_path / "lower.nc"
    nc.write_text("n10 g21 g90\nn20 g0 x1 y1\nn30 m30\n")
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "-q")
    assert r.exit_code == 0 and "sent 3 lines" in r.output, r.output
    info = CliRunner().invoke(main, ["gcode-info", str(nc)])
    assert info.exit_code == 0, info.output


def test_a_printer_profile_without_a_serial_table_speaks_marlin(tmp_path):
    """prusa-mk4 (the default profile) and ender-3 have no [serial] table: `send --profile
    prusa-mk4` on a real port asked for --protocol, and `build --send`, which has no
    --protocol, built the print and then could not send it at all. A printer speaks Marlin."""
    gc = write(tmp_path, printer_lines(50), "p.gcode")
    for profile in ("prusa-mk4", "ender-3"):
        r = _run(str(gc), "--port", "/dev/nonexistent-tty", "--profile", profile, "-q")
        assert r.exit_code == 2, r.output
        assert r.output.startswith("stiacciato: error: cannot open port /dev/nonexistent-tty"), \
            r.output     # past the protocol: what is left is the missing port
    nc = write(tmp_path, cnc_lines(20))       # and as a printer's program is judged
    r = _run(str(nc), "--port", "/dev/nonexistent-tty", "--profile", "prusa-mk4", "-q")
    assert r.exit_code == 2 and "this is CNC G-code, which a 3D printer must not run" in r.output
    r = _run(str(gc), "--port", "/dev/nonexistent-tty", "--profile", "polyjet", "-q")
    assert r.exit_code == 2 and "export only: there is no machine to send to" in r.output


def test_refusals_are_one_line_exit_2(tmp_path):
    nc = write(tmp_path, cnc_lines(20))
    report = tmp_path / "report.json"        # the wrong file of out/: an 'e62' is no E word
    report.write_text('{\n "fingerprints": {\n  "heightmap": "85a1b2af36e62b796"\n }\n}\n')
    cases = [
        ([str(tmp_path / "missing.nc"), "--port", "sim://grbl"], "no such G-code file"),
        ([str(nc), "--port", "/dev/nonexistent-tty", "--protocol", "grbl"], "cannot open port"),
        ([str(nc), "--port", "sim://grbl", "--protocol", "tinyg"], "unknown protocol 'tinyg'"),
        ([str(report), "--port", "sim://grbl"], "report.json: no line starts with a G or M command"),
        ([str(report), "--port", "sim://marlin"], "no line starts with a G or M command"),
        ([str(nc), "--port", "/dev/ttyUSB9"], "which protocol? give --protocol grbl|marlin "
         "or the machine's --profile"),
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


def test_bad_emulator_options_are_refused_up_front(tmp_path):
    # speed=0 used to divide by zero in the emulator's thread (a traceback, then "GRBL stopped
    # answering for 5 s"); speed=-5 and speed=nan ran. Every option is checked before starting.
    nc = write(tmp_path, cnc_lines(20))
    cases = [
        ("sim://grbl?speed=0", "speed=0 must be a number above 0"),
        ("sim://grbl?speed=-5", "speed=-5 must be a number above 0"),
        ("sim://grbl?speed=nan", "speed=nan must be a number above 0"),
        ("sim://grbl?speed=inf", "speed=inf must be a number above 0"),
        ("sim://grbl?sped=3", "unknown emulator option 'sped' for sim://grbl; "
                              "did you mean 'speed'?"),
        ("sim://grbl?drop_line=0", "drop_line=0 must be a whole number, 1 or more"),
        ("sim://grbl?garble_line=2.5", "garble_line=2.5 must be a whole number"),
        ("sim://grbl?latency_s=-1", "latency_s=-1 must be 0 or more seconds"),
        ("sim://grbl?baud=fast", "baud=fast must be a whole number"),
        ("sim://grbl?rx_buffer=64&rx_buffer=32", "'rx_buffer' is given 2 times"),
        ("sim://grbl?no_ok_after_resend=1", "'no_ok_after_resend' is for sim://marlin"),
        ("sim://marlin?rx_buffer=64", "'rx_buffer' is for sim://grbl, not sim://marlin"),
    ]
    for port, text in cases:
        r = _run(str(nc), "--port", port, "-q", "--no-journal")
        assert r.exit_code == 2, (port, r.output)
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("stiacciato: error:"), r.output
        assert text in lines[0], (port, lines[0])


def test_every_emulator_option_is_known_and_checked():
    from dataclasses import fields

    from stiacciato.send.emulate import OPTIONS, Faults, make_device
    from stiacciato.send.link import parse_sim

    assert {f.name for f in fields(Faults)} <= set(OPTIONS)   # a new fault is an option too
    kind, opts = parse_sim("sim://grbl?speed=1e3&drop_line=40&rx_buffer=64")
    assert (kind, opts) == ("grbl", {"speed": 1000.0, "drop_line": 40, "rx_buffer": 64})
    assert parse_sim("sim://marlin?no_ok_after_resend")[1] == {"no_ok_after_resend": True}
    emu = make_device(kind, opts)
    assert emu.speed == 1000.0 and emu.faults.drop_line == 40 and emu.rx_size == 64
    assert make_device("grbl", {}).speed == 50.0               # the default the README gives


def test_headless_pauses_dry_run_goes_on_real_port_refused_unless_told(tmp_path):
    lines = tool_change_lines(30, 30)
    nc = write(tmp_path, lines)
    m0 = lines.index("M0") + 1
    commands = len([x for x in lines if not x.startswith("(")])
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "-q")        # no terminal: a dry run
    assert r.exit_code == 0, r.output
    assert f"paused at line {m0} (M0): {TOOL_CHANGE_MSG}" in r.output
    assert "resumed (a dry run)" in r.output and f"sent {commands} lines" in r.output
    r = _run(str(nc), "--port", "/dev/nonexistent-tty", "--protocol", "grbl", "-q")
    assert r.exit_code == 2, r.output
    out = r.output.strip().splitlines()
    assert len(out) == 1 and out[0].startswith(f"stiacciato: error: {nc}:{m0}: ")
    assert TOOL_CHANGE_MSG in out[0] and "--resume-pauses" in out[0]   # refused before opening
    r = _run(str(nc), "--port", "sim://grbl?speed=2000", "-q", "--resume-pauses")
    assert r.exit_code == 0, r.output
    assert "resumed (--resume-pauses)" in r.output


def test_resume_pauses_never_skips_a_tool_change_on_a_real_port(tmp_path):
    """On a real port --resume-pauses stops at a tool change (the new tool is not zeroed, and
    GRBL cannot be zeroed while held); the journal lets `--resume` go on from the pause."""
    lines = tool_change_lines(30, 30)
    nc = write(tmp_path, lines)
    m0 = lines.index("M0") + 1
    emu = grbl(speed=2000.0)             # a pty: to the sender a real serial port
    r = _run(str(nc), "--port", emu.port, "--protocol", "grbl", "-q", "--resume-pauses")
    assert r.exit_code != 0, r.output
    assert "never skipped unattended" in r.output and "Traceback" not in r.output
    ran = emu.executed
    assert "M0" in ran and "G4P0.5" not in ran[ran.index("M0"):]     # held at the M0, no further
    before = max(i for i, x in enumerate(lines[: m0 - 1], 1) if not x.startswith("("))
    assert jr.read(tmp_path / "job.nc.journal").complete == before     # all before the M0
    # a pause that is no tool change goes on by itself
    other = [x if not x.startswith("(MSG") else "(MSG,Check the clamps)" for x in lines]
    nc2 = write(tmp_path, other, "job2.nc")
    emu2 = grbl(speed=2000.0)
    r = _run(str(nc2), "--port", emu2.port, "--protocol", "grbl", "-q", "--resume-pauses")
    assert r.exit_code == 0 and "resumed (--resume-pauses)" in r.output, r.output


def _interactive(tmp_path, type_ahead: bytes = b""):
    """`stiacciato send` in a child whose stdin is a terminal (a pty), stderr read as it comes;
    `type_ahead` is typed at once, long before any question."""
    nc = write(tmp_path, tool_change_lines(30, 30))
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "stiacciato.cli", "send", str(nc), "--port",
                             "sim://grbl?speed=400", "-q", "--no-journal"],
                            stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    os.close(slave)
    os.write(master, type_ahead)
    err = b""
    end = time.monotonic() + 30
    while b"press Enter" not in err and time.monotonic() < end and proc.poll() is None:
        if select.select([proc.stderr], [], [], 0.2)[0]:
            err += os.read(proc.stderr.fileno(), 4096)
    return proc, master, err.decode()


def test_on_a_terminal_a_pause_asks_and_enter_resumes(tmp_path):
    proc, master, err = _interactive(tmp_path, type_ahead=b"\n")     # a stray Enter, early
    try:
        assert f"(M0): {TOOL_CHANGE_MSG}" in err and "press Enter to resume, Ctrl-C to stop" in err
        time.sleep(0.5)
        assert proc.poll() is None                # it waits for the operator, not the stray Enter
        os.write(master, b"\n")
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and b"sent" in out
    finally:
        proc.kill()
        os.close(master)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_on_a_terminal_ctrl_c_at_the_prompt_stops_safely(tmp_path, sig, code):
    proc, master, err = _interactive(tmp_path)
    try:
        assert "press Enter" in err
        proc.send_signal(sig)
        out, rest = proc.communicate(timeout=30)
        assert proc.returncode == code, rest
        assert rest.startswith(b"stiacciato: stopped: ")
        assert f": interrupted ({sig.name});".encode() in rest
        assert b"spindle off" in rest
    finally:
        proc.kill()
        os.close(master)


def test_the_grbl_zeroing_hint_is_for_grbl_pauses_only(capsys):
    """A Marlin M0 ('Load the red filament') is not GRBL's hold: no Ctrl-C-and-zero advice."""
    from stiacciato.cli.send import _Display, _Prompt
    from stiacciato.send import Pause

    prompt = _Prompt(_Display(False), Cancel())
    prompt._enter = lambda: True
    assert prompt(Pause(7, "Load T2 3 mm ball; Z0 on the stock top", "M0", "grbl"))
    assert "GRBL cannot jog or zero while held here" in capsys.readouterr().err
    assert prompt(Pause(7, "Load the red filament", "M0", "marlin"))
    assert "GRBL cannot" not in capsys.readouterr().err


def test_printer_g_code_sliced_for_another_bed_is_refused(tmp_path):
    """A file PrusaSlicer made for the MK4 (250 x 210) on a 235 x 235 printer: its purge line
    and moves are placed for the other bed."""
    path = write(tmp_path, printer_lines(30) + ["; prusaslicer_config = begin",
                                                "; bed_shape = 0x0,250x0,250x210,0x210",
                                                "; prusaslicer_config = end"], "mk4.gcode")
    r = CliRunner().invoke(main, ["send", str(path), "--port", "sim://marlin?speed=2000",
                                  "--profile", "marlin-printer", "--no-journal", "-q"])
    assert r.exit_code == 2 and r.output.count("\n") == 1
    assert "sliced for a 250 x 210 mm bed (its bed_shape), but marlin-printer's is 235 x 235" \
        in r.output
    ok = CliRunner().invoke(main, ["send", str(path), "--port", "sim://marlin?speed=2000",
                                   "--profile", "prusa-mk4", "--no-journal", "-q"])
    assert ok.exit_code == 0, ok.output


def test_a_resume_from_the_header_says_the_file_went_again_from_the_start(tmp_path):
    """Stopped before its first cut, the file is sent from line 1: the summary said
    'resumed after line 0', which no line of the file is."""
    path = stopped_in_header(tmp_path, "job.nc.sim.journal", "sim://grbl")
    r = _run(str(path), "--port", "sim://grbl?speed=2000", "-q", "--resume")
    assert r.exit_code == 0, r.output
    assert "nothing had been cut by line 4: the file is sent again from the start" in r.output
    assert f"{path}: sent 11 lines to grbl on sim://grbl?speed=2000 (again from the start, " \
        in r.output
