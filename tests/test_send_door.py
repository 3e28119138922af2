"""GRBL's safety door against the emulator's (Door:0-3, parking), over the real pty path."""

from __future__ import annotations

import threading
import time

import pytest

from stiacciato.send import Cancel
from stiacciato.send import journal as jr

from test_send_support import Faults, cnc_lines, expected, grbl, run, run_or_give_up, write


def _reached(emu, pred, within_s: float = 30.0) -> bool:
    """Whether `pred(emu)` came to hold (checked under the device's lock) within `within_s`."""
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        with emu._lock:
            if pred(emu):
                return True
        time.sleep(0.002)
    return False


def _when(emu, pred, then) -> None:
    """In a thread: once `pred(emu)` holds, call `then()` (after 30 s regardless: a Ctrl-C
    that never came would hang the suite)."""
    threading.Thread(target=lambda: (_reached(emu, pred), then()), daemon=True).start()


def _clean_stop(emu, path, stop) -> None:
    """The Ctrl-C stopped it without a reset in motion: no ALARM:3, and the journal resumes
    it without --rehomed."""
    assert stop is not None and stop.cancelled, stop
    assert "ALARM:3" not in str(stop) and "--rehomed" not in str(stop)
    assert emu.state != "Alarm"
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire.endswith(b"\x18M5\n")                        # the reset, spindle off
    st = jr.read(path.with_name("job.nc.journal"))
    assert st.records[-1]["kind"] == "cancel"


def test_the_emulator_s_door_parks_waits_and_resumes_only_closed():
    """GRBL 1.1: opening the door in a cycle parks (Door:2), then waits parked (Door:1 ajar);
    `~` is ignored until it closes (Door:0), then restores (Door:3) and runs on; a feed hold
    is ignored in the door state. Status bytes straight to the emulator."""
    emu = grbl(speed=20.0, park_s=0.05)
    try:
        _door_opens_in_a_cut(emu)
        with emu._lock:
            assert emu._status().startswith("<Door:2|")
        _wait(emu, lambda e: e.door_phase == "parked")
        with emu._lock:
            assert emu._status().startswith("<Door:1|")
            emu.on_byte(0x7E)                                  # ~ at an open door: nothing
            emu.on_byte(0x21)                                  # ! in the door state: nothing
            assert emu._status().startswith("<Door:1|")
            emu.close_door()
            assert emu._status().startswith("<Door:0|")
            emu.on_byte(0x7E)
            assert emu._status().startswith("<Door:3|")
        _wait(emu, lambda e: e.state == "Run")
        assert "door-resumed" in emu.events
    finally:
        emu.stop()


def _door_opens_in_a_cut(emu) -> None:
    """A 50 mm cut starts, and the door opens in it (straight to the emulator)."""
    with emu._lock:
        for b in b"G1X50F600\n":
            emu.on_byte(b)
    _wait(emu, lambda e: e.state == "Run")
    with emu._lock:
        emu.open_door()


def _wait(emu, pred) -> None:
    assert _reached(emu, pred, 10.0), "the emulator never got there"


def test_a_stop_while_the_door_parks_waits_for_it_and_keeps_the_position(tmp_path):
    """Ctrl-C as the door opens: GRBL ignores the feed hold at a door and parks (Door:2, a
    motion: a reset in it throws ALARM:3). The stop waited `hold_wait` for a Hold:0 or Idle
    that never came, then reset in the parking move, and the position was lost. It now waits
    the parking out and resets at Door:1, parked."""
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=20.0, park_s=1.5, faults=Faults(door_after=100))
    cancel = Cancel()
    _when(emu, lambda e: e.door_phase == "parking", lambda: cancel.cancel("interrupted (test)"))
    _, stop = run(emu, path, "grbl", cancel=cancel, options={"hold_wait_s": 0.5})
    _clean_stop(emu, path, stop)
    assert emu.events.index("door-open") < emu.events.index("reset")
    assert emu.state == "Door" and emu.door_phase == "parked"   # still ajar after the reset


@pytest.mark.parametrize("park_s, options", [(0.3, {}), (1.5, {"hold_wait_s": 0.5})])
def test_a_stop_as_the_door_restores_holds_the_cycle_it_resumed(tmp_path, park_s, options):
    """Ctrl-C while the closed door restores from parking (Door:3, `~` pressed): the feed hold
    is ignored, and GRBL then runs on cutting. The stop waited for a hold that was never
    made and reset in the cut (ALARM:3). It now sends the hold again once a report says Run.
    A restore longer than `hold_wait` (1.5 s here) is waited out, as Door:2 is: a reset in it
    is ALARM:3 too."""
    lines = cnc_lines(400)
    path = write(tmp_path, lines)
    emu = grbl(speed=2.0, park_s=park_s, faults=Faults(door_after=20, door_close_s=0.1))
    cancel = Cancel()
    at_cancel: list[int] = []
    _when(emu, lambda e: e.door_phase == "parked" and not e.door_open,
          lambda: _press_then(emu, cancel, at_cancel))
    _, stop = run(emu, path, "grbl", cancel=cancel, options=options)
    _clean_stop(emu, path, stop)
    assert "door-resumed" in emu.events
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire.count(b"!") >= 2                              # held again once it ran on
    assert emu.events.index("door-resumed") < emu.events.index("reset")
    # it cut on only until the next report (0.1 s blocks); it ran its 15 planned blocks
    assert len(emu.executed) - at_cancel[0] < 8


def _press_then(emu, cancel, at_cancel: list[int]) -> None:
    """The machine's cycle start at the closed door, then Ctrl-C while it restores."""
    with emu._lock:
        emu.on_byte(0x7E)
        at_cancel.append(len(emu.executed))
    cancel.cancel("interrupted (test)")


def test_the_resume_key_at_a_closed_door_runs_through_the_door_states(tmp_path):
    """The `~` key at a real door: refused by GRBL while it is ajar (Door:1), it resumes the
    job once the door is closed (Door:0), through the restore (Door:3); every line runs once."""
    lines = cnc_lines(200)
    path = write(tmp_path, lines)
    emu = grbl(speed=20.0, park_s=0.05, faults=Faults(door_after=60))
    shown: list[str] = []
    presses: list[bytes] = []

    def keys() -> bytes:
        if presses:
            return presses.pop()
        return b""

    def operator() -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end and "Door:1" not in shown:
            time.sleep(0.002)
        presses.append(b"~")                                  # ajar: GRBL ignores it
        while time.monotonic() < end and "resume" not in emu.events:
            time.sleep(0.002)                                 # the key reached GRBL
        with emu._lock:
            assert emu.state == "Door" and emu.door_phase == "parked"
            emu.close_door()
        while time.monotonic() < end and "Door:0" not in shown:
            time.sleep(0.002)
        presses.append(b"~")

    threading.Thread(target=operator, daemon=True).start()
    res, stop = run_or_give_up(emu, path, "grbl", 40.0, controls=keys, journal=False,
                               on_progress=lambda p: shown.append(p.state))
    assert stop is None, stop
    assert res.completed and emu.executed == expected(lines, "grbl")
    assert emu.events.count("resume") == 2 and emu.events.count("door-resumed") == 1
    assert emu.events.index("door-close") < emu.events.index("door-resumed")
    wire = bytes(emu.received).replace(b"?", b"")
    assert wire.replace(b"~", b"") == b"$I\n" + b"".join(x.encode() + b"\n"
                                                        for x in expected(lines, "grbl"))


def test_the_emulator_s_reset_while_the_door_parks_is_alarm_3_and_parked_is_not():
    """The emulator's side of the sender's Door:2 wait: parking is motion, so a reset then
    throws ALARM:3 (alarm); parked (Door:1) the reset keeps the position, and GRBL's startup
    check puts the machine in the door state again, the door still ajar. The sender's tests
    only show no alarm came, which an emulator that never raised one would pass too."""
    for park_s, alarm in ((30.0, True), (0.05, False)):
        emu = grbl(speed=20.0, park_s=park_s)
        try:
            _door_opens_in_a_cut(emu)
            if not alarm:
                _wait(emu, lambda e: e.door_phase == "parked")
            with emu._lock:
                assert emu._status().startswith("<Door:2|" if alarm else "<Door:1|")
                emu.on_byte(0x18)
                assert emu.state == ("Alarm" if alarm else "Door"), park_s
        finally:
            emu.stop()
