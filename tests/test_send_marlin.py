"""Marlin streaming against the Marlin emulator over a real pty."""

from __future__ import annotations

import threading
from functools import reduce

import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.send import Cancel, SendStopped, send_file
from stiacciato.send import journal as jr
from stiacciato.send.gcode import marlin_checksum, marlin_frame
from stiacciato.send.emulate import MarlinEmulator
from stiacciato.send.marlin import parse_temperatures

from test_send_support import (Faults, expected, marlin, marlin_again, printer_lines, run,
                               run_or_give_up, write)


def _file_cmds(emu) -> list[str]:
    """What the printer executed from the file (not our M110 handshake)."""
    return [c for c in emu.executed if not c.startswith("M110")]


def test_frame_bytes_and_checksum():
    assert marlin_frame(1, "G1 X1") == b"N1 G1 X1*96\n"
    assert marlin_frame(0, "M110 N0") == b"N0 M110 N0*125\n"
    payload = b"N123 G1 X10.5 Y-3 E0.25 F1800"
    assert marlin_checksum(payload) == reduce(lambda a, b: a ^ b, payload, 0)


def test_wire_bytes_exactly(tmp_path):
    emu = marlin()
    res, stop = run(emu, write(tmp_path, ["G1 X1 ; go", "(note) G1  Y2", "M117 hello world"],
                               "a.gcode"), "marlin")
    assert stop is None
    assert bytes(emu.received) == (b"N0 M110 N0*125\n" + b"N1 G1 X1*96\n"
                                   + marlin_frame(2, "G1 Y2") + marlin_frame(3, "M117 hello world"))
    assert emu.resends == []


def test_10k_lines_execute_once_in_order(tmp_path):
    lines = printer_lines(10_000)
    emu = marlin()
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin")
    assert stop is None, stop
    assert res.completed and res.lines_acked == 10_000
    assert _file_cmds(emu) == expected(lines, "marlin")
    assert emu.executed_n[1:] == list(range(1, 10_001))      # line numbers, no gaps, no repeats
    assert emu.max_queue <= 1                                  # one in flight
    assert jr.read(res.journal).finished


@pytest.mark.parametrize("fault", [
    Faults(garble_line=300),
    Faults(garble_line=300, no_ok_after_resend=True),
    Faults(drop_line=300),
    Faults(stray_ok_after=300),
])
def test_recoverable_faults_complete_the_job(tmp_path, fault):
    lines = printer_lines(800)
    emu = marlin(faults=fault)
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                    options={"timeout_s": 0.4})
    assert stop is None, stop
    cmds = _file_cmds(emu)
    probes = [c for c in cmds if c == "M105"]          # a numbered keep-alive after a timeout
    assert [c for c in cmds if c != "M105"] == expected(lines, "marlin")
    assert len(probes) <= 1
    if fault.garble_line or fault.drop_line:
        assert emu.resends                            # it was recovered by a resend
        # the ok Marlin prints right behind a Resend acknowledges the rejected line: swallowed
        assert not any("no line outstanding" in w for w in res.warnings), res.warnings


def test_stale_duplicate_resends_are_ignored_with_several_in_flight(tmp_path):
    # The first burst (N1..N4) is written at once; N1 arrives garbled, so N2..N4 each draw
    # another `Resend: 1` that must not trigger a second rewind.
    lines = printer_lines(300)
    emu = marlin(faults=Faults(garble_line=2))
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin", window=4)
    assert stop is None, stop
    assert emu.resends == [1, 1, 1, 1]                        # one real, three stale
    assert bytes(emu.received).count(marlin_frame(1, "M140 S60")) == 2   # rewound once
    assert _file_cmds(emu) == expected(lines, "marlin")


def test_gives_up_after_ten_identical_resend_requests(tmp_path):
    lines = printer_lines(100)
    emu = marlin(faults=Faults(always_garble_n=40))
    path = write(tmp_path, lines, "p.gcode")
    res, stop = run(emu, path, "marlin", options={"resend_grace_s": 0.01})
    assert stop is not None and "10 times" in str(stop) and stop.line == 40
    assert emu.resends.count(40) == 11
    st = jr.read(path.with_name("p.gcode.journal"))
    assert st.stop_reason and st.complete < 40
    assert _file_cmds(emu)[: st.complete] == expected(lines[: st.complete], "marlin")


@pytest.mark.parametrize("fault,kind", [(Faults(reset_after=250), "reset"),
                                        (Faults(vanish_after=250), "lost")])
def test_reset_or_vanished_port_stops_with_the_journal(tmp_path, fault, kind):
    lines = printer_lines(600)
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(faults=fault)
    res, stop = run(emu, path, "marlin")
    assert stop is not None and kind in str(stop)
    st = jr.read(path.with_name("p.gcode.journal"))
    assert not st.finished and 0 < st.complete <= st.acked <= 250
    # every line there is a move: the last 16 acknowledged (Marlin's planner) may not have
    # run, and 2 more are doubted for an ok the link faked or ate
    assert st.complete == st.acked - 16 - 2
    assert _file_cmds(emu)[: st.complete] == expected(lines[: st.complete], "marlin")


def test_busy_keeps_a_long_homing_alive(tmp_path):
    lines = ["G28", "G1 X10 F3000", "G28", "G1 Y10"]
    emu = marlin(speed=1.0, home_s=0.8, keepalive_s=0.1)
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                    options={"timeout_s": 0.3, "long_timeout_s": 0.3})
    assert stop is None, stop
    assert not [w for w in res.warnings if "no answer" in w]   # busy: extended, no probe sent
    assert _file_cmds(emu) == expected(lines, "marlin")


def test_temperatures_are_parsed_and_shown(tmp_path):
    assert parse_temperatures("ok T:201.3 /210.0 B:59.8 /60.0 @:127 B@:0") == {
        "T": (201.3, 210.0), "B": (59.8, 60.0)}
    seen = []
    emu = marlin(speed=50.0, heat_rate_c_s=4.0)
    lines = ["M104 S200", "M109 S200", "G1 X1"]
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                    on_progress=lambda p: seen.append(dict(p.temperatures)))
    assert stop is None, stop
    temps = [t["T"] for t in seen if "T" in t]
    assert temps and temps[-1][1] == 200.0 and temps[-1][0] > 190.0


def test_m109_r0_waits_only_until_the_hot_end_is_at_room_temperature(tmp_path):
    """Cooling stops at the room's temperature, and a wait for 0 with it (Marlin gives up when
    cooling stalls); the emulator waited for ever."""
    emu = marlin(speed=50.0, heat_rate_c_s=4.0)
    res, stop = run(emu, write(tmp_path, ["M109 S60", "M109 R0", "G1 X1"], "p.gcode"),
                    "marlin")
    assert stop is None and res.completed, stop
    assert emu.temp["T"] <= 26.0


@pytest.mark.parametrize("wait, waited", [("M109 S180", False), ("M109 R180", True)])
def test_m109_s_waits_only_while_heating_and_r_while_cooling_too(tmp_path, wait, waited):
    """Marlin's M109 S is "wait for heating": a hot end above it goes on at once; R waits for
    it to cool down as well (a print's first layer at a lower temperature)."""
    seen = []
    emu = marlin(speed=50.0, heat_rate_c_s=4.0)
    lines = ["M109 S200", wait, "G1 X1"]
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                    on_progress=lambda p: seen.append(dict(p.temperatures)))
    assert stop is None, stop
    hot = emu.temp["T"]
    assert (hot <= 181.0) == waited
    assert emu.target["T"] == 180.0


def test_cancel_stops_heating_and_motion(tmp_path):
    lines = ["M104 S200", "M109 S200"] + printer_lines(400)
    emu = marlin(speed=1.0)
    cancel = Cancel()
    threading.Timer(0.5, cancel.cancel).start()
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin", cancel=cancel)
    assert stop is not None and stop.cancelled
    wire = bytes(emu.received)
    assert b"\nM108\n" in wire and b"\nM410\n" in wire and b"\nM104 S0\n" in wire
    assert emu.target["T"] == 0.0


def test_printer_resume_needs_the_flag_and_never_homes(tmp_path):
    lines = printer_lines(900)
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(faults=Faults(vanish_after=500))
    res, stop = run(emu, path, "marlin")
    assert stop is not None
    c = jr.read(path.with_name("p.gcode.journal")).complete
    # the stop line says how, as GRBL's does (it said only the journal's name)
    assert str(stop).endswith(f"lines up to {c} are complete; journal p.gcode.journal, resume "
                              "with --resume --i-know-printer-resume (risky: the nozzle stood "
                              f"on the print; it goes on after line {c})"), str(stop)
    with pytest.raises(StiacciatoError, match="i-know-printer-resume"):
        send_file(path, "sim://marlin", "marlin", resume=True,
                  journal=path.with_name("p.gcode.journal"))
    # a board that resets when the port opens has lost its position: refused, nothing sent
    emu_reset = marlin()
    with pytest.raises(StiacciatoError, match="printer restarted when the port opened"):
        send_file(path, emu_reset.port, "marlin", resume=True, printer_resume=True)
    assert not any(b"G1" in ln for ln in bytes(emu_reset.received).split(b"\n"))
    # and for good: the retry would open the port without the reset, on a lost position
    with pytest.raises(StiacciatoError, match="lost its position: this print cannot be resumed"):
        send_file(path, marlin(reset_on_open=False).port, "marlin", resume=True,
                  printer_resume=True)
    # sent again from the start, it is a new job: a stop in it can be resumed again
    emu3 = marlin(faults=Faults(vanish_after=400))
    _, stop3 = run(emu3, path, "marlin")
    assert stop3 is not None
    state = jr.read(path.with_name("p.gcode.journal"))
    assert not state.position_lost
    c = state.complete
    # and a board that kept power and position (no reset on opening) resumes it
    emu2 = marlin_again(emu3)
    res2, stop2 = run(emu2, path, "marlin", resume=True, printer_resume=True)
    assert stop2 is None, stop2
    rest = expected(lines[c:], "marlin")
    cmds = _file_cmds(emu2)
    pre = cmds[: len(cmds) - len(rest)]
    assert cmds[len(pre):] == rest
    assert not any(p.startswith("G28") for p in pre)
    assert "M190 S60" in pre and "M109 S200" in pre and any(p.startswith("G92 E") for p in pre)
    # off the part before the heating waits and before the fan
    lift = pre.index("G1 Z2 F600")
    assert lift < pre.index("M190 S60") and lift < pre.index("M109 S200")
    assert pre.index("M109 S180") < lift          # softened first, as Marlin's recovery does
    assert all(lift < i for i, p in enumerate(pre) if p.startswith("M106"))
    assert any("printer" in w for w in res2.warnings)


@pytest.mark.parametrize("temps_on_ok", [True, False])
def test_an_ok_lost_on_the_wire_does_not_stall_the_job(tmp_path, temps_on_ok):
    # The printer ran the line; only its `ok` was lost. The numbered M105 after the silence
    # draws the ok that completes the line: the job must go on, not wait one ok behind forever
    # (each silence drawing another M105 and no file line going out again).
    lines = printer_lines(300)
    emu = marlin(temps_on_ok=temps_on_ok, faults=Faults(drop_ok=150))
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                                options={"timeout_s": 0.3})
    assert stop is None, stop
    assert res.completed and res.lines_acked == 300
    assert [c for c in _file_cmds(emu) if c != "M105"] == expected(lines, "marlin")
    assert _file_cmds(emu).count("M105") == 1          # one probe a lost ok, no endless probing
    # the M105's ok credits the line before it (N149: ok 1 is our M110's) at once when it
    # carries the temperatures; without them the probe is given up on after another silence
    assert res.warnings == ["no answer for 0.3 s; sent N150 M105",
                            "1 'ok'(s) lost on the wire before N150 M105; going on" if temps_on_ok
                            else "an 'ok' was lost on the wire (no answer to N150 M105 for "
                            "0.3 s); going on"]
    assert jr.read(res.journal).finished


class _GoesMute(MarlinEmulator):
    """Marlin that still hears the host but whose replies stop after `after` oks (a broken
    TX line, a board stuck in a loop that still runs what it receives)."""

    def __init__(self, after: int, **kw) -> None:
        kw.setdefault("speed", 2000.0)
        super().__init__(**kw)
        self.after, self.oks = after, 0

    def emit(self, text: str) -> None:
        self.oks += text.startswith("ok")
        if self.oks < self.after:
            super().emit(text)


@pytest.mark.parametrize("emu", [
    lambda: marlin(faults=Faults(always_garble_n=120)),      # the link too noisy to go on
    lambda: _GoesMute(120),                                  # the printer stopped answering
])
def test_a_job_the_sender_gives_up_on_leaves_the_heaters_off(tmp_path, emu):
    # Not Ctrl-C: the streamer itself stops. The printer, hot and idle, must not be left with
    # the nozzle at 200 °C standing on the print; it may be waiting for a line number other
    # than the next one (here N120, asked for again and again), so the stop goes unnumbered.
    lines = printer_lines(400)
    device = emu()
    if not device.port:
        device.start()
    res, stop = run(device, write(tmp_path, lines, "p.gcode"), "marlin",
                    options={"timeout_s": 0.3, "resend_grace_s": 0.01})
    assert stop is not None and not stop.cancelled
    assert device.target == {"T": 0.0, "B": 0.0}
    assert "heaters off" in str(stop)


def test_an_unplugged_printer_is_said_to_be_maybe_still_hot(tmp_path):
    emu = marlin(faults=Faults(vanish_after=150))
    res, stop = run(emu, write(tmp_path, printer_lines(400), "p.gcode"), "marlin")
    assert stop is not None and "lost" in str(stop)
    assert "may still be on" in str(stop)


class _Complains(MarlinEmulator):
    """Marlin that prints `message` once it has run `after` commands, and goes on."""

    def __init__(self, after: int, message: str, **kw) -> None:
        kw.setdefault("speed", 2000.0)
        super().__init__(**kw)
        self.after, self.message = after, message

    def _finish(self, now: float) -> None:
        super()._finish(now)
        if self.acks == self.after:
            self.emit(self.message)


@pytest.mark.parametrize("message, stops, killed", [
    ("Error:Probing Failed", True, False),          # G29 gave up: no mesh under the print
    ("Error:Failed to enable Bed Leveling", True, False),
    ("Error:Thermal Runaway, system stopped! Heater_ID: 0", True, True),   # _temp_error: kill()
    ("Error:Printer halted. kill() called!", True, True),
    ("Error:MINTEMP triggered, system stopped! Heater_ID: bed", True, True),
    ("Error:Printer stopped due to errors. Fix the error and use M999 to restart.", True, False),
    ('Error:Unknown command: "M862.3"', False, False),    # OctoPrint goes on after these too
    ("Error:open failed, File: x.gco.", False, False),
])
def test_a_printer_error_stops_the_print_and_is_not_reported_as_sent(tmp_path, message, stops,
                                                                     killed):
    lines = printer_lines(300)
    path = write(tmp_path, lines, "p.gcode")
    emu = _Complains(100, message)
    emu.start()
    res, stop = run(emu, path, "marlin")
    if not stops:
        assert stop is None and res.completed and message in res.messages
        return
    assert stop is not None and message in str(stop) and not stop.cancelled
    assert emu.target == {"T": 0.0, "B": 0.0}                # not left hot on the part
    st = jr.read(path.with_name("p.gcode.journal"))
    assert not st.finished and st.complete < 100 and message in (st.stop_reason or "")
    # a killed Marlin let its steppers go and comes back only through a reset: no resume
    assert st.position_lost is killed
    if killed:
        with pytest.raises(StiacciatoError, match=r"killed in the middle of the print.*lost "
                           r"its position: this print cannot be resumed"):
            run(marlin(reset_on_open=False), path, "marlin", resume=True, printer_resume=True)


def test_a_dry_run_never_touches_the_real_printers_journal(tmp_path):
    # The real print stops (unplugged); before resuming it, the workshop tries the file on the
    # emulator. That dry run kept the same journal: run through, it made the real --resume say
    # the job had completed; a resume tried on the emulator (which resets when opened) recorded
    # the position as lost, so the real print could never be resumed.
    lines = printer_lines(600)
    path = write(tmp_path, lines, "p.gcode")
    first = marlin(faults=Faults(vanish_after=300))
    _, stop = run(first, path, "marlin")
    assert stop is not None
    real = path.with_name("p.gcode.journal")
    before = real.read_bytes()
    with pytest.raises(StiacciatoError, match="no journal to resume from"):
        send_file(path, "sim://marlin?speed=2000", resume=True, printer_resume=True)
    res = send_file(path, "sim://marlin?speed=5000", options={"temp_poll_s": 0})
    assert res.completed and res.journal == path.with_name("p.gcode.sim.journal")
    assert real.read_bytes() == before
    state = jr.read(real)
    assert not state.finished and not state.position_lost and state.complete > 0
    res2, stop2 = run(marlin_again(first), path, "marlin", resume=True, printer_resume=True)
    assert stop2 is None, stop2
    assert res2.resumed_from == state.complete


def test_a_printer_resume_can_be_rehearsed_on_the_emulator_from_its_url(tmp_path):
    # every sim://marlin restarted when the port opened, so a dry run's --resume was always
    # refused (and its journal marked the position lost): reset_on_open=0 keeps the board up
    lines = printer_lines(600)
    path = write(tmp_path, lines, "p.gcode")
    with pytest.raises(StiacciatoError):
        send_file(path, "sim://marlin?speed=5000&vanish_after=300", options={"temp_poll_s": 0})
    tried = tmp_path / "tried.journal"          # the refusal marks its journal's position lost
    tried.write_bytes(path.with_name("p.gcode.sim.journal").read_bytes())
    with pytest.raises(StiacciatoError, match=r"the emulator keeps it with \?reset_on_open=0"):
        send_file(path, "sim://marlin?speed=5000", resume=True, printer_resume=True,
                  journal=tried, options={"temp_poll_s": 0})
    res = send_file(path, "sim://marlin?speed=5000&reset_on_open=0", resume=True,
                    printer_resume=True, options={"temp_poll_s": 0})
    assert res.completed and res.resumed_from is not None and res.resumed_from > 0


def test_a_line_longer_than_marlin_s_command_buffer_is_refused_before_the_port_opens(tmp_path):
    # Marlin keeps the first MAX_CMD_SIZE - 1 (95) characters of a line and drops the rest,
    # its `*checksum` with them: every copy draws a Resend, and the job used to stop after ten
    # of them blaming a noisy link. The frame is `N<n> <text>*<cs>`.
    long_msg = "M117 " + "x" * 90
    lines = ["G28", "G1 X1 F600", long_msg, "G1 X2"]
    emu = marlin()
    try:
        with pytest.raises(StiacciatoError, match="95") as err:
            send_file(write(tmp_path, lines, "p.gcode"), emu.port, "marlin",
                      options={"temp_poll_s": 0})
    finally:
        emu.stop()
    assert err.value.line == 3 and not isinstance(err.value, SendStopped)
    assert emu.log == []                       # nothing went out
    fits = "M117 " + "x" * (95 - len("N9999999  *255") - 4)
    res, stop = run(marlin(), write(tmp_path, lines[:2] + [fits], "q.gcode"), "marlin")
    assert stop is None and res.completed


def test_a_print_stopped_in_its_header_is_sent_again_from_the_start(tmp_path):
    """Stopped while heating, before its first move: nothing printed, so `--resume` sends the
    file from the start, as on GRBL. It was refused without --i-know-printer-resume and, with
    it, failed on 'the nozzle position at this line is not known from the file'."""
    head = ["M140 S60", "M104 S170"] + ["M105"] * 38       # temperature reports, no move
    lines = head + printer_lines(300)
    path = write(tmp_path, lines, "p.gcode")
    _, stop = run(marlin(faults=Faults(vanish_after=30)), path, "marlin")
    assert stop is not None
    complete = jr.read(path.with_name("p.gcode.journal")).complete
    assert 0 < complete < 40                              # in the header
    assert str(stop).endswith(f"journal p.gcode.journal, resume with --resume (nothing had been "
                              f"printed by line {complete}: it starts from the beginning)")
    emu = marlin()                                        # resets on open, as most boards do
    res, stop = run(emu, path, "marlin", resume=True)
    assert stop is None, stop
    assert _file_cmds(emu) == expected(lines, "marlin")   # every line, from the first
    assert res.resumed_from == 0 and res.lines_sent == len(lines)
    assert any(f"nothing had been printed by line {complete}" in w for w in res.warnings)


def test_stop_print_on_the_printer_s_display_stops_the_stream(tmp_path):
    # Marlin's MarlinUI::abort_print, for a print streamed from a host, only prints
    # `//action:cancel`: the firmware runs whatever comes next. Here it comes ahead of N100's ok;
    # after N100 the printer must receive the unnumbered stop sequence and nothing else.
    lines = printer_lines(300)
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(faults=Faults(lcd_cancel_after=101))      # ack 1 is our M110
    res, stop = run(emu, path, "marlin")
    assert stop is not None and not stop.cancelled and "//action:cancel" in str(stop)
    n100 = marlin_frame(100, expected(lines, "marlin")[99])
    rx = bytes(emu.received)
    assert rx[rx.index(n100) + len(n100):] == b"M108\nM410\nM104 S0\nM140 S0\nM107\n"
    assert emu.target == {"T": 0.0, "B": 0.0}
    st = jr.read(path.with_name("p.gcode.journal"))
    assert not st.finished and "//action:cancel" in (st.stop_reason or "")


def test_pause_print_on_the_printer_s_display_holds_the_stream_until_it_resumes(tmp_path):
    # `//action:pause` (ahead of N100's ok): not a byte until `//action:resume`, then the rest
    lines = printer_lines(300)
    emu = marlin(faults=Faults(lcd_pause_after=101))
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin", 60.0)
    assert stop is None, stop
    assert emu.lcd_pause_rx == b""
    assert _file_cmds(emu) == expected(lines, "marlin")
    assert emu.executed_n[1:] == list(range(1, 301))
    assert any("//action:pause" in w for w in res.warnings)


def test_a_pause_the_firmware_ran_itself_holds_the_stream_until_it_says_resumed(tmp_path):
    # `//action:paused` (M600, a filament runout: Marlin pauses and resumes by itself) was
    # ignored and the print streamed on into the paused printer's queue; OctoPrint mirrors it
    # and holds back until `//action:resumed`
    lines = printer_lines(300)
    emu = marlin(faults=Faults(firmware_pause_after=101))
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin", 60.0)
    assert stop is None, stop
    # the line N101 goes on N100's ok, which comes ahead of `paused` (the pause runs after
    # that command); nothing after it while it was paused
    n101 = marlin_frame(101, expected(lines, "marlin")[100])
    assert emu.lcd_pause_rx == n101
    assert _file_cmds(emu) == expected(lines, "marlin")
    assert emu.executed_n[1:] == list(range(1, 301))
    assert [w for w in res.warnings if "paused" in w or "resumed" in w] == [
        "the printer paused itself (//action:paused): nothing more is sent until it resumes"]
    assert [m for m in res.messages if m.startswith("//action:")] == [
        "//action:paused", "//action:resumed"]                 # the firmware's own words
    # the `resumed` itself ended the pause: the lost-resumed fallback (the next ok) and its
    # warning were not needed


def test_a_firmware_pause_whose_resumed_was_lost_ends_at_the_printer_s_next_ok(tmp_path):
    # `//action:resumed` lost on the wire held the stream for ever (until Ctrl-C), the printer
    # resumed and standing idle, hot, on the part. Marlin answers a line only once it has run
    # it and its own pause (M600) runs none, so the ok of N101, sent before the pause, is the
    # printer going on; the print ends as it would have, every line once
    lines = printer_lines(300)
    emu = marlin(faults=Faults(firmware_pause_after=101, resumed_lost=True))
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin", 60.0)
    assert stop is None, stop
    assert "lost //action:resumed" in emu.events
    n101 = marlin_frame(101, expected(lines, "marlin")[100])
    assert emu.lcd_pause_rx == n101                         # nothing more while it was paused
    assert _file_cmds(emu) == expected(lines, "marlin")
    assert emu.executed_n[1:] == list(range(1, 301))
    assert [m for m in res.messages if m.startswith("//action:")] == ["//action:paused"]
    assert [w for w in res.warnings if "resumed" in w] == [
        "the printer answered a line while it had paused itself, so it has resumed (its "
        "//action:resumed was not seen): printing on"]


def test_a_firmware_pause_without_keep_alives_is_waited_out_not_a_printer_gone_silent(tmp_path):
    # The line sent on the ok before `//action:paused` waits in the paused printer's queue;
    # a Marlin without HOST_KEEPALIVE says nothing until the operator has changed the
    # filament. Its ordinary timeout ran out meanwhile: probes, then 'the printer stopped
    # answering' and the heaters off in the middle of the filament change. Waited on the
    # long timeout, as an M0 without keep-alives is; the print ends, every line once.
    lines = printer_lines(300)
    emu = marlin(keepalive_s=1e6, faults=Faults(firmware_pause_after=101))
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin", 60.0,
                               options={"timeout_s": 0.1, "max_timeouts": 2})
    assert stop is None, stop
    assert emu.lcd_pause_rx == marlin_frame(101, expected(lines, "marlin")[100])   # no probe
    assert _file_cmds(emu) == expected(lines, "marlin")
    assert emu.executed_n[1:] == list(range(1, 301))


@pytest.mark.parametrize("action, reason", [
    ("disconnect", "the printer asked the host to disconnect (//action:disconnect)"),
    ("poweroff", "the printer was killed (//action:poweroff, Marlin's ACTION_ON_KILL: it "
                 "halted)")])
def test_disconnect_and_poweroff_from_the_printer_stop_the_stream(tmp_path, action, reason):
    # both were ignored: the sender printed on into a printer that had let go of the host or
    # been killed (its `Error:Printer halted` garbled or lost). After N100 nothing goes but the
    # heaters-off lines every stop sends.
    lines = printer_lines(300)
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(faults=Faults(**{f"{action}_after": 101}))
    res, stop = run(emu, path, "marlin")
    assert stop is not None and not stop.cancelled
    assert str(stop).startswith(f"{path}:99: {reason}; heaters off")   # ahead of N100's ok
    n100 = marlin_frame(100, expected(lines, "marlin")[99])
    rx = bytes(emu.received)
    assert rx[rx.index(n100) + len(n100):] == b"M104 S0\nM140 S0\nM107\n"
    st = jr.read(path.with_name("p.gcode.journal"))
    assert st.records[-1]["kind"] == "stop" and st.stop_reason == reason
    assert st.position_lost is (action == "poweroff")     # killed: the steppers let go


def test_a_print_whose_printer_restarted_mid_job_is_never_resumed(tmp_path):
    # `start` in mid-job: the board came up unhomed, at 0, heaters cold. A resume never homes
    # and travels from the position the printer had; on a board that keeps power when the port
    # opens nothing else would notice. Refused before the port opens; a restart in the header
    # (nothing printed yet) is sent again from the start.
    lines = printer_lines(600)
    path = write(tmp_path, lines, "p.gcode")
    res, stop = run(marlin(faults=Faults(reset_after=250)), path, "marlin")
    assert stop is not None and "'start' received" in str(stop)
    assert str(stop).endswith("journal p.gcode.journal, this print cannot be resumed (the "
                              "printer lost its position)"), str(stop)
    assert jr.read(path.with_name("p.gcode.journal")).position_lost
    again = marlin(reset_on_open=False)
    with pytest.raises(StiacciatoError, match=r"restarted \(in the middle of the print.*lost "
                       r"its position: this print cannot be resumed"):
        run(again, path, "marlin", resume=True, printer_resume=True)
    assert bytes(again.received) == b""
    res, stop = run(marlin(faults=Faults(reset_after=4)), path, "marlin")   # after M110 and 3
    assert stop is not None
    res, stop = run(marlin(reset_on_open=False), path, "marlin", resume=True)
    assert stop is None and res.resumed_from == 0 and res.lines_acked == 600


def test_a_nul_byte_before_an_ok_is_line_noise_not_a_lost_ok(tmp_path):
    # `\x00ok` hid the ok: the sender waited out its timeout and probed with a numbered M105
    lines = printer_lines(200)
    emu = marlin(faults=Faults(nul_before_ok=100))
    # 5 s of silence before the probe: a hidden ok waits that long and warns; a stalled host
    # (a loaded machine) does not reach it by chance
    res, stop = run(emu, write(tmp_path, lines, "p.gcode"), "marlin", options={"timeout_s": 5.0})
    assert stop is None, stop
    assert bytes(emu.received) == b"N0 M110 N0*125\n" + b"".join(
        marlin_frame(i, t) for i, t in enumerate(expected(lines, "marlin"), 1))
    assert not res.warnings


@pytest.mark.parametrize("temps_on_ok", [True, False])
def test_wait_with_a_line_in_flight_probes_for_the_lost_ok_at_its_second_wait(tmp_path,
                                                                              temps_on_ok):
    # N99's `ok` is lost on the wire (ok 1 is our M110's). Marlin with NO_TIMEOUTS then says
    # `wait`: its queue is empty, it has nothing to do, while the sender still has N99 in
    # flight. That is the lost ok, as OctoPrint reads it (supportWait): the numbered M105 goes
    # out at the second `wait` (the first may have crossed a line on the wire), its `ok T:…`
    # credits N99, and the job goes on; nothing is sent twice. It
    # used to be logged and the job sat out the silence timeout (10 s; here 600, so only the
    # `wait` can recover it before the guard cancels). A firmware that answers M105 with a bare
    # `ok` (`temps_on_ok=False`) leaves the probe owed, its ok gone to N99: two more `wait`s
    # say so, and the probe is given up on; that too sat out the 10 s.
    # 1 s, Marlin's own example value (NO_TIMEOUTS 1000)
    lines = printer_lines(200)
    emu = marlin(wait_s=1.0, temps_on_ok=temps_on_ok, faults=Faults(drop_ok=100))
    heard: list[int] = []                   # bytes the printer had received at each `wait`
    emit = emu.emit
    emu.emit = lambda text: (heard.append(len(emu.received)) if text == "wait" else None,
                             emit(text))[1]
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                                options={"timeout_s": 600.0})
    assert stop is None, stop
    cmds = expected(lines, "marlin")
    rx = bytes(emu.received)
    probe = rx.index(marlin_frame(100, "M105")) + len(marlin_frame(100, "M105"))
    after = rx.index(marlin_frame(101, cmds[99])) + len(marlin_frame(101, cmds[99]))
    # the probe at the second `wait` (N99 at the head), given up at the second after it
    assert sum(n < probe for n in heard) == 2
    assert sum(probe <= n < after for n in heard) == (0 if temps_on_ok else 2)
    assert bytes(emu.received) == (
        b"N0 M110 N0*125\n" + b"".join(marlin_frame(i, t) for i, t in enumerate(cmds[:99], 1))
        + marlin_frame(100, "M105")
        + b"".join(marlin_frame(i, t) for i, t in enumerate(cmds[99:], 101)))
    assert res.completed and res.lines_acked == 200
    assert res.warnings == [
        "'wait' from the printer (its queue empty) with N99 unanswered; sent N100 M105",
        "1 'ok'(s) lost on the wire before N100 M105; going on" if temps_on_ok else
        "an 'ok' was lost on the wire (N100 M105 unanswered and the printer's queue empty: "
        "'wait'); going on"]
    assert jr.read(res.journal).finished


def test_the_wait_behind_a_long_command_s_ok_draws_no_probe(tmp_path):
    # Marlin says `wait` right behind the ok of a command that outlasted NO_TIMEOUTS (here a
    # 1.2 s dwell, no line received meanwhile): it crosses the next line on the wire, which is
    # not lost. Probed at once, every G28, M109 or M190 of a print drew an M105 and a warning
    # that a line was unanswered; a lost line or ok repeats the `wait`, and that is probed.
    lines = ["G4 P1200", "G90", "G91", "G90"]
    emu = marlin(speed=1.0, wait_s=0.5)
    res, stop = run_or_give_up(emu, write(tmp_path, lines, "p.gcode"), "marlin",
                                options={"timeout_s": 600.0})
    assert stop is None, stop
    assert bytes(emu.received) == b"N0 M110 N0*125\n" + b"".join(
        marlin_frame(i, t) for i, t in enumerate(expected(lines, "marlin"), 1))
    assert not res.warnings, res.warnings


def _vanished_print(tmp_path):
    """A print whose port vanished with the nozzle well above the bed: its path, the printer."""
    path = write(tmp_path, printer_lines(600), "p.gcode")
    first = marlin(faults=Faults(vanish_after=450))
    _, stop = run(first, path, "marlin")
    assert stop is not None and "--i-know-printer-resume" in str(stop)
    assert first.pos[2] > 0.5
    return path, first


def test_a_printer_restarted_while_nobody_listened_is_never_resumed(tmp_path):
    """The port vanished, and the printer was reset or power-cycled meanwhile; the new
    connection does not reset it, so no `start` comes. It woke at 0,0,0, unhomed, and the
    resume (which never homes) travelled back from there: offset, or into the part. Only M114
    tells, asked before anything moves: 0,0,0 where the file had the nozzle above 0.5 mm."""
    from stiacciato.send import gcode as gc
    from stiacciato.send.gcode import modal_state_at

    path, first = _vanished_print(tmp_path)
    c = jr.read(path.with_name("p.gcode.journal")).complete
    x, y, z = modal_state_at(gc.load(path, "marlin"), c).file_pos()
    assert z > 0.5
    cold = marlin_again(first)
    cold.power_cycle()
    with pytest.raises(StiacciatoError, match=rf"^.*p\.gcode: the printer reports X0 Y0 Z0 "
                       rf"where the file had the nozzle at X{x:g} Y{y:g} Z{z:g} when the print "
                       r"stopped: the printer restarted since the stop \(reset or power-cycled "
                       r"while nobody listened, its 'start' unseen\), so its position is lost; "
                       r"this print cannot be resumed$"):
        run(cold, path, "marlin", resume=True, printer_resume=True)
    assert bytes(cold.received) == b"N0 M110 N0*125\nM114\n"     # nothing moved, nothing heated
    assert cold.executed == ["M110 N0", "M114"]
    st = jr.read(path.with_name("p.gcode.journal"))
    assert st.position_lost and not st.finished and st.complete == c
    # journalled: a second try is refused before the port opens, whatever the printer says now
    later = marlin_again(first)
    with pytest.raises(StiacciatoError, match=r"the printer restarted since the stop \(an "
                       r"earlier resume found it at 0,0,0\) and lost its position: this print "
                       r"cannot be resumed"):
        run(later, path, "marlin", resume=True, printer_resume=True)
    assert bytes(later.received) == b""


def test_a_printer_that_kept_power_resumes_after_its_position_is_asked(tmp_path):
    """The same stop on a printer that kept power: M114 says where the nozzle stands (not
    0,0,0), and the resume goes on, numbered from N1 as before (the M114 is unnumbered)."""
    from stiacciato.send import gcode as gc
    from stiacciato.send.resume import printer_preamble

    path, first = _vanished_print(tmp_path)
    c = jr.read(path.with_name("p.gcode.journal")).complete
    kept = marlin_again(first)
    res, stop = run(kept, path, "marlin", resume=True, printer_resume=True)
    assert stop is None and res.completed and res.resumed_from == c
    pre = printer_preamble(gc.load(path, "marlin"), c)
    assert bytes(kept.received).startswith(b"N0 M110 N0*125\nM114\n"
                                           + marlin_frame(1, pre[0].text)
                                           + marlin_frame(2, pre[1].text))
    assert kept.executed[:2] == ["M110 N0", "M114"]
    assert not jr.read(path.with_name("p.gcode.journal")).position_lost


def test_a_printer_at_zero_is_a_restart_only_if_the_stop_was_above_half_a_millimetre(tmp_path):
    """printer_restarted's figures, exactly: M114 within 5 µm of 0 on every axis, where the
    file had the nozzle above RESTART_FAR_MM (0.5 mm) at the stop line; at 0.5 mm or below
    (the first layer) it may stand at Z 0 by chance, and any axis away from 0 kept its count."""
    from stiacciato.send import gcode as gc
    from stiacciato.send.resume import POWER_ON_MM, RESTART_FAR_MM, printer_restarted

    assert (RESTART_FAR_MM, POWER_ON_MM) == (0.5, 0.005)
    prog = gc.load(write(tmp_path, ["G28", "G90", "G1 X10 Y20 Z0.5 F600", "G1 X11",
                                    "G1 Z0.501", "G1 X12"], "z.gcode"), "marlin")
    zero = (0.0, 0.0, 0.0)
    assert printer_restarted(zero, prog, 4) is None                 # Z 0.5
    why = printer_restarted(zero, prog, 6)
    assert why is not None and "the nozzle at X12 Y20 Z0.501 when" in why
    assert printer_restarted((0.004, -0.005, 0.0), prog, 6) is not None
    assert printer_restarted((0.0, 0.0, 0.006), prog, 6) is None
    assert printer_restarted((12.0, 20.0, 0.5), prog, 6) is None
    assert printer_restarted(None, prog, 6) is None
