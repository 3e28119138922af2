"""`stiacciato jog --port PORT`: jog a GRBL mill and set its zero, for the tool change."""

from __future__ import annotations

import math
import os
import re
import select
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import click

from ..errors import StiacciatoError
from ..send import jog
from ..send.jog import ESCAPES, MAX_Z_MM, Jogger, console
from ..send.grbl_messages import KEEP_ZERO, moved_zero
from ..send.link import open_link

_PAIR = re.compile(r"^\s*([XYZxyz])\s*=?\s*([-+]?(\d+\.?\d*|\.\d+))\s*$")


def _axis_values(values: tuple[str, ...], option: str) -> list[tuple[str, float]]:
    out = []
    for v in values:
        m = _PAIR.match(v)
        if not m:
            raise StiacciatoError(f"{option} {v!r}: give an axis and millimetres, like Z=-1.5")
        out.append((m.group(1).upper(), float(m.group(2))))
    return out


def _at(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    m = re.fullmatch(r"\s*X?\s*([-+]?[\d.]+)\s*[, ]\s*Y?\s*([-+]?[\d.]+)\s*", text)
    try:
        return (float(m.group(1)), float(m.group(2))) if m else None  # type: ignore[return-value]
    except ValueError:
        return None


def _z_height(ctx: click.Context, param: click.Parameter, value: float) -> float:
    """--z becomes the work offset GRBL keeps (G10 L20): nan went out as 'Znan', 1e9 was set."""
    if not (math.isfinite(value) and abs(value) <= MAX_Z_MM):
        raise click.BadParameter(f"give the touch-off height in mm, within ±{MAX_Z_MM:g}, "
                                 f"not {value:g}")
    return value


@contextmanager
def _keys() -> Iterator[Iterator[str | None]]:
    """Keys from the terminal, one at a time and unechoed (cbreak: Ctrl-C still interrupts)."""
    import termios
    import tty
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)

    def read() -> Iterator[str | None]:
        while True:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if not ready:
                yield None
                continue
            data = os.read(fd, 1)
            if not data:
                return
            if data == b"\x1b":                 # an escape sequence comes in one burst
                while select.select([fd], [], [], 0.03)[0]:
                    data += os.read(fd, 1)
                    if data[-1:].isalpha() or data[-1:] == b"~":
                        break
                yield ESCAPES.get(data.decode("ascii", "replace"), "esc")
            else:
                yield data.decode("ascii", "replace")
    try:
        termios.tcflush(fd, termios.TCIFLUSH)
        yield read()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


@click.command("jog")
@click.option("--port", required=True, help="/dev/ttyUSB0, socket://host:port, or sim://grbl")
@click.option("--baud", type=int, help="baud rate (default: the profile's, else 115200)")
@click.option("--profile", help="machine profile supplying baud and DTR")
@click.option("--no-dtr", is_flag=True, help="don't assert DTR on open (avoids resetting the board)")
@click.option("--z", "z_value", type=float, default=0.0, show_default=True, callback=_z_height,
              help="the Z the `z` key sets where the tool touches (the touch-off height "
                   "`stiacciato gcode` names after roughing)")
@click.option("--at", "at_text", help="X,Y the `g` key goes to (the touch-off point), at the "
              "tool's present height")
@click.option("--home", is_flag=True, help="run GRBL's homing cycle ($H) first: after an alarm "
              "that lost the position, and to find machine zero")
@click.option("--unlock", is_flag=True, help="leave an alarm without homing ($X), for a "
              "machine without switches (its position may be wrong: zero again)")
@click.option("--move", multiple=True, help="without the keyboard: jog by AXIS=MM (repeatable, "
              "in order), e.g. --move Z=5")
@click.option("--set", "sets", multiple=True, help="without the keyboard: make the present "
              "position read AXIS=VALUE, e.g. --set Z=-7.54 (after the moves)")
@click.option("--probe", "plate_mm", type=float, help="touch off on a touch plate this many mm "
              "thick lying on the --z surface: G38.2 down, twice (after the moves; on the "
              "keyboard, the p key)")
@click.option("--probe-depth", type=float, default=jog.PROBE_DEPTH_MM, show_default=True,
              help="the furthest the probe goes down looking for the plate (mm)")
@click.option("--probe-feed", type=float, default=jog.PROBE_FEED_MM_MIN, show_default=True,
              help="the seeking pass's feed (mm/min); the measuring pass is a quarter of it")
def command(port: str, baud: int | None, profile: str | None, no_dtr: bool, z_value: float,
            at_text: str | None, home: bool, unlock: bool, move: tuple[str, ...],
            sets: tuple[str, ...], plate_mm: float | None, probe_depth: float,
            probe_feed: float) -> None:
    """Jog a GRBL mill from the keyboard and set its zero there: the touch-off of a new tool
    between the roughing and the finishing file (GRBL jogs only while idle, not at an M0)."""
    moves, zeros = _axis_values(move, "--move"), _axis_values(sets, "--set")
    twice = next((a for i, (a, _) in enumerate(zeros) if a in {b for b, _ in zeros[:i]}), None)
    if twice:
        raise StiacciatoError(f"--set {twice} is given twice: which value should it read?")
    if plate_mm is not None and any(a == "Z" for a, _ in zeros):
        raise StiacciatoError("--probe sets Z itself: give --probe or --set Z=..., not both")
    probe = None if plate_mm is None else \
        jog.Probe(plate_mm, z_value, probe_depth, probe_feed).check()
    at = _at(at_text)
    if at_text is not None and at is None:
        raise StiacciatoError(f"--at {at_text!r}: give X,Y in mm, like 90.1,62")
    baud, dtr = jog.link_settings(port, profile, baud, False if no_dtr else None)
    if home and unlock:
        raise StiacciatoError("--home or --unlock: homing leaves the alarm by itself")
    # on a terminal, --probe waits for the p key: the tool must be over the plate first
    scripted = bool(moves or zeros) or (plate_mm is not None and not sys.stdin.isatty())
    if not (scripted or home or unlock) and not sys.stdin.isatty():
        raise StiacciatoError("jog reads keys from a terminal: run it on one, or give --move and "
                              "--set")
    if scripted or not sys.stdin.isatty():
        # --at and --z are the g and z keys' values: a script that gave them and no keys would
        # set its zero wherever the tool happens to stand, not at the touch-off point
        given_z = click.get_current_context().get_parameter_source("z_value") \
            is not click.core.ParameterSource.DEFAULT
        if at is not None:
            raise StiacciatoError("--at is where the keyboard's g key goes; without the keyboard "
                                  "go there with --move X=… --move Y=… (work mm from here)")
        if given_z and plate_mm is None and any(a == "Z" for a, _ in zeros):
            raise StiacciatoError("--z is what the keyboard's z key (or --probe) sets, and "
                                  "--set Z=... sets Z here already: drop --z")
        if given_z and plate_mm is None:
            raise StiacciatoError(f"--z is what the keyboard's z key (or --probe) sets; without "
                                  f"them give --set Z={z_value:g} where the tool touches")
    with open_link(port, baud, dtr=dtr) as link:
        jogger = Jogger(link)
        where = jogger.connect(alarm_ok=home or unlock)
        if home:
            where = jogger.home()
        elif unlock:
            where = jogger.unlock()
        if where.state.startswith("Alarm"):
            raise StiacciatoError("GRBL is still in alarm")
        moved = moved_zero(jogger.restarted, where.state, jogger.wco)
        if moved:                  # jog is where zeros are set: say it, X and Y too, and go on
            click.echo(f"stiacciato: warning: {moved}: zero X, Y and Z again here, and the "
                       f"next connection (send) restarts it again unless you {KEEP_ZERO}",
                       err=True)
        if scripted or not sys.stdin.isatty():
            where, touch = jog.run_script(jogger, moves, zeros, probe)
            x, y, z = where.work
            click.echo(f"{where.state} at X{x:.3f} Y{y:.3f} Z{z:.3f} (work mm)"
                       + (f"; set {' '.join(f'{a}{v:g}' for a, v in zeros)} here" if zeros else "")
                       + (f"; the plate ({plate_mm:g} mm on Z{z_value:g}) touched at machine "
                          f"Z{touch:.3f}" if touch is not None else ""))
            return
        fd = sys.stdin.fileno()

        def key_pressed() -> bool:
            """Any key during a probe stops it: the help says space stops, and a reflex press
            of any key means stop (the probe would otherwise run its whole depth)."""
            if select.select([fd], [], [], 0)[0]:
                os.read(fd, 64)
                return True
            return False

        def probe_now() -> tuple[float, jog.Where]:
            assert probe is not None
            jogger.stop_requested = key_pressed
            try:
                return jogger.probe_z(probe)
            finally:
                jogger.stop_requested = None
        with _keys() as keys:
            try:
                done = console(jogger, keys, lambda s: click.echo(f"\r\x1b[K{s}", err=True),
                               live=lambda s: click.echo(f"\r\x1b[K{s}", nl=False, err=True),
                               z_value=z_value, at=at,
                               probe=None if probe is None else probe_now,
                               circuit_check=not port.startswith("sim://"))  # no plate to tap
            except KeyboardInterrupt:
                jogger.cancel()
                done = None
            except BaseException:         # SIGTERM (SystemExit) or an error: no jog runs on
                jogger.cancel()
                click.echo("", err=True)      # off the live status line, for the error
                raise
        click.echo("", err=True)
        if done is None:
            click.echo("stiacciato: Z was not set", err=True)
        else:
            x, y, z = done.work
            click.echo(f"Z{z_value:g} set at X{x:.3f} Y{y:.3f} (work mm)")
