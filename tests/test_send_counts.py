"""`lines_sent` / `lines_acked` count the file's own commands: never a status poll, a keep-alive,
a resent copy, a restart move or a cycle start."""

from __future__ import annotations

from click.testing import CliRunner

from stiacciato.cli import main
from stiacciato.send import journal as jr

from test_send_support import (Faults, cnc_lines, expected, grbl, grbl_again, marlin,
                               printer_lines, run, write)


def test_grbl_counts_file_commands_only_and_a_resume_counts_what_it_sends(tmp_path):
    lines = cnc_lines(400)
    lines[200:200] = ["", "(a comment)", "$110=3000", "; another"]
    path = write(tmp_path, lines)
    commands = len(expected(lines, "grbl"))
    emu = grbl(speed=400.0)
    res, stop = run(emu, path, "grbl", options={"poll_hz": 5.0})
    assert stop is None, stop
    assert (res.lines_total, res.lines_sent, res.lines_acked) == (commands, commands, commands)
    assert bytes(emu.received).count(b"?") > 1                     # polls went out meanwhile

    emu = grbl(speed=100.0, faults=Faults(vanish_after=250))
    res, stop = run(emu, path, "grbl")
    assert stop is not None
    c = jr.read(path.with_name("job.nc.journal")).complete
    emu = grbl_again(emu, speed=400.0)
    res, stop = run(emu, path, "grbl", resume=True)
    assert stop is None, stop
    rest = len(expected(lines[c:], "grbl"))
    assert len(emu.log) > rest                                      # restart moves went too
    assert (res.lines_sent, res.lines_acked) == (rest, rest)


def test_marlin_counts_file_commands_only_despite_polls_resends_and_keepalives(tmp_path):
    lines = printer_lines(600)
    emu = marlin(faults=Faults(garble_line=200, drop_line=400))
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                    options={"temp_poll_s": 0.01, "timeout_s": 0.3})
    assert stop is None, stop
    polls = [c for c in emu.executed if c == "M105"]
    assert len(polls) > 5 and emu.resends                          # polls, a resend, a probe
    assert (res.lines_total, res.lines_sent, res.lines_acked) == (600, 600, 600)


def test_the_cli_summary_says_how_many_lines_the_file_has(tmp_path):
    gc = write(tmp_path, printer_lines(300), "p.gcode")
    r = CliRunner().invoke(main, ["send", str(gc), "--port", "sim://marlin?speed=20", "-q",
                                  "--no-journal"])
    assert r.exit_code == 0, r.output
    assert "sent 300 lines to marlin" in r.output
