"""GRBL streaming against the GRBL 1.1 emulator over a real pty."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.send import Cancel, send_file
from stiacciato.send import journal as jr
from stiacciato.send.grbl_messages import ERRORS

from test_send_support import (HEADER_THEN_CUT, Faults, cnc_lines, expected, grbl, grbl_again,
                               run, run_or_give_up, stopped_in_header, write)


def _truthful(emu, lines: list[str], complete: int) -> None:
    """The journal's 'complete' line really ran: the executed log covers file lines 1..complete."""
    exp = expected(lines[:complete], "grbl")
    assert emu.executed[: len(exp)] == exp


def test_10k_lines_execute_once_in_order_within_buffer(tmp_path):
    lines = cnc_lines(10_000)
    path = write(tmp_path, lines)
    emu = grbl(speed=1500.0)
    res, stop = run(emu, path, "grbl")
    assert stop is None, stop
    assert res.completed and res.lines_acked == 10_000
    assert emu.executed == expected(lines, "grbl")       # every line once, in order
    assert emu.overruns == 0
    assert 0 < emu.max_unacked <= 128                    # seen from the controller's side
    # the longest line's bytes are kept free, for a spurious ok (test_stray_ok_cannot_overrun)
    assert emu.max_unacked <= 128 - max(len(x) + 1 for x in expected(lines, "grbl"))
    assert emu.max_ring > 128 - 2 * 22                   # and the buffer was really kept full
    assert emu.planner_size == 15
    st = jr.read(res.journal)
    assert st.finished and st.complete == 10_000 and st.acked == len(lines)


def test_smaller_buffer_is_respected(tmp_path):
    lines = cnc_lines(600)
    emu = grbl(rx_buffer=64, speed=150.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl", rx_buffer=64)
    assert stop is None and res.completed
    assert emu.executed == expected(lines, "grbl")
    assert emu.overruns == 0 and emu.max_unacked <= 64


def test_wire_bytes_are_stripped_lines_with_single_newline(tmp_path):
    lines = ["g21 ( units )", "G1  X10.5 Y2  F100 ; first move", "", "%", "  G0 Z5  "]
    emu = grbl()
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is None
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire == b"$I\ng21\nG1X10.5Y2F100\nG0Z5\n"
    assert b"\r" not in wire
    assert emu.executed == ["G21", "G1X10.5Y2F100", "G0Z5"]


def test_dollar_settings_go_send_and_wait(tmp_path):
    # An EEPROM write loses whatever arrives meanwhile: streaming past `$` would overrun.
    lines = cnc_lines(200)
    lines.insert(100, "$110=2500")
    emu = grbl(speed=150.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is None, stop
    assert emu.overruns == 0
    assert emu.settings[110] == 2500
    assert emu.executed == [x for x in expected(lines, "grbl") if not x.startswith("$")]


@pytest.mark.parametrize("latency_s", [0.0, 0.1])
def test_dollar_line_waits_for_an_idle_report_asked_for_after_the_last_ok(tmp_path, latency_s):
    # The `ok` of the move before `$110` arrives right behind an `Idle` report GRBL made before
    # it parsed that move: believing it sends `$110` into a running machine (error:8). Only a
    # report asked for after that `ok` can say the machine is idle. With a slow adapter
    # (latency) the answer to that `?` is not in yet when the sender looks again.
    lines = ["G1 X20 F1200", "$110=2500", "G1 X0"]                  # the move takes 1 s
    emu = grbl(speed=1.0, faults=Faults(stale_status_ack=2),        # acks: $I, then the move
               latency_s=latency_s)
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is None, stop
    assert emu.errors == [] and emu.settings[110] == 2500
    wire = bytes(emu.received)
    between = wire[wire.index(b"G1X20F1200\n"):wire.index(b"$110")]
    assert b"?" in between                                          # it asked, then waited
    assert emu.executed == ["G1X20F1200", "G1X0"]
    assert res.lines_sent == res.lines_acked == 3


def test_error_stops_resets_and_names_the_line(tmp_path):
    lines = cnc_lines(400)
    lines[156] = "G1 X1 Q5"                                # Q: not a GRBL word -> error:20
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0)
    res, stop = run(emu, path, "grbl")
    assert stop is not None and stop.line == 157
    assert "error:20" in str(stop) and ERRORS[20] in str(stop)
    assert str(stop).startswith(f"{path}:157: ")
    wire = bytes(emu.received)
    assert wire.endswith(b"\x18") or b"\x18" in wire[wire.index(b"G1X1Q5"):]
    assert len(emu.executed) < 156                         # nothing after the bad line ran
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.stop_line == 157 and not st.finished
    assert st.complete <= 156
    _truthful(emu, lines, st.complete)


@pytest.mark.parametrize("fault,kind", [
    (Faults(garble_line=120), "error:1"),
    (Faults(alarm_after=150), "ALARM:1"),
    (Faults(reset_after=150), "reset"),
    (Faults(vanish_after=150), "lost"),
])
@pytest.mark.parametrize("report_buffer", [True, False])
def test_faults_stop_cleanly_with_a_truthful_journal(tmp_path, fault, kind, report_buffer):
    # without Bf: (GRBL's default $10=1) only an Idle report says the planner is empty
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    # the emulator spends a copy of the fault as it fires it: both report_buffer runs get one
    emu = grbl(speed=50.0, faults=fault, report_buffer=report_buffer)
    t0 = time.monotonic()
    res, stop = run(emu, path, "grbl")
    assert time.monotonic() - t0 < 15
    assert stop is not None and kind in str(stop)
    st = jr.read(path.with_name("job.nc.journal"))
    assert not st.finished and st.stop_reason
    _truthful(emu, lines, st.complete)
    if fault.garble_line:
        # received line 120 is $I + 119 program lines: file line 119 (all lines are commands)
        assert stop.line == 119 and st.stop_line == 119
        assert st.complete < 119
    else:
        assert st.complete <= st.acked <= 150


def test_stray_ok_cannot_overrun_and_the_job_completes(tmp_path):
    # One line of the buffer is kept in reserve, so a spurious ok (which frees a line's credit
    # too early) never overruns GRBL's ring; the extra ok shows at the end as a warning.
    lines = cnc_lines(800)
    for _ in range(3):
        emu = grbl(speed=150.0, faults=Faults(stray_ok_after=100))
        res, stop = run(emu, write(tmp_path, lines), "grbl")
        assert stop is None, stop
        assert emu.overruns == 0
        assert emu.executed == expected(lines, "grbl")
        assert any("no line outstanding" in w for w in res.warnings)


def test_lost_line_is_noticed_and_not_counted_complete(tmp_path):
    lines = cnc_lines(300)
    path = write(tmp_path, lines)
    emu = grbl(speed=150.0, faults=Faults(drop_line=250))   # file line 249 never arrives
    res, stop = run(emu, path, "grbl", options={"stall_s": 0.3})
    assert stop is not None and "lost" in str(stop)
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.complete < 249
    _truthful(emu, lines, st.complete)


def test_a_lost_line_stops_the_job_at_the_next_sync_and_the_journal_keeps_what_ran(tmp_path):
    # Received line 1000 is $I + 999 file lines: file line 999 never reaches GRBL. Every later
    # ok is credited to the line before its own, so the sender holds back now and then until
    # all it sent is acknowledged: that point never comes, GRBL runs dry and the job stops
    # there, not 2000 lines on; lines up to the last such point provably ran.
    lines = cnc_lines(3000)
    path = write(tmp_path, lines)
    emu = grbl(speed=400.0, faults=Faults(drop_line=1000))
    res, stop = run(emu, path, "grbl", options={"stall_s": 0.3, "sync_s": 0.2})
    assert stop is not None
    assert "the controller never acknowledged 1 line(s): a line was lost on the wire" in str(stop)
    assert stop.line is None                           # the last line sent was not the lost one
    assert stop.result.lines_sent < 2000               # stopped soon after, not at the end
    st = jr.read(path.with_name("job.nc.journal"))
    assert 500 < st.complete < 999                     # not 0: the last sync before the loss
    _truthful(emu, lines, st.complete)
    # nor did it ever claim line 999 while the loss was still unseen (a crash then, and a
    # --resume would have skipped it)
    assert max(r.get("complete", 0) for r in st.records) < 999
    assert f"lines up to {st.complete} are complete" in str(stop)
    assert f"it goes on after line {st.complete}" in str(stop)
    assert f"the lost one is one of lines {st.complete + 1}-" in str(stop)

    emu2 = grbl_again(emu, speed=400.0)
    res2, stop2 = run(emu2, path, "grbl", resume=True)
    assert stop2 is None, stop2
    assert res2.resumed_from == st.complete
    rest = expected(lines[st.complete:], "grbl")
    assert emu2.executed[-len(rest):] == rest          # line 999 and all after it, this time


def _stop_or_give_up(emu, path, **kw):
    """The stop of a run expected to stop by itself (one still waiting after 20 s fails)."""
    _, stop = run_or_give_up(emu, path, "grbl", options={"stall_s": 0.3}, **kw)
    assert stop is not None and not stop.cancelled, stop
    return stop


def test_a_line_lost_in_the_check_pass_stops_it_instead_of_waiting_forever(tmp_path):
    # In $C check mode GRBL reports `Check`, not `Idle`: a stall there is a loss all the same.
    emu = grbl(speed=400.0, faults=Faults(drop_line=100))
    stop = _stop_or_give_up(emu, write(tmp_path, cnc_lines(400)), check=True)
    assert "check pass" in str(stop) and "lost on the wire" in str(stop)
    assert emu.executed == []


def test_a_lost_line_is_found_with_a_send_buffer_smaller_than_the_controller_s(tmp_path):
    # --rx-buffer 64 on a 128-byte GRBL: its empty ring reports 128 bytes free, not 64.
    emu = grbl(speed=400.0, faults=Faults(drop_line=100))
    stop = _stop_or_give_up(emu, write(tmp_path, cnc_lines(400)), rx_buffer=64)
    assert "lost on the wire" in str(stop)


def test_a_long_dwell_is_not_a_lost_line(tmp_path):
    # GRBL 1.1 reports Idle through a G4, its ok owed until the dwell ends: with the ring and the
    # planner empty that looks like a lost line, unless the dwell's own time is waited out.
    lines = ["G21", "G90", "M3 S12000", "G1 X5 F3000", "G4 P1.5"]
    emu = grbl(speed=1.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl", options={"stall_s": 0.2})
    assert stop is None, stop
    assert emu.executed[-1] == "G4P1.5"


def test_the_emulator_s_buffer_sizes_reach_the_sender(tmp_path):
    lines = cnc_lines(300)
    emu = grbl(rx_buffer=64, speed=150.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl")           # no rx_buffer given
    assert stop is None and res.completed
    assert any("receive buffer is 64 bytes" in w for w in res.warnings)
    assert emu.overruns == 0 and emu.max_unacked <= 64


def test_check_pass_finds_the_error_before_anything_moves(tmp_path):
    lines = cnc_lines(300)
    lines[200] = "G1 X5 Q3"
    emu = grbl(speed=50.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl", check=True)
    assert stop is not None and stop.line == 201 and "check pass" in str(stop)
    assert emu.executed == [] and emu.checked[:200] == expected(lines[:200], "grbl")


def test_check_pass_then_the_real_run(tmp_path):
    lines = cnc_lines(300)
    emu = grbl(speed=150.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl", check=True)
    assert stop is None and res.checked
    assert emu.checked == expected(lines, "grbl")
    assert emu.executed == expected(lines, "grbl")


def _tail_after_cancel(emu) -> bytes:
    wire = bytes(emu.received)
    return wire[wire.index(b"!"):]


def test_cancel_hook_holds_resets_and_stops_the_spindle(tmp_path):
    lines = cnc_lines(3000)
    path = write(tmp_path, lines)
    emu = grbl(speed=5.0)
    cancel = Cancel()
    threading.Timer(0.6, cancel.cancel).start()
    res, stop = run(emu, path, "grbl", cancel=cancel)
    assert stop is not None and stop.cancelled
    tail = _tail_after_cancel(emu).replace(b"?", b"")
    assert tail == b"!\x18M5\n"                          # hold, then reset, then spindle off
    ev = emu.events
    assert ev.index("hold") < ev.index("reset")
    assert emu.spindle == "M5" and emu.state != "Run"
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "cancel"
    _truthful(emu, lines, st.complete)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_the_machine_safely(tmp_path, sig):
    lines = cnc_lines(3000)
    emu = grbl(speed=5.0)
    threading.Timer(0.6, lambda: os.kill(os.getpid(), sig)).start()
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is not None and stop.cancelled and sig.name in str(stop)
    assert _tail_after_cancel(emu).replace(b"?", b"") == b"!\x18M5\n"
    assert emu.spindle == "M5"


def test_resume_after_dropped_link_runs_the_same_program(tmp_path):
    lines = cnc_lines(1500)
    path = write(tmp_path, lines)
    emu1 = grbl(speed=100.0, faults=Faults(vanish_after=700))
    res, stop = run(emu1, path, "grbl")
    assert stop is not None and "lost" in str(stop)
    st = jr.read(path.with_name("job.nc.journal"))
    c = st.complete
    assert 0 < c < 700
    _truthful(emu1, lines, c)

    emu2 = grbl_again(emu1, speed=100.0)
    res2, stop2 = run(emu2, path, "grbl", resume=True)
    assert stop2 is None, stop2
    assert res2.resumed_from == c
    rest = expected(lines[c:], "grbl")
    pre = emu2.executed[: len(emu2.executed) - len(rest)]
    assert emu2.executed[len(pre):] == rest
    # the safe restart: modes, retract, spindle, travel, plunge — in that order
    assert pre[0] == "G21G90G54G17G94" and pre[1] == "G0Z5"
    assert pre[2] == "M3S12000" and pre[3].startswith("G4P")
    assert pre[4].startswith("G0X") and pre[5].startswith("G1Z-0.5F")
    # the whole program ran: what the first run completed plus what the second ran
    assert expected(lines[:c], "grbl") + emu2.executed[len(pre):] == expected(lines, "grbl")
    assert jr.read(path.with_name("job.nc.journal")).finished


def test_resume_with_a_profile_plunges_at_its_slowest_plunge_feed(tmp_path):
    """The file does not say which tool is loaded: the restart plunges at the slowest plunge
    feed of the profile's tools (grbl-router's V bit, 200), not the first tool's (300)."""
    lines = cnc_lines(600)
    path = write(tmp_path, lines)
    first = grbl(speed=100.0, faults=Faults(vanish_after=300))
    _, stop = run(first, path, "grbl")
    assert stop is not None
    emu = grbl_again(first, speed=100.0)
    res, stop2 = run(emu, path, "grbl", resume=True, profile="grbl-router")
    assert stop2 is None, stop2
    plunge = [c for c in emu.executed[:8] if c.startswith("G1Z")]
    assert plunge and plunge[0].endswith("F200"), emu.executed[:8]


def test_refusals(tmp_path):
    from stiacciato.errors import StiacciatoError
    path = write(tmp_path, cnc_lines(20))
    with pytest.raises(StiacciatoError, match="no such G-code file"):
        send_file(tmp_path / "missing.nc", "sim://grbl")
    with pytest.raises(StiacciatoError, match="cannot open port /dev/nonexistent-tty"):
        send_file(path, "/dev/nonexistent-tty", "grbl")
    with pytest.raises(StiacciatoError, match="unknown protocol 'tinyg'"):
        send_file(path, "sim://grbl", "tinyg")
    with pytest.raises(StiacciatoError, match="no journal"):
        send_file(path, "sim://grbl", resume=True)
    with pytest.raises(StiacciatoError, match="cannot open port socket://"):
        send_file(path, "socket://127.0.0.1:9", "grbl")


def test_resume_before_the_first_cut_sends_the_whole_file_again(tmp_path):
    """Stopped in the header (modes, spindle start): no X/Y to go back to, and nothing cut, so
    the restart is the file from the start, not a refusal."""
    lines = HEADER_THEN_CUT
    path = stopped_in_header(tmp_path)
    assert jr.read(path.with_name("job.nc.journal")).complete == 4
    emu = grbl(speed=2000.0)
    res, stop = run(emu, path, "grbl", resume=True)
    assert stop is None, stop
    assert any("sent again from the start" in w for w in res.warnings)
    assert emu.executed == expected(lines, "grbl")


def test_a_resume_after_an_alarm_that_loses_the_position_needs_rehomed(tmp_path):
    """ALARM:1 (a hard limit) stops the job with steps lost: resuming at the journal's line
    with that position would cut in the wrong place, so it waits for the operator's word."""
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    res, stop = run(grbl(speed=50.0, faults=Faults(alarm_after=150)), path, "grbl")
    assert stop is not None and "ALARM:1" in str(stop)
    assert "home it or zero it again, then resume with --resume --rehomed (it goes on " \
        "after line" in str(stop)                  # the stop names the resume that will go
    with pytest.raises(StiacciatoError, match=r"stopped on GRBL ALARM:1, after which the "
                       r"machine's position is likely lost.*--home.*--rehomed") as err:
        run(grbl(speed=50.0), path, "grbl", resume=True)
    assert err.value.file.endswith("job.nc.journal")
    res, stop = run(grbl(speed=50.0), path, "grbl", resume=True, rehomed=True)
    assert stop is None and res.completed and res.resumed_from is not None


def test_a_dwell_after_long_moves_is_not_a_lost_line_without_bf(tmp_path):
    """GRBL 1.1's default $10=1 sends no Bf:. The moves before a G4 are acknowledged when
    planned and run for seconds; then GRBL says Idle through the dwell with its ok owed. Timed
    from the last ok, that looked like a lost line and stopped a healthy job."""
    lines = ["G21", "G90", "G0 Z5", "G1 X10 F60", "G1 X20 F60", "G4 P3", "G1 X21 F600"]
    emu = grbl(speed=1.0, report_buffer=False)
    res, stop = run(emu, write(tmp_path, lines), "grbl", journal=False)
    assert stop is None, stop
    assert res.completed and emu.executed[-1] == "G1X21F600"


def test_an_error_stop_holds_before_the_reset_so_the_position_is_kept(tmp_path):
    """A reset while the machine moves is GRBL's ALARM:3 (position lost), which the sender
    caused itself on every error stop; it now holds first, so the resume needs no re-homing."""
    lines = cnc_lines(85)
    path = write(tmp_path, lines)
    emu = grbl(speed=5.0, faults=Faults(garble_line=60))
    res, stop = run(emu, path, "grbl")
    assert stop is not None and "error:" in str(stop)
    assert emu.state != "Alarm" and "ALARM:3" not in str(stop)
    assert emu.events.index("hold") < emu.events.index("reset")
    assert "resume with --resume (it goes on after line" in str(stop)
    assert "--rehomed" not in str(stop)
    res, stop = run(grbl_again(emu, speed=50.0), path, "grbl", resume=True)
    assert stop is None and res.completed


def test_a_ctrl_c_whose_reset_came_in_motion_resumes_only_rehomed(tmp_path):
    """Ctrl-C holds, waits for the machine to stop, then resets; if it never stopped (its `!`
    lost on the wire here; a slow deceleration alike) the reset came in motion, ALARM:3, the
    position lost. An error stop said so in its reason; Ctrl-C journalled a plain cancel, and
    the resume went on without --rehomed."""
    path = write(tmp_path, cnc_lines(3000))
    emu = grbl(speed=5.0, faults=Faults(hold_lost=True))
    cancel = Cancel()
    threading.Timer(0.6, cancel.cancel, ("interrupted (test)",)).start()
    _, stop = run(emu, path, "grbl", cancel=cancel, options={"hold_wait_s": 0.3})
    assert stop is not None and stop.cancelled
    assert "lost hold" in emu.events and emu.state == "Alarm"      # reset in motion
    assert "interrupted (test); the reset raised GRBL ALARM:3" in str(stop)
    assert "home it or zero it again, then resume with --resume --rehomed" in str(stop)
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "cancel" and "ALARM:3" in st.stop_reason
    _resume_needs_rehomed(path, r"stopped on GRBL ALARM:3, after which the machine's position "
                          r"is likely lost.*--rehomed")


def test_a_ctrl_c_waits_out_a_slow_deceleration_before_the_reset(tmp_path):
    """A feed hold from a fast feed on a machine of low acceleration decelerates for seconds
    (Hold:1, a reset then throws ALARM:3). The stop reset after hold_wait whatever the report
    said, and the position was lost; it now waits for Hold:0."""
    path = write(tmp_path, cnc_lines(3000))
    emu = grbl(speed=5.0, decel_s=1.0)
    cancel = Cancel()
    threading.Timer(0.6, cancel.cancel, ("interrupted (test)",)).start()
    _, stop = run(emu, path, "grbl", cancel=cancel, options={"hold_wait_s": 0.3})
    assert stop is not None and stop.cancelled
    assert emu.state != "Alarm" and "ALARM" not in str(stop) and "--rehomed" not in str(stop)
    assert _tail_after_cancel(emu).replace(b"?", b"") == b"!\x18M5\n"


@pytest.mark.parametrize("decel_s, alarm", [(30.0, True), (0.0, False)])
def test_the_emulator_s_reset_in_a_decelerating_hold_is_alarm_3(decel_s, alarm):
    """The emulator's side of the Hold:1 wait: a feed hold decelerating (Hold:1) still moves,
    so a reset then is ALARM:3 and alarm; at rest (Hold:0) the reset keeps the position. The
    sender's test only shows no alarm came, which an emulator that never raised one would
    pass too. Bytes straight to the emulator."""
    emu = grbl(speed=20.0, decel_s=decel_s)
    try:
        with emu._lock:
            for b in b"G1X50F600\n":
                emu.on_byte(b)
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            with emu._lock:
                if emu.state == "Run":
                    break
            time.sleep(0.002)
        with emu._lock:
            emu.on_byte(0x21)
            assert emu._status().startswith("<Hold:1|" if alarm else "<Hold:0|")
            emu.on_byte(0x18)
            assert (emu.state == "Alarm") is alarm       # ALARM:3 raised, $X or $H to unlock
    finally:
        emu.stop()


def test_nothing_is_sent_behind_a_block_that_writes_eeprom(tmp_path):
    # G10 L2/L20, G28.1 and G30.1 write EEPROM with the AVR's interrupts off: every byte that
    # reaches GRBL meanwhile is lost, and a line that loses bytes can still parse as another
    # move (grbl config.h asks senders to wait for the `ok` of such a block). With the planner
    # empty the write starts at once, while the lines streamed behind it are on the wire.
    lines = ["G21", "G90", "G10 L2 P1 X1 Y2 Z0", "G55", "G10 L20 P2 X0 Y0 Z0"] \
        + cnc_lines(120)[4:] + ["G28.1", "G30.1", "G0 X1"]
    emu = grbl(speed=400.0, baud=115200)
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is None, stop
    assert emu.eeprom_lost == 0 and emu.overruns == 0
    assert emu.events.count("eeprom") == 4
    assert emu.offsets[54] == [1.0, 2.0, 0.0]                 # P1 is G54
    assert emu.log == expected(lines, "grbl")


def test_a_resume_after_grbl_restarted_mid_job_needs_rehomed(tmp_path):
    """The welcome banner in mid-job, unasked, is the board restarting (a brown-out, the
    spindle's noise): its machine position now counts from 0 where the tool stood, the G54
    offset in EEPROM is kept, so the work zero has moved by where the tool was. A resume on a
    board that keeps power when the port opens (no second reset to refuse) cut offset by that."""
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0, faults=Faults(reset_after=150))
    res, stop = run(emu, path, "grbl")
    assert stop is not None and "restarted in the middle of the job" in str(stop)
    assert emu.events.count("boot") == 2                       # on open, and in mid-job
    assert "then resume with --resume --rehomed" in str(stop)
    _resume_needs_rehomed(path, r"stopped when GRBL restarted in the middle of it, after which "
                          r"the machine counts its position from where the tool stood, and a "
                          r"resume would cut in the wrong place.*--home.*--rehomed")


def _resume_needs_rehomed(path, match: str) -> None:
    """`--resume` is refused, saying `match`, before a byte goes out (on a board that keeps
    power when the port opens: no restart there to refuse it for), and goes with --rehomed."""
    again = grbl(speed=50.0, reset_on_open=False)
    with pytest.raises(StiacciatoError, match=match):
        run(again, path, "grbl", resume=True)
    assert bytes(again.received) == b""
    res, stop = run(grbl(speed=50.0), path, "grbl", resume=True, rehomed=True)
    assert stop is None and res.completed and res.resumed_from is not None


def _vanished(tmp_path):
    """A job whose port vanished mid-job (Z at -0.5 in the cut, the machine well away from its
    zero; no work offset, the zero taken at power-up): its path and the board it ran on."""
    path = write(tmp_path, cnc_lines(600))
    emu = grbl(speed=100.0, faults=Faults(vanish_after=300))
    _, stop = run(emu, path, "grbl")
    assert stop is not None and "lost" in str(stop) and "--rehomed" not in str(stop)
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.complete > 0 and st.mpos is not None and max(map(abs, st.mpos)) > 1.0
    assert st.records[-1]["kind"] == "lost" and st.records[-1]["mpos"] == list(st.mpos)
    return path, emu


def test_a_resume_on_a_board_that_restarted_as_the_port_opened_needs_rehomed(tmp_path):
    """The port vanished; the new connection resets the board (DTR, most Arduinos): GRBL counts
    its machine position from 0 where the tool stands, at the stop, not at the origin, so even
    a zero with no work offset has moved by that much. The resume went on and cut offset."""
    path, _ = _vanished(tmp_path)
    again = grbl(speed=100.0)                       # resets as the port opens
    with pytest.raises(StiacciatoError, match=r"GRBL restarted when the port opened, so its "
                       r"machine position now counts from where the tool stands \(where the "
                       r"job stopped, not the origin\), and a resume would cut in the wrong "
                       r"place.*--home.*--rehomed; so that a lost link keeps the position "
                       r"next time, keep the board from resetting on open \(`stty -F PORT "
                       r"-hupcl`"):
        run(again, path, "grbl", resume=True)
    assert again.events.count("boot") == 1
    assert bytes(again.received).replace(b"?", b"") == b"$I\n"     # the handshake only
    assert again.executed == []
    # journalled: a second try on a board that no longer resets is refused before it opens
    kept = grbl_again(again, speed=100.0)
    with pytest.raises(StiacciatoError, match=r"GRBL restarted when the port opened.*--rehomed"):
        run(kept, path, "grbl", resume=True)
    assert bytes(kept.received) == b""
    res, stop = run(grbl(speed=100.0), path, "grbl", resume=True, rehomed=True)
    assert stop is None and res.completed


def test_a_resume_on_a_board_reset_while_nobody_listened_needs_rehomed(tmp_path):
    """The port vanished and the board was power-cycled (or its reset pressed) meanwhile; the
    new connection does not reset it (-hupcl), so no banner comes unasked and the handshake's
    soft reset answers. Only the machine position tells: exactly 0 where the journal last had
    it away from 0. The resume went on from a zero that had moved to where the tool stood."""
    path, first = _vanished(tmp_path)
    st = jr.read(path.with_name("job.nc.journal"))
    cold = grbl(speed=100.0, reset_on_open=False)   # a new board: MPos 0 where the tool stands
    at = " ".join(f"{a}{v:g}" for a, v in zip("XYZ", st.mpos))
    with pytest.raises(StiacciatoError, match=rf"GRBL reports machine position 0,0,0 where the "
                       rf"journal last had it at {at}: the board restarted since the stop "
                       r"\(power-cycled or reset, its banner unseen\).*--home.*--rehomed"):
        run(cold, path, "grbl", resume=True)
    assert cold.executed == []
    # journalled: from here only the operator's word resumes it, even on a board that kept power
    with pytest.raises(StiacciatoError, match=r"GRBL reports machine position 0,0,0.*--rehomed"):
        run(grbl_again(first, speed=100.0), path, "grbl", resume=True)
    res, stop = run(grbl_again(first, speed=100.0), path, "grbl", resume=True, rehomed=True)
    assert stop is None and res.completed


def test_a_zero_machine_position_is_a_restart_only_past_half_a_millimetre_on_every_axis():
    """reset_since_stop's figures, exactly: 0,0,0 now (to a micron, each axis) where the journal
    had the tool more than STOP_FAR_MM (0.5 mm) from 0 on some axis; at 0.5 mm or nearer the
    stop may have ended at machine zero by chance. A banner on open says so whatever the
    positions; no position known, nothing is said."""
    from stiacciato.send.grbl_messages import STOP_FAR_MM, reset_since_stop

    assert STOP_FAR_MM == 0.5
    zero = (0.0, 0.0, 0.0)
    assert reset_since_stop(False, zero, (0.5, 0.0, -0.5)) is None
    why = reset_since_stop(False, zero, (0.0, 0.501, 0.0))
    assert why is not None and "journal last had it at X0 Y0.501 Z0:" in why
    assert reset_since_stop(False, zero, (0.0, 0.0, -2.0)) is not None
    # any axis away from 0 now is a machine that kept its count
    assert reset_since_stop(False, (0.0, 0.0, 0.002), (10.0, 10.0, -1.0)) is None
    assert reset_since_stop(False, (1e-7, 0.0, 0.0), (10.0, 10.0, -1.0)) is not None
    assert reset_since_stop(False, None, (10.0, 10.0, -1.0)) is None
    assert reset_since_stop(False, zero, None) is None
    assert reset_since_stop(True, None, None).startswith("GRBL restarted when the port opened")


def test_the_machine_position_of_a_wpos_report_adds_the_last_work_offset():
    """$10=0 reports WPos: the machine position is WPos + WCO (the offset last reported, 0
    before one); MPos is taken as it is, and a report with neither gives none."""
    from stiacciato.send.grbl_messages import Status, machine_position

    assert machine_position(Status("Idle", wpos=(1.0, 2.0, -3.0)), (10.0, 20.0, -5.0)) \
        == (11.0, 22.0, -8.0)
    assert machine_position(Status("Idle", wpos=(1.0, 2.0, -3.0)), None) == (1.0, 2.0, -3.0)
    assert machine_position(Status("Idle", mpos=(4.0, 5.0, 6.0)), (10.0, 20.0, -5.0)) \
        == (4.0, 5.0, 6.0)
    assert machine_position(Status("Idle"), (1.0, 1.0, 1.0)) is None
    assert machine_position(None, None) is None


def test_a_nul_byte_before_an_ok_is_line_noise_not_a_lost_ok(tmp_path):
    # `\x00ok` (OctoPrint #1770, Prusa-Firmware #2686): read as a message, the count went one
    # ok behind and the job stopped at the next sync, "a line was lost on the wire"
    lines = cnc_lines(300)
    emu = grbl(faults=Faults(nul_before_ok=100))
    res, stop = run(emu, write(tmp_path, lines), "grbl")
    assert stop is None, stop
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire == b"$I\n" + b"".join(x.encode() + b"\n" for x in expected(lines, "grbl"))
    assert emu.executed == expected(lines, "grbl") and res.lines_acked == 300


def test_a_line_of_79_characters_goes_and_one_of_80_is_refused_before_anything_is_sent(tmp_path):
    # GRBL keeps LINE_BUFFER - 1 = 79 characters of a line (the 80th byte of its buffer ends
    # it) and answers a longer one with error:11 without running it.
    longest = "G0X1." + "0" * 74                                   # 79 characters
    emu = grbl()
    res, stop = run(emu, write(tmp_path, ["G21", longest, "G0X0"]), "grbl")
    assert stop is None, stop
    assert emu.errors == [] and emu.executed == ["G21", longest, "G0X0"]
    emu = grbl()
    res, stop = run(emu, write(tmp_path, ["G21", longest + "0", "G0X0"]), "grbl")
    assert res is None and stop.line == 2
    assert "line is 80 characters; GRBL takes at most 79" in str(stop)
    assert bytes(emu.received).replace(b"?", b"") == b"$I\n" and emu.executed == []


@pytest.mark.parametrize("latency_s", [0.0, 0.1])
def test_the_job_ends_only_on_an_idle_report_made_after_the_last_ok(tmp_path, latency_s):
    # The last move's `ok` comes right behind an Idle report GRBL made before parsing it: the
    # job is done only when a report asked for later says Idle (the move takes 1 s), else the
    # sender would close the port, and journal the job finished, with the move still running.
    emu = grbl(speed=1.0, faults=Faults(stale_status_ack=2), latency_s=latency_s)
    res, stop = run(emu, write(tmp_path, ["G1 X20 F1200"]), "grbl")
    assert stop is None, stop
    assert emu.executed == ["G1X20F1200"] and jr.read(res.journal).finished


def test_complete_trails_the_acknowledged_line_by_what_may_be_planned_and_two_lines(tmp_path):
    """Lines 1-30 acknowledged, all moves: without a report 15 blocks may still be planned
    (lines 16-30), with Bf only those it holds, Idle none; 2 more lines are doubted for an ok
    the link faked or ate, and nothing passes the line where the counts last agreed."""
    from collections import deque

    from stiacciato.send import gcode as gc
    from stiacciato.send.grbl import GrblStreamer
    from stiacciato.send.grbl_messages import Status

    prog = gc.load(write(tmp_path, [f"G1 X{i} F600" for i in range(1, 41)]), "grbl")
    for st, sync, done in ((None, 40, 13), (Status("Run"), 40, 13),
                           (Status("Run", planner_free=10), 40, 23), (Status("Idle"), 40, 28),
                           (Status("Idle"), 20, 20)):
        s = GrblStreamer(None, prog)
        s._items, s._floor, s._complete, s._sync_line = list(prog.lines), 0, 0, sync
        s._update_complete(29, deque(range(30), maxlen=64), st)
        assert s._complete == done, (st, sync)


def test_an_alarm_whose_alarm_line_was_lost_stops_on_the_status_report(tmp_path):
    # A probe failing in the last moves (ALARM:5: not critical, GRBL still answers `?`), every
    # line acknowledged, and the `ALARM:5` line lost on the wire: only the status reports say
    # `<Alarm|…>`. The sender waited for an Idle report
    # that never comes, for ever; it now stops at the first Alarm report, as for ALARM:N (hold,
    # reset, journalled), and the resume asks --rehomed: the code, and so whether the position
    # was kept, is not known.
    lines = ["G21", "G90", "G0 Z5", "G1 X20 F600", "G1 Y20", "G0 Z5"]
    path = write(tmp_path, lines)
    emu = grbl(speed=5.0, faults=Faults(alarm_after=1 + len(lines), alarm_lost=True,
                                        alarm_code=5))
    stop = _stop_or_give_up(emu, path)
    assert "lost ALARM:5" in emu.events                   # raised, and never reached the host
    assert str(stop).startswith(f"{path}:6: GRBL is in alarm (its status report says Alarm; "
                                "the ALARM line itself was not seen")
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire == b"$I\n" + b"".join(x.encode() + b"\n" for x in expected(lines, "grbl")) \
        + b"!\x18"                                        # hold, then the reset; nothing more
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "stop" and "ALARM line itself was not seen" in st.stop_reason
    assert not st.finished and st.complete < len(lines)
    with pytest.raises(StiacciatoError, match=r"stopped on a GRBL alarm whose ALARM line was "
                       r"not seen.*--home.*--rehomed"):
        run(grbl(speed=50.0), path, "grbl", resume=True)
    res, stop = run(grbl(speed=50.0), path, "grbl", resume=True, rehomed=True)
    assert stop is None and res.completed


def test_error_9_after_an_alarm_whose_line_was_lost_is_that_alarm(tmp_path):
    # A non-critical alarm in mid-job (ALARM:5, a probe that failed) with its line lost on the
    # wire: the lines still in GRBL's buffer come back as error:9 (locked out in alarm) before
    # any status report says Alarm. Stopped as an error, the job resumed without re-homing.
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0, faults=Faults(alarm_after=150, alarm_lost=True, alarm_code=5))
    res, stop = run(emu, path, "grbl")
    assert stop is not None and "lost ALARM:5" in emu.events
    assert stop.line == 150 and emu.errors[0] == (expected(lines, "grbl")[149], 9)
    assert str(stop).startswith(f"{path}:150: GRBL error:9 (G-code commands are locked out "
                                "during alarm or jog state.) on 'G1X5.40Y2.6': GRBL is in "
                                "alarm and the ALARM line itself was not seen")
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "stop" and st.stop_line == 150
    _truthful(emu, lines, st.complete)
    with pytest.raises(StiacciatoError, match=r"stopped on a GRBL alarm whose ALARM line was "
                       r"not seen.*--rehomed"):
        run(grbl(speed=50.0), path, "grbl", resume=True)


@pytest.mark.parametrize("code", [1, 2])
def test_a_hard_limit_whose_alarm_line_was_lost_stops_as_silence_and_resumes_only_rehomed(tmp_path,
                                                                                          code):
    # GRBL 1.1 in a critical alarm (hard or soft limit) spins in protocol.c waiting for a reset:
    # no `?` is answered, no line parsed. With `ALARM:1` lost on the wire the job can only stop
    # as "stopped answering", which used to be journalled as a lost link and resumed without
    # re-homing, at a position the limit switch's sudden halt had lost. A soft limit (ALARM:2)
    # halts alike, and with its line lost nothing tells it from the hard one.
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0, faults=Faults(alarm_after=150, alarm_lost=True, alarm_code=code))
    stop = _stop_or_give_up(emu, path)
    assert f"lost ALARM:{code}" in emu.events and "critical" in emu.events
    assert emu.status_unanswered >= 5                   # polled at 5 Hz, answered never
    assert emu.status_unanswered <= bytes(emu.received).count(b"?")   # each `?` counted once
    assert emu.errors == []                             # nothing parsed after the alarm: no error:9
    assert emu.log == expected(lines, "grbl")[:149]     # $I and 149 lines acknowledged
    assert str(stop).startswith(f"{path}:149: GRBL stopped answering for 5 s")
    assert "then resume with --resume --rehomed" in str(stop)
    sent = bytes(emu.received).replace(b"?", b"")
    head, tail = sent[:sent.index(b"!")], sent[sent.index(b"!"):]
    assert tail == b"!\x18"                             # the hold, the reset; nothing more
    wire = [x.encode() for x in expected(lines, "grbl")]
    k = head.count(b"\n") - 1
    assert k > 149 and head == b"$I\n" + b"".join(x + b"\n" for x in wire[:k])
    assert emu.state == "Alarm" and not emu.critical    # the reset ends the loop, not the alarm
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "lost" and "stopped answering" in st.stop_reason
    _truthful(emu, lines, st.complete)
    _resume_needs_rehomed(path, r"stopped when GRBL stopped answering in the middle of it.*"
                          r"whether the machine's position was kept cannot be told.*--rehomed")


def test_with_polling_off_a_hard_limit_whose_alarm_line_was_lost_still_stops_as_silence(tmp_path):
    # Polling off (poll_hz 0), the sender asks `?` only when an ok is overdue; silence was
    # told only with polling on, so GRBL in its critical loop left the job waiting for ever
    # (here the guard's "stalled"), and the Ctrl-C that ends it offered a resume without
    # --rehomed. A `?` unanswered for the status timeout is the same silence.
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0, faults=Faults(alarm_after=150, alarm_lost=True))
    _, stop = run_or_give_up(emu, path, "grbl", options={"stall_s": 0.3, "poll_hz": 0})
    assert stop is not None and not stop.cancelled, stop
    assert "critical" in emu.events and emu.status_unanswered >= 1
    assert str(stop).startswith(f"{path}:149: GRBL stopped answering for 5 s")
    assert "then resume with --resume --rehomed" in str(stop)
    assert emu.state == "Alarm" and not emu.critical    # held, then reset


@pytest.mark.parametrize("code, lost", [(1, True), (2, False), (3, True), (4, False), (5, False),
                                        (9, False), (13, False)])
def test_only_a_hard_limit_or_a_reset_in_motion_loses_the_position(code, lost):
    # GRBL's alarm table: ALARM:1 (hard limit) and ALARM:3 (reset in motion) say "position is
    # likely lost"; ALARM:2 (soft limit) says "retained", the probe and homing alarms stop no
    # motion mid-job. A resume after ALARM:3 without --rehomed cut where the lost steps put it;
    # one after a soft limit was kept waiting for a homing it does not need.
    from stiacciato.send.grbl import position_doubt
    why = position_doubt(f"GRBL ALARM:{code}: the machine stopped")
    assert (why == f"the job stopped on GRBL ALARM:{code}, after which the machine's position "
            "is likely lost") if lost else why is None


def test_a_stop_s_reset_reads_up_to_the_banner_and_keeps_the_alarm_before_it():
    """The reset's wait took the alarm before the banner but never the banner itself (its
    predicate was false for every line that was not an alarm), so each stop and Ctrl-C read
    on for the whole boot_wait, swallowing what came after the banner."""
    from stiacciato.send.grbl import GrblStreamer, _Stop

    class Said:                              # a link that says these lines, then nothing
        def __init__(self, lines):
            self.lines, self.written = list(lines), b""

        def write(self, data):
            self.written += data

        def get(self, timeout):
            return self.lines.pop(0) if self.lines else None

    link = Said(["ALARM:3", "", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"])
    s = GrblStreamer(link, None, boot_wait_s=60.0)
    stop = _Stop("interrupted", 7)
    s._reset(stop)
    assert link.written == b"\x18"
    assert stop.reason == "interrupted; the reset raised GRBL ALARM:3"
    assert link.lines == ["[MSG:'$H'|'$X' to unlock]"]      # read no further than the banner
