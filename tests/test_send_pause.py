"""Program pauses (M0): the machine holds, the operator reads the file's message, and only the
operator's answer sends the cycle start — checked byte by byte against the emulators."""

from __future__ import annotations

import time
from typing import Any

import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.send import Cancel, Pause, send_file
from stiacciato.send import journal as jr
from stiacciato.send.gcode import load, marlin_frame

from test_send_support import (TOOL_CHANGE_MSG, expected, grbl, grbl_again, marlin,
                               printer_lines, run, run_or_give_up, tool_change_lines, write)


def _m0_line(lines: list[str]) -> int:
    return lines.index("M0") + 1


class _Operator:
    """An on_pause callback that looks at the emulator while it is asked, then answers."""

    def __init__(self, emu, answer: bool = True, wait_s: float = 0.4, cancel: Cancel | None = None):
        self.emu, self.answer, self.wait_s, self.cancel = emu, answer, wait_s, cancel
        self.pauses: list[Pause] = []
        self.seen: list[dict] = []

    def __call__(self, pause: Pause) -> bool:
        emu = self.emu
        at_call = {"wire": bytes(emu.received), "executed": list(emu.executed),
                   "log": list(emu.log), "state": getattr(emu, "state", None),
                   "ring": len(getattr(emu, "ring", b""))}
        time.sleep(self.wait_s)                  # the operator changes the tool
        at_call["executed_after"] = list(emu.executed)
        at_call["log_after"] = list(emu.log)
        at_call["wire_at_return"] = bytes(emu.received)
        self.pauses.append(pause)
        self.seen.append(at_call)
        if self.cancel is not None:
            self.cancel.cancel("interrupted (SIGINT)")
        return self.answer


def test_grbl_holds_at_m0_shows_the_msg_and_resumes_only_when_told(tmp_path):
    lines = tool_change_lines()
    path = write(tmp_path, lines)
    m0 = _m0_line(lines)
    emu = grbl(speed=400.0)
    op = _Operator(emu)
    res, stop = run(emu, path, "grbl", on_pause=op)
    assert stop is None, stop
    assert len(op.pauses) == 1
    pause, seen = op.pauses[0], op.seen[0]
    assert pause == Pause(line=m0, message=TOOL_CHANGE_MSG, command="M0")
    # asked while GRBL held at the M0: everything before it ran, nothing after it was parsed
    assert seen["state"] == "Hold"
    assert seen["executed"] == expected(lines[:m0], "grbl")          # ... M5 G0Z5 G0X0Y0 M0
    assert seen["log"] == expected(lines[:m0 - 1], "grbl")           # the M0 not acknowledged
    assert seen["ring"] > 0                                          # the next lines wait
    assert seen["executed_after"] == seen["executed"] and seen["log_after"] == seen["log"]
    # byte by byte: the cycle start went out once, after the callback returned, not before
    assert b"~" not in seen["wire_at_return"]
    wire = bytes(emu.received)
    assert wire.count(b"~") == 1 and wire.index(b"~") >= len(seen["wire_at_return"])
    assert wire.index(b"~") > wire.index(b"\nM0\n")
    assert emu.events.index("pause") < emu.events.index("resume")
    # and then the whole program ran, once, in order
    assert emu.executed == expected(lines, "grbl")
    assert res.completed and res.lines_acked == res.lines_sent == len(expected(lines, "grbl"))
    assert f"pause at line {m0}: {TOOL_CHANGE_MSG}" in res.messages
    st = jr.read(res.journal)
    kinds = [(r["kind"], r.get("line")) for r in st.records if r["kind"] in ("pause", "resume")]
    assert kinds == [("pause", m0), ("resume", m0)]
    assert st.finished and st.complete == len(lines)


@pytest.mark.parametrize("how", ["declined", "ctrl-c"])
def test_grbl_stop_at_a_pause_is_safe_and_resume_pauses_again(tmp_path, how):
    lines = tool_change_lines()
    path = write(tmp_path, lines)
    m0 = _m0_line(lines)
    emu = grbl(speed=400.0)
    cancel = Cancel()
    op = _Operator(emu, answer=False, wait_s=0.1) if how == "declined" else \
        _Operator(emu, answer=True, wait_s=0.1, cancel=cancel)
    res, stop = run(emu, path, "grbl", on_pause=op, cancel=cancel)
    assert stop is not None and stop.cancelled
    reason = f"stopped at the program pause on line {m0}" if how == "declined" \
        else "interrupted (SIGINT)"
    assert reason in str(stop)
    wire = bytes(emu.received)
    assert b"~" not in wire                                   # never resumed
    tail = wire[len(op.seen[0]["wire_at_return"]):].replace(b"?", b"")
    assert tail == b"!\x18M5\n"                               # hold, reset, spindle off
    assert "ALARM:3" not in emu.events and emu.state != "Alarm"   # a reset in Hold:0 is clean
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "cancel" and not st.finished
    assert 0 < st.complete < m0
    assert emu.executed[: len(expected(lines[: st.complete], "grbl"))] == \
        expected(lines[: st.complete], "grbl")

    # --resume goes through the same pause again, and asks again
    emu2 = grbl_again(emu, speed=400.0)
    op2 = _Operator(emu2, wait_s=0.05)
    res2, stop2 = run(emu2, path, "grbl", resume=True, on_pause=op2)
    assert stop2 is None, stop2
    assert [p.line for p in op2.pauses] == [m0] and op2.pauses[0].message == TOOL_CHANGE_MSG
    rest = expected(lines[st.complete:], "grbl")
    assert emu2.executed[len(emu2.executed) - len(rest):] == rest
    assert res2.lines_sent == res2.lines_acked == len(rest)     # the restart moves not counted
    assert jr.read(path.with_name("job.nc.journal")).finished


def test_grbl_check_pass_does_not_pause_the_real_run_does(tmp_path):
    lines = tool_change_lines(30, 30)
    emu = grbl(speed=400.0)
    op = _Operator(emu, wait_s=0.0)
    res, stop = run(emu, write(tmp_path, lines), "grbl", check=True, on_pause=op)
    assert stop is None, stop
    assert res.checked and emu.checked == expected(lines, "grbl")   # $C parsed the M0, no hold
    assert len(op.pauses) == 1 and bytes(emu.received).count(b"~") == 1


def _swap_filament(tmp_path, lines: list[str], **emulator: Any):
    """Print `lines`, whose "M0 Swap" asks for the red filament, with an operator who answers
    after looking at the printer: (emulator, the M0's line, what the operator saw, result)."""
    path = write(tmp_path, lines, "p.gcode")
    m0 = lines.index("M0 Swap") + 1
    emu = marlin(speed=2000.0, **emulator)
    op = _Operator(emu)
    res, stop = run(emu, path, "marlin", on_pause=op)
    assert stop is None, stop
    assert op.pauses == [Pause(line=m0, message="Swap to the red filament", command="M0 Swap",
                               protocol="marlin")]
    return emu, m0, op.seen[0], res


def test_marlin_pauses_at_m0_until_the_callback_returns_then_sends_m108(tmp_path):
    body = printer_lines(120)
    lines = body[:60] + ["M400", "; MSG,Swap to the red filament", "M0 Swap", "G1 X5 Y5"] \
        + body[60:]
    # a keep-alive every 50 ms at this speed
    emu, m0, seen, res = _swap_filament(tmp_path, lines, keepalive_s=100.0)
    cmds = [c for c in seen["executed"] if not c.startswith("M110")]
    assert cmds == expected(lines[: m0 - 1], "marlin")         # the M0 itself still waiting
    assert seen["executed_after"] == seen["executed"]
    assert emu.executed[len(seen["executed"])] == "M0 Swap"
    # byte by byte: the M0 was the last frame before the callback returned; M108 only after
    wire = bytes(emu.received)
    n0 = len(expected(lines[:m0], "marlin"))                  # its N: the comment has none
    assert seen["wire_at_return"].endswith(marlin_frame(n0, "M0 Swap"))
    assert wire[len(seen["wire_at_return"]):].startswith(marlin_frame(n0 + 1, "M108"))
    assert wire.count(b" M108*") == 1
    assert [c for c in emu.executed if not c.startswith("M110") and c != "M108"] == \
        expected(lines, "marlin")
    assert res.lines_sent == res.lines_acked == len(expected(lines, "marlin"))   # no M108
    assert "echo:Swap" in res.messages                        # Marlin's own echo of M0's text


def test_marlin_timed_m0_and_grbl_m1_need_nobody(tmp_path):
    # Marlin's `M0 S1` ends by itself; GRBL 1.1 ignores M1: no callback needed, none refused
    emu = marlin(speed=20.0, keepalive_s=2.0)
    res, stop = run(emu, write(tmp_path, ["G28", "M0 S1", "G1 X5 F3000"], "p.gcode"), "marlin")
    assert stop is None, stop
    emu = grbl()
    res, stop = run(emu, write(tmp_path, ["G21", "M1", "G0 X1"]), "grbl")
    assert stop is None and emu.executed == ["G21", "M1", "G0X1"]


def test_a_pause_nobody_can_answer_is_refused_before_the_port_opens(tmp_path):
    lines = tool_change_lines(30, 30)
    path = write(tmp_path, lines)
    emu = grbl()
    with pytest.raises(StiacciatoError) as err:
        send_file(path, emu.port, "grbl")
    emu.stop()
    assert err.value.line == _m0_line(lines) and str(err.value).startswith(f"{path}:")
    assert TOOL_CHANGE_MSG in str(err.value) and "--resume-pauses" in str(err.value)
    assert emu.opens == 0 and bytes(emu.received) == b""       # nothing was sent
    assert not path.with_name("job.nc.journal").exists()


def test_pause_messages_come_from_the_file_as_written(tmp_path):
    path = write(tmp_path, [
        "(MSG,Load T1)", "G21", "M0",                              # the MSG is not right above
        "(note)", "", "(MSG, Turn the board over )", "; flip it", "M00",
        "G0 X1", "M0 (MSG,inline wins)",
        "M5", "(just a comment)", "M0",
        "M1",
    ])
    assert load(path, "grbl").pauses == {3: "program pause (M0)", 8: "Turn the board over",
                                         10: "inline wins", 13: "just a comment"}
    path = write(tmp_path, ["G28", "M0 Insert the magnets", "M1", "; MSG,Swap", "M0",
                            "M0 S30", "M1 P500", "M117 Hello", "M104 S200", "M10"], "p.gcode")
    assert load(path, "marlin").pauses == {2: "Insert the magnets", 3: "program pause (M1)",
                                           5: "Swap"}


@pytest.mark.parametrize("report_buffer,last_move", [(True, False), (False, False), (True, True)])
def test_grbl_a_feed_hold_before_the_m0_is_not_the_pause(tmp_path, report_buffer, last_move):
    """The operator presses feed hold while moves before the M0 are still planned: Hold:0 with
    the M0 next to acknowledge, yet not the pause. Nobody is asked, no `~` goes; after the
    operator's own cycle start the real M0 asks exactly once (with Bf or by the position).
    `last_move`: the hold comes during the very last move, one block planned (Bf:14)."""
    import threading
    lines = tool_change_lines(30, 20)
    lines.insert(lines.index("M5"), "G1 X50 Y50 F600")      # a long cut right before the change
    path = write(tmp_path, lines)
    m0 = _m0_line(lines)
    emu = grbl(speed=6.0, report_buffer=report_buffer)
    calls: list[tuple[str | None, int]] = []

    def op(pause: Pause) -> bool:
        calls.append((emu.flow, len(emu.planner)))
        return True

    held = {}

    def operator() -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end:
            with emu._lock:
                if last_move and emu.flow == "sync" and emu._motion_blocks() == 1:
                    held["planner"] = len(emu.planner)
                    emu.on_byte(0x21)                      # hold in the last move at once
                    break
            if not last_move and emu.flow == "sync" and emu.planner:
                time.sleep(0.1)
                with emu._lock:
                    held["planner"] = len(emu.planner)
                    emu.on_byte(0x21)                      # feed hold on the machine
                break
            time.sleep(0.002)
        time.sleep(1.5)                                    # several Hold:0 reports go by
        held["calls"] = list(calls)
        held["tildes"] = bytes(emu.received).count(b"~")
        with emu._lock:
            emu.on_byte(0x7E)                              # the machine's cycle-start button

    threading.Thread(target=operator, daemon=True).start()
    res, stop = run_or_give_up(emu, path, "grbl", 40.0, on_pause=op, journal=False)
    assert stop is None, stop
    assert held["planner"] > 0 and held["calls"] == [] and held["tildes"] == 0
    assert calls == [("hold", 0)]                          # at the real M0, once
    assert emu.log == expected(lines, "grbl") and emu.executed[-1] == expected(lines, "grbl")[-1]
    assert res.completed and f"pause at line {m0}: {TOOL_CHANGE_MSG}" in res.messages


def test_marlin_declining_with_a_window_runs_no_line_after_the_m0(tmp_path):
    """With lines in flight (window 4) nothing past an M0 is sent before its ok, so the cancel
    sequence's M108, which ends the wait, runs no file line after it."""
    body = printer_lines(40)
    after = ["G1 X5 Y5 F3000", "G1 X50 Y50 E5", "G1 X5 Y80 E5"]
    lines = body[:20] + ["M400", "; MSG,Swap", "M0 Swap"] + after + body[20:]
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(speed=200.0, keepalive_s=20.0)
    res, stop = run(emu, path, "marlin", on_pause=lambda p: False, journal=False, window=4)
    assert stop is not None and "stopped at the program pause on line 23" in str(stop)
    ex = [c for c in emu.executed if not c.startswith("M110")]
    assert ex.index("M0 Swap") == len(ex) - 6                 # then only the cancel sequence
    assert ex[ex.index("M0 Swap") + 1:] == ["M108", "M410", "M104 S0", "M140 S0", "M107"]
    assert not any(a in emu.executed for a in after)


@pytest.mark.parametrize("report_buffer", [True, False])
def test_grbl_declining_at_the_pause_journals_every_line_before_it_complete(tmp_path,
                                                                            report_buffer):
    """At a detected M0 the planner is empty, so the journal's complete line is the last line
    before the M0 (not 15 moves back, as without Bf it would be): --resume starts at the M0."""
    lines = tool_change_lines(60, 40)
    path = write(tmp_path, lines)
    m0 = _m0_line(lines)
    before = max(i + 1 for i, x in enumerate(lines[:m0 - 1]) if expected([x], "grbl"))
    emu = grbl(report_buffer=report_buffer)
    res, stop = run(emu, path, "grbl", on_pause=lambda p: False)
    assert stop is not None and stop.result.last_complete_line == before
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.complete == before


@pytest.mark.parametrize("decline", [True, False])
def test_marlin_complete_at_the_pause_is_the_line_before_then_the_m0(tmp_path, decline):
    body = printer_lines(40)
    lines = body[:20] + ["M400", "; MSG,Swap", "M0 Swap"] + body[20:]
    path = write(tmp_path, lines, "p.gcode")
    m0 = lines.index("M0 Swap") + 1
    seen: list[int] = []

    def op(pause: Pause) -> bool:
        seen.append(jr.read(path.with_name("p.gcode.journal")).complete)
        return not decline

    emu = marlin(speed=200.0, keepalive_s=20.0)
    res, stop = run(emu, path, "marlin", on_pause=op)
    assert seen == [m0 - 2]                                   # M400, right before the note
    if decline:
        assert stop.result.last_complete_line == m0 - 2
    else:
        acks = [r for r in jr.read(path.with_name("p.gcode.journal")).records
                if r["kind"] == "ack" and r.get("complete", 0) >= m0]
        assert stop is None and res.completed and acks


def test_marlin_m0_without_keepalives_waits_for_the_knob_not_a_timeout(tmp_path):
    """Keep-alives off: the M0 is silent while the printer waits, yet is not declared lost (it
    takes the long timeout); the printer's own knob resumes it."""
    import threading
    body = printer_lines(40)
    lines = body[:20] + ["M400", "M0 Swap", "G1 X5 Y5"] + body[20:]
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(speed=2000.0, keepalive_s=2000.0 * 600)

    def knob() -> None:
        end = time.monotonic() + 20
        while not emu.wait_user and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(1.5)                                    # well past timeout_s
        with emu._lock:
            emu.wait_user = False                          # the operator presses the knob
            emu._finish(time.monotonic())

    threading.Thread(target=knob, daemon=True).start()
    res, stop = run(emu, path, "marlin", on_pause=lambda p: True, journal=False,
                    options={"timeout_s": 0.3, "temp_poll_s": 0})
    assert stop is None, stop
    assert res.completed and "M0 Swap" in emu.executed


@pytest.mark.parametrize("text,user", [("M0 S0", True), ("M0 P0", True), ("M1 S0.0", True),
                                       ("M0 S2", False), ("M0 P500", False), ("M1 S0.5", False)])
def test_marlin_a_zero_time_pause_waits_for_the_user(tmp_path, text, user):
    body = printer_lines(10)
    lines = body[:5] + [text] + body[5:]
    path = write(tmp_path, lines, "p.gcode")
    assert (6 in load(path, "marlin").pauses) is user
    emu = marlin(speed=2000.0, keepalive_s=2.0)
    asked: list[Pause] = []
    res, stop = run(emu, path, "marlin", on_pause=lambda p: asked.append(p) or True,
                    journal=False)
    assert stop is None, stop
    assert [p.line for p in asked] == ([6] if user else [])


def test_marlin_without_m0_still_stops_for_the_operator_after_the_moves(tmp_path):
    # Marlin compiles M0/M1 only with a display or EMERGENCY_PARSER (gcode.cpp: #if
    # HAS_RESUME_CONTINUE); a bare board answers `echo:Unknown command: "M0 Swap"` and `ok`
    # and prints on: the filament swap the file stops for used to pass unasked.
    body = printer_lines(120)
    lines = body[:60] + ["; MSG,Swap to the red filament", "M0 Swap", "G1 X5 Y5"] + body[60:]
    emu, m0, seen, res = _swap_filament(tmp_path, lines, resume_continue=False)
    cmds = [c for c in seen["executed"] if not c.startswith("M110")]
    # asked once every move before it had run (an M400 waited for them), nothing after it sent
    assert cmds == expected(lines[:m0], "marlin") + ["M400"]
    assert seen["wire_at_return"].endswith(marlin_frame(len(cmds), "M400"))
    assert seen["executed_after"] == seen["executed"]
    assert [c for c in emu.executed if not c.startswith("M110") and c != "M400"] == \
        expected(lines, "marlin")
    assert res.completed and any("Unknown command" in w and "M0" in w for w in res.warnings)
    st = jr.read(res.journal)
    assert [r.get("line") for r in st.records if r["kind"] == "pause"] == [m0]


def test_marlin_without_m0_says_so_before_the_operator_is_asked(tmp_path):
    """The warning belongs at the pause (resume from here, not from the printer's knob), not in
    the summary once the print is done: with on_warning it comes as it arises, and the result
    keeps it only without one."""
    lines = ["G28", "G1 X1 F600", "M0 Swap", "G1 X5 Y5"]
    path = write(tmp_path, lines, "p.gcode")
    events: list[str] = []

    def on_pause(p: Pause) -> bool:
        events.append(f"asked at {p.line}")
        return True
    res, stop = run(marlin(speed=2000.0, resume_continue=False), path, "marlin",
                    on_pause=on_pause, on_warning=lambda w: events.append(w))
    assert stop is None, stop
    assert len(events) == 2 and events[1] == "asked at 3", events
    assert "Unknown command" in events[0] and "resume from here" in events[0]
    assert res.completed and res.warnings == []


def test_marlin_without_m0_declining_stops_before_the_next_line(tmp_path):
    lines = ["G28", "G1 X1 F600", "M0 Swap", "G1 X5 Y5"]
    path = write(tmp_path, lines, "p.gcode")
    emu = marlin(speed=2000.0, resume_continue=False)
    res, stop = run(emu, path, "marlin", on_pause=lambda p: False)
    assert stop is not None and "pause on line 3" in str(stop)
    assert "G1 X5 Y5" not in emu.log
    st = jr.read(path.with_name("p.gcode.journal"))
    assert st.complete == 2                       # --resume starts at the M0


@pytest.mark.parametrize("report,at_pause", [
    ("<Hold:0|WPos:10.015,5.000,0.000|FS:0,0>", True),      # within a step of the M0's point
    ("<Hold:0|WPos:10.050,5.000,0.000|FS:0,0>", False),     # held 0.05 mm short of it
    ("<Hold:0|WPos:10.000,3.500,0.000|FS:0,0>", False),     # 1.5 mm short along Y
    ("<Hold:0|WPos:0.3937,0.1969,0.000|FS:0,0>", True),     # $13=1: the same point in inches
    ("<Hold:0|WPos:0.3957,0.1969,0.000|FS:0,0>", False),    # 0.05 mm short, in inches
    ("<Hold:0|MPos:-90.000,-195.000,-20.000|WCO:-100.000,-200.000,-20.000|FS:0,0>", True),
    ("<Hold:0|MPos:-90.000,-195.000,-20.000|FS:0,0>", False),  # no WCO ever seen: offset 0
])
def test_grbl_a_hold_without_bf_is_the_pause_only_at_the_m0_s_own_point(report, at_pause):
    """Without Bf in reports, a Hold:0 is taken for the M0's pause only where the tool stands
    at the point the M0 was programmed at, to about a step (0.02 mm). A feed hold pressed on
    the last move, a little before it, is not the pause: taken for it, the operator would be
    asked for the tool change before the tool got there, and the answer's `~` would end the
    operator's own hold."""
    from stiacciato.send.grbl import GrblStreamer
    s = GrblStreamer(None, None)                  # only its status bookkeeping runs
    st = s._take_status(report)
    assert s._at_pause(st, (10.0, 5.0, None)) is at_pause
