"""Feed, rapid and spindle overrides while a GRBL job runs: keys -> realtime bytes -> GRBL."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time

import pytest

from stiacciato.cli.send import OverrideKeys
from stiacciato.send import Progress
from stiacciato.send.emulate import GrblEmulator
from stiacciato.send.grbl_messages import OVERRIDES, parse_status

from test_send_support import (TOOL_CHANGE_MSG, cnc_lines, expected, grbl, marlin, printer_lines,
                               run, run_or_give_up, tool_change_lines, write)


def once(data: bytes):
    """A controls hook that asks for `data` at its first poll, then nothing."""
    asked = []

    def controls() -> bytes:
        asked.append(1)
        return data if len(asked) == 1 else b""
    return controls, asked


def _moves(g: str, n: int = 300) -> list[str]:
    return ["G21", "G90", "G1 F600"] + [f"{g} X{(k * 7) % 50}.5 Y{(k * 11) % 30}" for k in range(n)]


@pytest.mark.parametrize("g, data, ratio", [("G1", b"\x91" * 10, 0.5),     # feed 200 %
                                             ("G1", b"\x92" * 5, 2.0),      # feed 50 %
                                             ("G0", b"\x97", 4.0)])         # rapids 25 %
def test_an_override_scales_the_moves_and_leaves_the_count_alone(tmp_path, g, data, ratio):
    path = write(tmp_path, _moves(g))
    base = grbl(speed=400.0)
    assert run(base, path, "grbl")[1] is None
    controls, asked = once(data)
    fast = grbl(speed=400.0)
    shown: list[Progress] = []
    res, stop = run(fast, path, "grbl", controls=controls, on_progress=shown.append)
    assert stop is None and res.completed and len(asked) > 1
    # the bytes go out before the first line: every move runs at the override (emulator clock)
    assert fast.motion_s == pytest.approx(base.motion_s * ratio, rel=1e-9)
    assert fast.executed == base.executed
    # realtime bytes are outside the count: the ring never held more than its 128 bytes
    assert fast.max_unacked <= 128 and fast.overruns == 0
    assert any(p.overrides == fast.ov != (100, 100, 100) for p in shown)


def test_only_override_bytes_are_passed_on(tmp_path):
    path = write(tmp_path, cnc_lines(50))
    controls, _ = once(b"\x18!~\x85\x92")                       # reset, hold, resume, jog cancel
    emu = grbl(speed=400.0)
    res, stop = run(emu, path, "grbl", controls=controls)
    assert stop is None and res.completed
    assert emu.ov == (90, 100, 100) and "reset" not in emu.events and "hold" not in emu.events


def test_the_overrides_follow_grbl_s_limits():
    emu = GrblEmulator()
    for b in b"\x92" * 12 + b"\x9a" * 15 + b"\x97":
        emu._override(b)
    assert emu.ov == (10, 25, 200)
    for b in b"\x90\x93\x93\x95\x99\x9d":
        emu._override(b)
    assert emu.ov == (102, 100, 99)
    assert set(range(0x90, 0x9E)) - {0x98} == set(OVERRIDES)


def test_ov_is_read_from_the_status_report():
    st = parse_status("<Run|MPos:1.000,2.000,0.000|FS:500,0|Ov:120,50,90>")
    assert st is not None and st.overrides == (120, 50, 90)


def test_marlin_is_never_asked(tmp_path):
    def controls() -> bytes:
        raise AssertionError("Marlin has no realtime overrides")
    res, stop = run(marlin(), write(tmp_path, printer_lines(40), "p.gcode"), "marlin",
                    controls=controls)
    assert stop is None and res.completed


def test_keys_become_override_bytes_on_a_terminal():
    master, slave = os.openpty()
    try:
        with OverrideKeys(slave) as keys:
            assert keys() == b""
            os.write(master, b"++-=][\\rrrrx")
            time.sleep(0.05)
            assert keys() == b"\x91\x91\x92\x90\x9a\x9b\x99\x96\x97\x95\x96"
        assert OverrideKeys(None)() == b""                      # no terminal: no keys
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("keys", ["\x1b[A", "\x1b[B", "\x1b[C", "\x1b[D", "\x1b[5~", "\x1b[6~",
                                  "\x1b[H", "\x1b[3~", "\x1b[1;5C", "\x1bOP", "\x1b[[A"])
def test_arrows_and_other_escape_keys_are_no_override(keys):
    # ESC [ A is the up arrow, not the spindle's '[': an arrow pressed out of habit from `jog`
    # (where arrows move X/Y) took the spindle down 10 % a press while the tool cut
    assert OverrideKeys().translate(keys) == b""
    assert OverrideKeys().translate(f"+{keys}+") == b"\x91\x91"
    assert OverrideKeys().translate(keys[:2]) == b""           # cut short at the read's end


def test_an_escape_sequence_cut_by_the_read_is_still_no_key():
    master, slave = os.openpty()
    try:
        with OverrideKeys(slave) as keys:
            os.write(master, b"\x1b")
            time.sleep(0.05)

            def rest():
                time.sleep(0.01)
                os.write(master, b"[A")
            t = threading.Thread(target=rest)
            t.start()
            got = keys()
            t.join()
            time.sleep(0.05)
            assert got + keys() == b""
    finally:
        os.close(master)
        os.close(slave)


@contextlib.contextmanager
def _clocked_keys(monkeypatch):
    """OverrideKeys on a pty with the clock it reads for ESCAPE_CARRY_S set by the test: yields
    `press(bytes) -> the bytes the keys became` and the clock (a one-item list)."""
    import types
    from stiacciato.cli import send as send_cli
    clock = [100.0]
    monkeypatch.setattr(send_cli, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    master, slave = os.openpty()
    try:
        with OverrideKeys(slave) as keys:
            def press(data: bytes) -> bytes:
                os.write(master, data)
                # a pty hands the bytes on through the kernel's flush work: wait until they
                # are there (a loaded machine can take a while), then read as the job does
                assert select.select([slave], [], [], 10)[0], data
                return keys()
            yield press, clock
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("rest,after", [(b"5~", b""), (b"A+", b"\x91")])
def test_an_escape_sequence_cut_past_the_read_s_wait_is_finished_by_the_next_read(
        monkeypatch, rest, after):
    # over a slow link the sequence's end (PgUp's `5~`) can come after the read's 30 ms: read
    # alone, its `~` was GRBL's cycle start and resumed a feed hold the operator had pressed
    with _clocked_keys(monkeypatch) as (press, clock):
        assert press(b"\x1b[") == b""
        clock[0] += 0.2                                         # well past the read's wait
        assert press(rest) == after
        assert press(b"~") == b"~"                              # a ~ of its own resumes


_BACKGROUND = r"""
import fcntl, os, signal, sys, termios
from stiacciato.cli.send import OverrideKeys
master, slave = os.openpty()
fcntl.ioctl(slave, termios.TIOCSCTTY, 0)      # our terminal; this session's group in front
pid = os.fork()
if pid == 0:
    os.setpgid(0, 0)                            # `send ... &`: a group in the background
    with OverrideKeys(slave) as keys:
        keys()
    os._exit(0)
_, status = os.waitpid(pid, os.WUNTRACED)
if os.WIFSTOPPED(status):
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    print("stopped by", signal.Signals(os.WSTOPSIG(status)).name)
else:
    print("exit", os.waitstatus_to_exitcode(status))
"""


def test_a_send_in_the_background_is_not_stopped_by_its_keys():
    # `stiacciato send FILE --port ... &` on a terminal: cbreak's tcsetattr from a background
    # group is SIGTTOU, and the process stopped before the job started
    import subprocess
    import sys
    from pathlib import Path
    src = str(Path(__file__).resolve().parents[1] / "src")
    out = subprocess.run([sys.executable, "-c", _BACKGROUND], capture_output=True, text=True,
                         timeout=30, start_new_session=True,
                         env={**os.environ, "PYTHONPATH": src})
    assert out.stdout.strip() == "exit 0", out.stdout + out.stderr


def test_a_marlin_send_on_a_terminal_offers_no_keys(tmp_path):
    """Marlin is never sent override bytes: no keys hint, and the terminal stays as it was."""
    import subprocess
    import sys
    import termios

    path = write(tmp_path, printer_lines(20), "p.gcode")
    master, slave = os.openpty()
    try:
        before = termios.tcgetattr(slave)
        proc = subprocess.run([sys.executable, "-m", "stiacciato.cli", "send", str(path),
                               "--port", "sim://marlin?speed=2000", "--no-journal"],
                              stdin=slave, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert "keys (GRBL)" not in proc.stderr
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_the_resume_key_is_the_cycle_start_and_arrows_are_not():
    # `~` is GRBL's cycle start (bCNC's and UGS's resume); PgUp (ESC [ 5 ~) ends in one
    assert OverrideKeys().translate("~") == b"~"
    assert OverrideKeys().translate("\x1b[5~\x1b[6~\x1b[3~") == b""


@pytest.mark.parametrize("report_buffer", [True, False])
def test_a_feed_hold_is_resumed_from_the_terminal_s_key(tmp_path, report_buffer):
    """The machine's feed hold in mid-job (no M0 anywhere): only its own cycle-start button
    resumed it, the `~` key was filtered out with the other non-override bytes. The key now
    reaches GRBL once, the job completes, and nothing else changes on the wire. Without Bf
    (no pause to tell it from) alike; at the emulator's safety door, test_send_door."""
    held = "Hold:0"
    lines = _moves("G1", 60)
    path = write(tmp_path, lines)
    emu = grbl(speed=20.0, report_buffer=report_buffer)
    shown: list[str] = []
    master, slave = os.openpty()
    events: dict[str, int] = {}

    def machine() -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end and len(emu.executed) < 20:
            time.sleep(0.005)
        with emu._lock:
            emu.on_byte(0x21)                                  # feed hold on the machine
            events["held_after"] = len(emu.executed)
        while time.monotonic() < end and held not in shown:
            time.sleep(0.005)                                  # the display shows the hold
        events["executed_in_hold"] = len(emu.executed)
        os.write(master, b"~")                                 # the operator's key

    threading.Thread(target=machine, daemon=True).start()
    try:
        with OverrideKeys(slave) as keys:
            res, stop = run_or_give_up(emu, path, "grbl", 40.0, controls=keys, journal=False,
                                       on_progress=lambda p: shown.append(p.state))
    finally:
        os.close(master)
        os.close(slave)
    assert stop is None, stop
    assert res.completed and emu.executed == expected(lines, "grbl")
    assert held in shown and events["executed_in_hold"] == events["held_after"]  # stood still
    assert emu.events.index("hold") < emu.events.index("resume")
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire.count(b"~") == 1
    assert wire.replace(b"~", b"") == b"$I\n" + b"".join(x.encode() + b"\n"
                                                        for x in expected(lines, "grbl"))


@pytest.mark.parametrize("report_buffer", [True, False])
def test_the_resume_key_never_resumes_the_program_pause(tmp_path, report_buffer):
    """At the file's M0 (a tool change) the key is held back while the machine may stand at the
    pause: only the prompt resumes it, once; a key hammered all job long adds no `~`."""
    lines = tool_change_lines(30, 20)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0, report_buffer=report_buffer)
    asked: list[bytes] = []

    def op(pause) -> bool:
        asked.append(bytes(emu.received).replace(b"?", b""))
        return True

    res, stop = run(emu, path, "grbl", controls=lambda: b"~", on_pause=op, journal=False)
    assert stop is None, stop
    assert len(asked) == 1 and b"~" not in asked[0]           # none went before the prompt
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire == asked[0] + b"~" + wire[len(asked[0]) + 1:].replace(b"~", b"")  # the prompt's
    assert f"pause at line {lines.index('M0') + 1}: {TOOL_CHANGE_MSG}" in res.messages
    assert not [w for w in res.warnings if w.startswith("~ not sent")]   # the pause's own ~
    assert emu.log == expected(lines, "grbl")                            # went: nothing held


def test_the_resume_key_is_refused_where_the_hold_may_be_the_pause(tmp_path):
    """Without Bf and after moves in machine coordinates (G53) the sender cannot tell the M0's
    hold from a feed hold, so it asks nobody and waits for the machine's cycle start; the key
    is refused there, once, saying why, and the machine's own button goes on."""
    lines = tool_change_lines(30, 20)
    at = lines.index("M5")
    lines[at + 1:at + 3] = ["G53 G0 Z-1", "G53 G0 X0 Y0"]     # the change's park, in machine XYZ
    path = write(tmp_path, lines)
    m0 = lines.index("M0") + 1
    emu = grbl(speed=50.0, report_buffer=False)
    said: list[str] = []

    def warned(text: str) -> None:
        said.append(text)
        if text.startswith("~ not sent"):
            def button() -> None:
                time.sleep(0.3)                                # more polls, more keys
                with emu._lock:
                    emu.on_byte(0x7E)                          # the machine's cycle start
            threading.Thread(target=button, daemon=True).start()

    res, stop = run_or_give_up(emu, path, "grbl", 40.0, controls=lambda: b"~",
                               on_pause=lambda p: True, on_warning=warned, journal=False)
    assert stop is None, stop
    assert said == [f"~ not sent: GRBL may be held at the program pause on line {m0}, which "
                    "the prompt resumes (or the machine's cycle start)"]
    assert b"~" not in bytes(emu.received)                     # the key never went
    assert emu.log == expected(lines, "grbl")


def test_a_resume_key_pressed_while_it_cuts_never_ends_a_later_feed_hold(tmp_path):
    """With status polling off (poll_hz=0) a `~` pressed while the machine ran waited for the
    next report made since an ok, which came only once an ok was overdue: in the feed hold the
    operator pressed on the machine a while later, and the stale key resumed it. The key is
    judged on a report asked for as it is pressed; the hold stands until the machine's button."""
    lines = _moves("G1", 120)
    path = write(tmp_path, lines)
    emu = grbl(speed=50.0)
    events: dict[str, int] = {}

    def controls() -> bytes:
        if "key" not in events and len(emu.executed) >= 5:
            events["key"] = len(emu.executed)
            return b"~"                                        # pressed while it cuts
        return b""

    def machine() -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end and len(emu.executed) < 60:
            time.sleep(0.005)                                  # seconds after the key
        with emu._lock:
            emu.on_byte(0x21)                                  # the machine's feed hold
            events["held_after"] = len(emu.executed)
        time.sleep(1.5)                                        # overdue oks: polls, reports
        events["executed_in_hold"] = len(emu.executed)
        with emu._lock:
            emu.on_byte(0x7E)                                  # the machine's cycle start

    threading.Thread(target=machine, daemon=True).start()
    res, stop = run_or_give_up(emu, path, "grbl", 40.0, controls=controls, journal=False,
                               options={"poll_hz": 0, "stall_s": 0.3})
    assert stop is None, stop
    assert res.completed and emu.executed == expected(lines, "grbl")
    assert events["key"] < events["held_after"] == events["executed_in_hold"]
    assert b"~" not in bytes(emu.received)                     # the stale key never went


def test_an_escape_sequence_cut_over_three_reads_is_still_no_key(monkeypatch):
    # ESC, `[`, `5~` each read alone (a slow link): the carried start grows read by read; kept
    # from the new bytes alone it was dropped at the second read and PgUp's `~` resumed a hold
    with _clocked_keys(monkeypatch) as (press, clock):
        for part in (b"\x1b", b"[", b"5~"):
            assert press(part) == b"", part
            clock[0] += 0.2
        assert press(b"~") == b"~"


@pytest.mark.parametrize("later, after", [(1.0, b""), (1.001, b"~")])
def test_an_escape_start_is_carried_for_a_second_and_no_longer(monkeypatch, later, after):
    # up to ESCAPE_CARRY_S (1 s: an ssh link's worst stall, far shorter than a person's two
    # keys) the next read finishes the cut sequence, its `~` no key; after it the start is
    # dropped and a `~` of its own is the cycle start
    with _clocked_keys(monkeypatch) as (press, clock):
        assert press(b"\x1b[5") == b""
        clock[0] += later
        assert press(b"~") == after


@pytest.mark.parametrize("key, sent", [(b"+", b"\x91"), (b"~", b"~"), (b"[A", b"")])
def test_the_esc_key_pressed_alone_does_not_swallow_the_next_key(monkeypatch, key, sent):
    # Esc read alone, then `+` half a second later: carried, the ESC made it `ESC +` (Alt-+,
    # no key) and the override was lost. Only a `[` or `O` (a terminal key's sequence, cut
    # after its ESC) continues a carried lone ESC.
    with _clocked_keys(monkeypatch) as (press, clock):
        assert press(b"\x1b") == b""
        clock[0] += 0.5
        assert press(key) == sent
