"""`stiacciato send FILE --port PORT`: stream G-code to a GRBL or Marlin machine."""

from __future__ import annotations

import os
import re
import select
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import click

from .. import profiles as _profiles
from ..errors import StiacciatoError
from ..send import Cancel, Pause, PauseFn, Progress, SendStopped, send_file
from ..send.grbl_messages import CYCLE_START, KEYS_HELP, OVERRIDE_KEYS, RAPIDS
from ..send.session import pick_protocol

# A key that is not a character (an arrow, PgUp, Home, Delete, F5, Alt+key) arrives as an escape
# sequence: ESC [ ... final, ESC O x or ESC x. Its '[' is not the spindle key (an arrow pressed
# out of habit from `jog` slowed the spindle 10 % a press, mid-cut). Matched whole, or to the
# end of a read that stops inside one.
_ESCAPE = re.compile(r"\x1b(?:\[[0-?]*[ -/]*[@-~]?|O.?|.)?", re.DOTALL)
_UNFINISHED = re.compile(r"\x1b(?:\[[0-?]*[ -/]*|O)?$")
# A sequence still cut after the read's wait (a slow ssh link) is finished by the next read if
# that comes within this long: PgUp's trailing `~` read alone would resume a feed hold.
ESCAPE_CARRY_S = 1.0


def _foreground(fd: int) -> bool:
    """Is this process in the foreground of the terminal `fd` (if it is its own terminal)?"""
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:            # not this process's controlling terminal: no job control there
        return True


class OverrideKeys:
    """The operator's keys during a job, as GRBL override bytes (the streamer polls this).

    On a terminal the keys come unechoed one at a time (cbreak: Ctrl-C still interrupts, and
    the pause prompt still reads its Enter); elsewhere there are none, and none in the
    background either (`send ... &`, or Ctrl-Z then `bg`): the terminal's settings changed or
    read from there stop the process (SIGTTOU, SIGTTIN), and with it the job.
    """

    def __init__(self, fd: int | None = None) -> None:
        self.fd = fd
        self._rapid = 0
        self._saved = None
        self._cut: tuple[str, float] | None = None    # an escape sequence's start, read when

    def __enter__(self) -> "OverrideKeys":
        if self.fd is not None and not _foreground(self.fd):
            self.fd = None
        if self.fd is not None:
            import termios
            import tty
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            import termios
            # put back even if the job went to the background meanwhile (SIGTTOU held off)
            old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTTOU})
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)

    def translate(self, keys: str) -> bytes:
        out = bytearray()
        for k in _ESCAPE.sub("", keys):
            if k in OVERRIDE_KEYS:
                out.append(OVERRIDE_KEYS[k])
            elif k == "~":               # cycle start: the streamer sends it only in a hold
                out += CYCLE_START
            elif k in "rR":
                self._rapid = (self._rapid + 1) % len(RAPIDS)
                out.append(RAPIDS[self._rapid])
        return bytes(out)

    def __call__(self) -> bytes:
        if self.fd is None or not _foreground(self.fd) or \
                not select.select([self.fd], [], [], 0)[0]:
            return b""
        data = os.read(self.fd, 64)
        # an escape sequence comes in one burst: one cut by the read is waited for
        while _UNFINISHED.search(data.decode("ascii", "replace")) and \
                select.select([self.fd], [], [], 0.03)[0]:
            more = os.read(self.fd, 64)
            if not more:
                break
            data += more
        text, now = data.decode("ascii", "replace"), time.monotonic()
        # a lone ESC goes on only into a terminal key's `[` or `O`: followed by anything else it
        # was the Esc key, and carried it would swallow the next key (`ESC +` is Alt-+)
        if self._cut is not None and now - self._cut[1] <= ESCAPE_CARRY_S and \
                (self._cut[0] != "\x1b" or text.startswith(("[", "O"))):
            text = self._cut[0] + text
        cut = _UNFINISHED.search(text)
        self._cut = (cut.group(0), now) if cut else None
        return self.translate(text)


def _speaks(protocol: str | None, port: str, profile: str | None) -> str | None:
    """The protocol as send_file will pick it, as far as it can be told here (None: unknown)."""
    try:
        found = pick_protocol(protocol, _profiles.load(profile) if profile is not None else None, port)
    except StiacciatoError:
        return None                           # send_file says why
    return found.lower() if found else None


class _Display:
    """A rich progress bar on stderr (stdout stays for the summary, which scripts may read)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty() or enabled == "force"
        self._bar = None
        self._task = None

    def __enter__(self) -> "_Display":
        if self.enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as Bar,
                                       TextColumn, TimeRemainingColumn)
            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                            console=Console(stderr=True), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task("connecting", total=None, info="")
        return self

    def __call__(self, p: Progress) -> None:
        if self._bar is None:
            return
        info = f"line {p.line}"
        if p.position:
            info += "  " + " ".join(f"{a}{v:.2f}" for a, v in zip("XYZ", p.position))
        if p.temperatures:
            info += "  " + " ".join(f"{k} {c:.0f}/{t:.0f}°C" for k, (c, t) in p.temperatures.items())
        if p.overrides and tuple(p.overrides) != (100, 100, 100):
            f, r, s = p.overrides
            info += f"  feed {f}% rapids {r}% spindle {s}%"
        self._bar.update(self._task, completed=p.acked, total=p.total or None,
                         description=f"{p.protocol} {p.state}", info=info)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)

    def warn(self, text: str) -> None:
        """A warning as it arises: above the live bar, which stays whole below it."""
        line = f"stiacciato: warning: {text}"
        if self._bar is not None:
            self._bar.console.print(line, markup=False, highlight=False, soft_wrap=True)
        else:
            click.echo(line, err=True)

    @contextmanager
    def suspended(self) -> Iterator[None]:
        """The bar off while the operator is asked something, back on after."""
        if self._bar is not None:
            self._bar.stop()
        try:
            yield
        finally:
            if self._bar is not None:
                self._bar.start()


def _say_pause(pause: Pause) -> None:
    click.echo(f"stiacciato: paused at line {pause.line} ({pause.command}): {pause.message}",
               err=True)


class _Prompt:
    """At a program pause, ask on the terminal; Ctrl-C (it sets the cancel hook) means stop."""

    def __init__(self, display: _Display, cancel: Cancel) -> None:
        self.display = display
        self.cancel = cancel

    def __call__(self, pause: Pause) -> bool:
        with self.display.suspended():
            _say_pause(pause)
            if pause.tool_change and pause.protocol == "grbl":
                click.echo("stiacciato: GRBL cannot jog or zero while held here: to zero the new "
                           "tool, Ctrl-C (the machine goes idle), zero it (`stiacciato jog`), then "
                           "`send --resume` goes on from this pause", err=True)
            click.echo("stiacciato: press Enter to resume, Ctrl-C to stop", err=True)
            return self._enter()

    def _enter(self) -> bool:
        """Wait for a line on stdin, watching the cancel hook (the signal handler only sets it,
        so a plain blocking read would sit through Ctrl-C). Keys pressed before the question
        are dropped: a stray Enter hours ago must not skip a tool change."""
        try:
            import termios
            termios.tcflush(sys.stdin.fileno(), termios.TCIFLUSH)
        except (ImportError, OSError, ValueError):
            pass
        while not self.cancel.requested:
            try:
                ready, _, _ = select.select([sys.stdin], [], [], 0.2)
            except (OSError, ValueError):            # no select on this stdin: just read
                return sys.stdin.readline() != ""
            if ready:
                return sys.stdin.readline() != "" and not self.cancel.requested   # EOF: stop
        return False


def _auto_resume(told: bool, real_port: bool) -> PauseFn:
    """Show each pause's message and go on (--resume-pauses, or a headless dry run); a tool
    change on a real machine stops the job instead (a new tool nobody zeroed would gouge)."""
    why = "--resume-pauses" if told else "a dry run"

    def resume(pause: Pause) -> bool:
        _say_pause(pause)
        if pause.tool_change and real_port:
            click.echo("stiacciato: a tool change is never skipped unattended: stopping here. "
                       "Change and zero the tool, then `--resume` from a terminal goes on from "
                       "this pause", err=True)
            return False
        click.echo(f"stiacciato: resumed ({why})", err=True)
        return True
    return resume


@click.command("send")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--port", required=True, help="/dev/ttyUSB0, socket://host:port, rfc2217://…, "
              "or sim://grbl | sim://marlin for a dry run against the emulators")
@click.option("--protocol", help="grbl or marlin (default: from --profile, or the sim:// kind)")
@click.option("--baud", type=int, help="baud rate (default: the profile's, else 115200)")
@click.option("--profile", help="machine profile supplying protocol, baud, buffer, safe Z")
@click.option("--resume", is_flag=True, help="continue after the journal's last complete line")
@click.option("--i-know-printer-resume", "printer_resume", is_flag=True,
              help="allow --resume on a 3D printer (risky: see the warning)")
@click.option("--check", is_flag=True, help="GRBL: run the whole file in $C check mode first")
@click.option("--journal", type=click.Path(path_type=Path),
              help="journal path (default: FILE.journal beside the G-code; FILE.sim.journal "
                   "for a sim:// dry run)")
@click.option("--no-journal", is_flag=True, help="keep no journal (no resume possible)")
@click.option("--no-dtr", is_flag=True, help="don't assert DTR on open (avoids resetting the board)")
@click.option("--rx-buffer", type=int, help="GRBL receive buffer in bytes (default 128)")
@click.option("--window", type=int, default=1, show_default=True,
              help="Marlin: lines in flight")
@click.option("--safe-z", type=float, help="resume: safe Z in mm (default: the profile's, else 5)")
@click.option("--send-and-wait", is_flag=True, help="GRBL: one line at a time (slow; for debugging)")
@click.option("--resume-pauses", is_flag=True,
              help="at a program pause (M0) show its message and go on by itself; without it "
                   "you are asked on the terminal, and with no terminal the file is refused")
@click.option("--rehomed", is_flag=True, help="resume after a GRBL alarm that lost the position "
              "(hard limit, reset in motion, GRBL falling silent mid-job) or on a board that "
              "restarted since the stop: the machine has been homed or the tool zeroed again "
              "since")
@click.option("-q", "--quiet", is_flag=True, help="no progress display; only the summary")
def command(file: Path, port: str, protocol: str | None, baud: int | None, profile: str | None,
            resume: bool, printer_resume: bool, check: bool, journal: Path | None,
            no_journal: bool, no_dtr: bool, rx_buffer: int | None, window: int,
            safe_z: float | None, send_and_wait: bool, resume_pauses: bool, rehomed: bool,
            quiet: bool) -> None:
    """Stream a G-code FILE to a GRBL (CNC) or Marlin (printer) machine on PORT."""
    cancel = Cancel()
    # override keys on a terminal, for GRBL only (Marlin has no realtime overrides)
    tty = sys.stdin.isatty() and _speaks(protocol, port, profile) != "marlin"
    if tty and not quiet:
        click.echo(f"stiacciato: {KEYS_HELP}", err=True)
    with _Display(not quiet) as display, \
            OverrideKeys(sys.stdin.fileno() if tty else None) as keys:
        # At a pause: ask whoever is at the terminal; with nobody there, go on only when told
        # to, or in a dry run (no tool to change); else send_file refuses the file up front.
        on_pause: PauseFn | None = None
        if resume_pauses or (port.startswith("sim://") and not sys.stdin.isatty()):
            on_pause = _auto_resume(resume_pauses, real_port=not port.startswith("sim://"))
        elif sys.stdin.isatty():
            on_pause = _Prompt(display, cancel)
        try:
            res = send_file(file, port, protocol, baud, profile, resume, check=check,
                            journal=False if no_journal else journal, dtr=False if no_dtr else None,
                            rx_buffer=rx_buffer, window=window, printer_resume=printer_resume,
                            safe_z_mm=safe_z, cancel=cancel, on_progress=display,
                            on_pause=on_pause, mode="wait" if send_and_wait else "count",
                            rehomed=rehomed, controls=keys,
                            on_warning=display.warn)
        except SendStopped as stop:
            if not stop.cancelled:
                raise
            display.__exit__(None, None, None)
            click.echo(f"stiacciato: stopped: {stop}", err=True)
            sys.exit(128 + (cancel.signum or 2))      # 130 Ctrl-C, 143 SIGTERM, as build's
    for w in res.warnings:
        click.echo(f"stiacciato: warning: {w}", err=True)
    what = ("" if res.resumed_from is None else "again from the start, " if res.resumed_from == 0
            else f"resumed after line {res.resumed_from}, ")     # 0: stopped before any cut
    checked = "checked ($C) and " if res.checked else ""
    click.echo(f"{res.path}: {checked}sent {res.lines_acked} lines to {res.protocol} on {res.port} "
               f"({what}{res.elapsed_s:.1f} s, {res.lines_per_s:.0f} lines/s)"
               + (f"; journal {res.journal}" if res.journal else ""))
