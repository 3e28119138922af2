"""Jogging and zeroing a GRBL mill (`stiacciato jog`) against the GRBL emulator over a pty."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from stiacciato.cli import main
from stiacciato.errors import StiacciatoError
from stiacciato.send import jog
from stiacciato.send.link import open_link

from test_send_support import grbl, jog_machine


@pytest.fixture
def machine():
    yield from jog_machine(speed=20.0)


def _sent(link) -> bytes:
    return b"".join(e.data for e in link.trace if e.direction == "tx").replace(b"?", b"")


def test_a_jog_is_one_dollar_j_line_and_moves_only_the_axis_asked(machine):
    emu, link, j = machine
    j.jog(feed=300, Z=-1.25)
    w = j.wait_idle()
    assert _sent(link) == b"$J=G21G91Z-1.250F300\n"
    assert emu.jogs == ["$J=G21G91Z-1.250F300"]
    assert w.work == pytest.approx((0.0, 0.0, -1.25)) and emu.pos == pytest.approx([0, 0, -1.25])
    assert emu.distance == 90 and emu.feed == 0.0      # a jog leaves the parser's modes alone


def test_set_work_makes_here_read_the_value_and_later_moves_follow_it(machine):
    emu, link, j = machine
    j.jog(feed=1000, X=10.0)
    j.jog(feed=300, Z=-2.0)
    j.wait_idle()
    w = j.set_work(Z=-7.54)
    assert b"G21G10L20P0Z-7.540\n" in _sent(link)
    assert emu.offsets[54] == pytest.approx([0.0, 0.0, 5.54])   # machine -2 reads work -7.54
    assert w.work == pytest.approx((10.0, 0.0, -7.54)) and w.machine[2] == pytest.approx(-2.0)
    j.command("G0Z0")                                   # the stock top, in the new frame
    w = j.wait_idle()
    assert emu.pos[2] == pytest.approx(5.54) and w.work[2] == pytest.approx(0.0)
    j.jog(feed=1000, absolute=True, X=3.0, Y=4.0)       # an absolute jog is in work coordinates
    assert j.wait_idle().work[:2] == pytest.approx((3.0, 4.0))


def test_jog_cancel_stops_the_move_where_it_is():
    emu = grbl(speed=1.0)                               # real time: 100 mm at 1000 mm/min is 6 s
    with open_link(emu.port, 115200) as link:
        j = jog.Jogger(link)
        j.connect()
        j.jog(feed=1000, X=100.0)
        time.sleep(0.4)
        assert j.where().state == "Jog"
        j.cancel()
        w = j.wait_idle(timeout=2.0)
        assert 0.5 < w.work[0] < 20.0 and "jog-cancel" in emu.events
        j.jog(feed=1000, X=-w.work[0])                  # and the next jog is taken
        assert j.wait_idle(timeout=5.0).work[0] == pytest.approx(0.0, abs=1e-3)
    emu.stop()


def test_refusals_name_grbl_s_error(machine):
    emu, link, j = machine
    j.command("G1X50F60")                               # a feed move runs: not Idle, not Jog
    with pytest.raises(StiacciatoError, match=r"refused '\$J=G21G91X1.000F1000': error:8 "):
        j.jog(feed=1000, X=1.0)
    j.wait_idle()
    with pytest.raises(StiacciatoError, match="error:16"):
        j.command("$J=G91X1")                           # a jog needs a feed
    j.command("$J=G91X40F600")                          # while it jogs, G-code is locked out
    with pytest.raises(StiacciatoError, match="error:9"):
        j.command("G0X0")


def test_an_alarmed_machine_is_refused_before_any_jog():
    emu = grbl()
    emu.state = "Alarm"
    emu.reset_on_open = False
    with open_link(emu.port, 115200) as link:
        link.write(b"\x18")
        with pytest.raises(StiacciatoError, match=r"alarm \(locked\).*--home.*--unlock"):
            jog.Jogger(link, boot_wait_s=1.0).connect()
    emu.stop()


def test_console_keys_touch_a_tool_off_with_z_down_capped(machine):
    emu, link, j = machine
    shown: list[str] = []
    keys = ["]", "pgdn", None, "pgdn", None, "[", "[", "-", None, "g", None, "z", "q"]

    def slow():
        for k in keys:
            yield k
            time.sleep(0.15)
    done = jog.console(j, slow(), shown.append, z_value=-7.54, at=(5.0, 6.0))
    # step 10 mm, but Z goes down at most 1 mm a key; then 0.1 mm
    assert emu.jogs[:3] == ["$J=G21G91Z-1.000F300", "$J=G21G91Z-1.000F300",
                            "$J=G21G91Z-0.100F300"]
    assert emu.jogs[3] == "$J=G21G90X5.000Y6.000F1000"
    assert done is not None and done.work == pytest.approx((5.0, 6.0, -7.54))
    assert emu.pos == pytest.approx([5.0, 6.0, -2.1])
    assert any("set Z-7.54 here" in s for s in shown) and "step (10 mm)" in shown[1]


def test_console_reports_the_z_point_in_the_frame_left_after_x_and_y_are_zeroed(machine):
    emu, link, j = machine
    keys = ["right", None, "z", "right", None, "x", "up", None, "y", "q"]

    def slow():
        for k in keys:
            yield k
            time.sleep(0.15)
    done = jog.console(j, slow(), [].append, z_value=-7.54)
    # Z set at machine X1, then X zeroed at machine X2 and Y at machine Y1: the set point
    # now reads X-1 Y-1, not the X1 Y0 it read when Z was set
    assert emu.pos == pytest.approx([2.0, 1.0, 0.0])
    assert done is not None and done.work == pytest.approx((-1.0, -1.0, -7.54))
    assert done.machine == pytest.approx((1.0, 0.0, 0.0))


def test_jog_cli_moves_and_sets_without_a_keyboard():
    r = CliRunner().invoke(main, ["jog", "--port", "sim://grbl?speed=50", "--move", "z=5",
                                  "--move", "X=-3.5", "--set", "Z=-7.54", "--set", "X0"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == "Idle at X0.000 Y0.000 Z-7.540 (work mm); set Z-7.54 X0 here"


@pytest.mark.parametrize("args, message", [
    (["--port", "sim://grbl"], "jog reads keys from a terminal: run it on one, or give --move"),
    (["--port", "sim://grbl", "--move", "Q=1"], "--move 'Q=1': give an axis and millimetres"),
    (["--port", "sim://grbl", "--at", "here"], "--at 'here': give X,Y in mm"),
    (["--port", "sim://grbl", "--set", "Z=1", "--set", "z2"], "--set Z is given twice"),
    # the keys' values without the keys: the zero would be set where the tool stands, not there
    (["--port", "sim://grbl", "--at", "14.7,200", "--z", "0", "--set", "Z0"],
     "--at is where the keyboard's g key goes; without the keyboard go there with --move"),
    (["--port", "sim://grbl", "--z", "-7.54", "--move", "Z=-1"],
     "--z is what the keyboard's z key (or --probe) sets; without them give --set Z=-7.54"),
    (["--port", "sim://grbl", "--z", "-7.54", "--set", "Z=-7.54"],
     "--set Z=... sets Z here already: drop --z"),
    (["--port", "sim://marlin", "--set", "Z0"], "sim://marlin is not a GRBL emulator"),
    (["--port", "sim://grbl", "--profile", "marlin-printer", "--set", "Z0"],
     "profile marlin-printer speaks marlin: jog drives GRBL mills"),
])
def test_jog_cli_refusals_are_one_line(args, message):
    r = CliRunner().invoke(main, ["jog", *args])
    assert r.exit_code == 2
    assert r.output.count("\n") == 1 and message in r.output and "Traceback" not in r.output


def test_jog_on_a_terminal_reads_arrow_and_page_keys(tmp_path):
    """The real path: a pty as the terminal, escape sequences as a keyboard sends them."""
    master, slave = os.openpty()
    env = {**os.environ, "PYTHONPATH": str(Path(jog.__file__).resolve().parents[2])}
    proc = subprocess.Popen([sys.executable, "-m", "stiacciato.cli", "jog", "--port",
                             "sim://grbl?speed=50", "--z", "-7.54"],
                            stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    out = b""

    def pump(seconds: float, until: bytes | None = None) -> None:
        """Read what the jog prints for `seconds`, or until `until` appears in new output."""
        nonlocal out
        start, end = len(out), time.monotonic() + seconds
        while time.monotonic() < end and not (until and until in out[start:]):
            import select
            if select.select([master], [], [], 0.05)[0]:
                try:
                    out += os.read(master, 4096)
                except OSError:
                    return
    # Each key waits for the jog to be ready for it, not for a set time: on a loaded machine
    # the start (which flushes keys typed before it) and each jog can take seconds, and a key
    # during a running jog is ignored.
    pump(120.0, until=b"q: quit")                         # the help line: keys are read now
    at_x1 = b"Idle  X    1.000 Y    0.000"                # the status line, jog over
    for key, done in ((b"\x1b[C", at_x1), (b"\x1b[6~", at_x1 + b" Z   -1.000"),
                      (b"z", b"set Z-7.54 here"), (b"q", None)):   # right, PgDn, set Z, quit
        os.write(master, key)
        pump(60.0 if done else 0.3, until=done)
    assert proc.wait(timeout=10) == 0, out.decode(errors="replace")
    pump(0.3)
    os.close(master)
    text = out.decode(errors="replace")
    assert "Z-7.54 set at X1.000 Y0.000 (work mm)" in text, text


def test_home_leaves_an_alarm_at_machine_zero_and_unlock_without_moving():
    emu = grbl(speed=50.0)
    emu.settings[22] = 1.0                               # homing enabled, switches fitted
    emu.pos = [-120.0, -80.0, -3.0]
    emu.state = "Alarm"
    emu.reset_on_open = False
    with open_link(emu.port, 115200) as link:
        link.write(b"\x18")
        j = jog.Jogger(link, boot_wait_s=1.0)
        assert j.connect(alarm_ok=True).state.startswith("Alarm")
        w = j.home()
        assert w.state == "Idle" and w.machine == pytest.approx((0.0, 0.0, 0.0))
        emu.state = "Alarm"
        assert j.unlock().state == "Idle" and "homed" in emu.events
    emu.stop()


def test_jog_cli_home_names_grbl_s_refusal_when_homing_is_off():
    r = CliRunner().invoke(main, ["jog", "--port", "sim://grbl?speed=50", "--home"])
    assert r.exit_code == 2
    assert r.stderr.strip() == ("stiacciato: error: GRBL refused to home ($H): error:5 (Homing "
                                "cycle failure. Homing is not enabled via settings.)")
    r = CliRunner().invoke(main, ["jog", "--port", "sim://grbl?speed=50", "--unlock"])
    assert r.exit_code == 0 and r.output.startswith("Idle at X0.000 Y0.000 Z0.000")


def test_ctrl_c_during_a_scripted_move_cancels_the_jog(monkeypatch):
    """GRBL has planned the whole jog: leaving without 0x85 would let it run to the end."""
    cancelled = []
    monkeypatch.setattr(jog.Jogger, "wait_idle", lambda self, timeout=120.0: (_ for _ in ()).throw(
        KeyboardInterrupt()))
    real_cancel = jog.Jogger.cancel
    monkeypatch.setattr(jog.Jogger, "cancel", lambda self: (cancelled.append(1), real_cancel(self)))
    r = CliRunner().invoke(main, ["jog", "--port", "sim://grbl?speed=50", "--move", "Z=-30"])
    assert r.exit_code == 130 and cancelled == [1]


def test_a_restart_on_open_that_moved_the_zero_refuses_the_send(tmp_path):
    """Zeroed over one connection, the next one's DTR restart counts the machine position from
    0 where the tool stands, while the offset stays: the zero moved by where the tool was."""
    from stiacciato.send import send_file

    from test_send_support import cnc_lines, write

    emu = grbl(speed=400.0)
    with open_link(emu.port, 115200) as link:                  # connection 1: jog and zero
        j = jog.Jogger(link)
        j.connect()
        j.jog(feed=1000, X=12.0, Y=8.0)
        j.wait_idle()
        j.set_work(X=0.0, Y=0.0, Z=0.0)
    path = write(tmp_path, cnc_lines(40))
    with pytest.raises(StiacciatoError, match=r"GRBL restarted when the port opened and does "
                       r"not home.*WCO X12 Y8 Z0\) points elsewhere: cutting would be offset; "
                       r"keep the board from resetting on open \(`stty -F PORT -hupcl`"):
        send_file(path, emu.port, "grbl", journal=False)
    assert emu.log == ["G21G10L20P0X0.000Y0.000Z0.000"]        # nothing of the file ran
    # the jog console says so too, at once: X, Y and Z must be set again
    r = CliRunner().invoke(main, ["jog", "--port", emu.port, "--move", "Z=1"])
    assert r.exit_code == 0, r.output
    assert "warning: GRBL restarted when the port opened" in r.output
    assert "zero X, Y and Z again here" in r.output
    emu.stop()


def test_no_restart_or_no_offset_or_homing_leave_the_send_alone(tmp_path):
    from stiacciato.send import send_file

    from test_send_support import cnc_lines, write

    path = write(tmp_path, cnc_lines(40))
    quiet = grbl(speed=400.0, reset_on_open=False)             # DTR kept: only our soft reset
    quiet.offsets[54] = [12.0, 8.0, 0.0]
    assert send_file(path, quiet.port, "grbl", journal=False).completed
    quiet.stop()
    fresh = grbl(speed=400.0)                                   # restarted, zero at power-up
    assert send_file(path, fresh.port, "grbl", journal=False).completed
    fresh.stop()
    homing = grbl(speed=400.0)                                  # restarted into a homing alarm
    homing.settings[22] = 1.0
    homing.offsets[54] = [12.0, 8.0, 0.0]
    with pytest.raises(StiacciatoError, match="GRBL is in alarm"):
        send_file(path, homing.port, "grbl", journal=False)
    homing.stop()


def test_a_soft_reset_during_a_jog_loses_the_position_as_in_grbl():
    # mc_reset() raises ALARM:3 in any motion state, a jog's included: a console that connects
    # to a machine still jogging (its soft reset) finds it in alarm, and says so.
    emu = grbl(speed=1.0, reset_on_open=False)
    with open_link(emu.port, 115200) as link:
        link.write(b"\x18")
        j = jog.Jogger(link, boot_wait_s=1.0)
        j.connect()
        j.jog(feed=600.0, X=50.0)                       # five seconds of jog
        assert j.where().state == "Jog"
        with pytest.raises(StiacciatoError, match="alarm 3"):
            jog.Jogger(link, boot_wait_s=1.0).connect()
    assert emu.state == "Alarm" and 0.0 < emu.pos[0] < 50.0
    emu.stop()


def test_which_machine_jog_may_open_is_decided_in_the_library(tmp_path):
    """A script driving `Jogger` gets the refusals the command line gives, and the same link
    settings: the profile's [serial] unless given, else GRBL's 115200 with DTR."""
    with pytest.raises(StiacciatoError, match="^profile marlin-printer speaks marlin: jog drives "
                                              "GRBL mills$"):
        jog.link_settings("sim://grbl", "marlin-printer")
    # a printer profile without a [serial] table is still a printer, and polyjet no machine
    with pytest.raises(StiacciatoError, match="^profile prusa-mk4 speaks marlin: jog drives "
                                              "GRBL mills$"):
        jog.link_settings("sim://grbl", "prusa-mk4")
    with pytest.raises(StiacciatoError, match="^profile polyjet is export only: jog drives "
                                              "GRBL mills$"):
        jog.link_settings("/dev/ttyUSB0", "polyjet")
    with pytest.raises(StiacciatoError, match="^sim://marlin is not a GRBL emulator"):
        jog.link_settings("sim://marlin?speed=50")
    assert jog.link_settings("sim://grbl") == (115200, True)
    assert jog.link_settings("/dev/ttyUSB0", "grbl-router", dtr=False) == (115200, False)
    slow = tmp_path / "slow.toml"
    slow.write_text((Path(jog.__file__).parents[1] / "profiles.d" / "grbl-router.toml")
                    .read_text().replace("baud = 115200", "baud = 57600")
                    .replace("dtr = true", "dtr = false"))
    assert jog.link_settings("/dev/ttyUSB0", str(slow)) == (57600, False)
    assert jog.link_settings("/dev/ttyUSB0", str(slow), baud=9600, dtr=True) == (9600, True)
