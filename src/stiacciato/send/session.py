"""`send_file`: one call from a G-code file to a finished (or safely stopped) job.

This is what the CLI's `send` command and `build --send` call. It never prints or exits: it
returns a SendResult, or raises StiacciatoError (bad input) / SendStopped (the job stopped, with
the journal saying where).
"""

from __future__ import annotations

import math

import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .. import profiles as _profiles
from ..errors import StiacciatoError
from . import gcode, journal as _journal, resume as _resume
from .common import Cancel, Controls, PauseFn, ProgressFn, SendResult, SendStopped
from .grbl import GrblStreamer, position_doubt
from .grbl_messages import KEEP_OPEN, reset_since_stop
from .link import Link, open_link, parse_sim, serial_defaults
from .marlin import MarlinStreamer

PROTOCOLS = ("grbl", "marlin")
DEFAULT_SAFE_Z_MM = 5.0


def send_file(path: str | Path, port: str, protocol: str | None = None, baud: int | None = None,
              profile: str | None = None, resume: bool = False, *, check: bool = False,
              journal: str | Path | None | bool = None, dtr: bool | None = None,
              rx_buffer: int | None = None, window: int = 1, printer_resume: bool = False,
              safe_z_mm: float | None = None, cancel: Cancel | None = None,
              on_progress: ProgressFn | None = None, handle_signals: bool = True,
              mode: str = "count", options: dict[str, Any] | None = None,
              on_pause: PauseFn | None = None, rehomed: bool = False,
              controls: Controls | None = None,
              on_warning: Callable[[str], None] | None = None) -> SendResult:
    """Stream the G-code file at `path` to `port` and return how it went.

    protocol/baud default from `profile`'s [serial] table (or from a sim:// port, then the
    profile's kind: a printer speaks Marlin, a mill GRBL); `journal`
    is a path, None for `<file>.journal` beside the G-code (`<file>.sim.journal` for a sim://
    dry run, which must not touch the real machine's), or False for none. `resume` picks
    up after the journal's last complete line (printers also need `printer_resume=True`).
    `cancel` is the hook to stop from another thread; with `handle_signals` SIGINT/SIGTERM
    trigger it too. `options` pass tuning (timeouts, poll rate) to the streamer.

    At a program pause (M0 on GRBL, M0/M1 on Marlin) `on_pause(Pause)` is called while the
    machine waits: True resumes it, False stops the job safely. A file with pauses to run and
    no `on_pause` is refused before the port is opened: nobody could resume it. A GRBL job
    that stopped on an alarm that loses the position (hard limit, reset in motion), or whose
    board restarted since the stop (its banner as the port opens, or a machine position of
    0,0,0 where the journal had it elsewhere), resumes only with `rehomed`: the operator says
    the machine was homed or the tool zeroed again.
    `controls` is polled as a GRBL job runs for override bytes to send (feed, rapids, spindle);
    Marlin has no realtime overrides, so it is not asked. `on_warning(text)` gets each
    warning as it arises (those known before the first line goes out, such as a printer
    resume's "watch the first minutes", as the stream starts; a printer with no M0 at its
    pause), not in the result hours later; without it they are in the result.
    """
    prof = _profiles.load(profile) if profile is not None else None
    ser = prof.serial if prof is not None else None
    cnc = prof.cnc if prof is not None else None
    protocol = pick_protocol(protocol, prof, port)
    if protocol is None:
        check_machine(prof, None, port)        # an export-only profile is refused as such
        raise StiacciatoError("which protocol? give --protocol grbl|marlin or the machine's "
                              "--profile (a mill speaks grbl, a printer marlin)")
    protocol = protocol.lower()
    if protocol not in PROTOCOLS:
        raise StiacciatoError(f"unknown protocol '{protocol}' (grbl or marlin)")
    check_machine(prof, protocol, port)
    if rx_buffer is not None and (isinstance(rx_buffer, bool) or not isinstance(rx_buffer, int)
                                  or rx_buffer <= 0):
        raise StiacciatoError(f"--rx-buffer must be a positive number of bytes, not {rx_buffer!r}")
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise StiacciatoError(f"--window must be 1 or more lines in flight, not {window!r}")
    if safe_z_mm is not None and not (isinstance(safe_z_mm, (int, float))
                                      and math.isfinite(safe_z_mm) and safe_z_mm > 0):
        raise StiacciatoError(f"--safe-z must be a positive height above Z0 in mm, "
                              f"not {safe_z_mm!r}")
    rx = rx_buffer or (ser.rx_buffer if ser is not None else 128)
    baud, dtr = serial_defaults(ser, baud, dtr)
    if safe_z_mm is None:
        safe_z_mm = cnc.safe_z_mm if cnc is not None else DEFAULT_SAFE_Z_MM

    program = gcode.load(path, protocol)
    if prof is not None and prof.kind == "fdm" and program.bed_mm is not None:
        bx, by = program.bed_mm
        wx, wy = prof.work_area_mm[:2]
        if abs(bx - wx) > 1.0 or abs(by - wy) > 1.0:   # sliced for another printer
            raise StiacciatoError(
                f"sliced for a {bx:g} x {by:g} mm bed (its bed_shape), but {prof.name}'s is "
                f"{wx:g} x {wy:g} mm: its moves and purge line are placed for that bed; slice it "
                f"for this printer (stiacciato gcode JOB --profile {prof.name})",
                file=program.path)
    jpath = None if journal is False else Path(journal) if journal else \
        _journal.journal_path_for(path, port)
    if jpath is not None and jpath.is_dir():
        raise StiacciatoError("the journal path is a folder: give a file name (or --no-journal)",
                              file=jpath)

    items = list(program.lines)
    floor = 0
    warnings: list[str] = []
    if resume:
        if jpath is None:
            raise StiacciatoError("--resume needs the journal")
        state = _journal.read(jpath)
        if state.sha256 and state.sha256 != program.sha256:
            raise StiacciatoError("the G-code changed since the journal was written; "
                                  "resuming would skip the wrong lines", file=program.path)
        if state.protocol and state.protocol != protocol:
            raise StiacciatoError(f"the journal is for a {state.protocol} job, not {protocol}")
        if state.finished:
            raise StiacciatoError("the journal says this job completed; nothing to resume",
                                  file=jpath)
        floor = state.complete
        fresh = 0 < floor and _resume.nothing_cut(program, floor)
        if fresh:       # stopped in the header (heating, homing): nothing on the bed or stock
            warnings.append(f"nothing had been {'cut' if protocol == 'grbl' else 'printed'} by "
                            f"line {floor}: the file is sent again from the start")
            floor = 0
        if state.position_lost and floor > 0:
            how = ("was killed in the middle of the print (its steppers let go, and only a "
                   "reset brings it back)" if "killed" in state.lost_why else
                   "restarted since the stop (an earlier resume found it at 0,0,0)"
                   if "since the stop" in state.lost_why else
                   "restarted (in the middle of the print, or when an earlier resume opened "
                   "the port)")
            raise StiacciatoError(f"the printer {how} and lost its position: this print "
                                  "cannot be resumed", file=jpath)
        if protocol == "marlin" and fresh:
            pre = []    # a new print from its own start G-code: none of a resume's risks
        elif protocol == "marlin":
            if not printer_resume:
                raise StiacciatoError(
                    "resuming a print is risky (the nozzle sat on the part, the printer may have "
                    "lost position); if you accept that, add --i-know-printer-resume")
            pre = _resume.printer_preamble(program, floor) if floor > 0 else []
            warnings.append(_resume.PRINTER_RESUME_WARNING)
        else:
            # the file does not say which of the profile's tools is in the spindle: plunge at
            # the slowest plunge feed of them all (the last cutting feed may be a fast one)
            plunge = min((t.plunge_mm_min for t in cnc.tools), default=None) if cnc else None
            spinup = cnc.spinup_s if cnc else _profiles.DEFAULT_SPINUP_S
            pre = _resume.cnc_preamble(program, floor, safe_z_mm, plunge, spinup) \
                if floor > 0 else []
            why = position_doubt(state.stop_reason) or state.doubt
            if why and not rehomed:
                raise _rehome(why, jpath)
        items = pre + program.lines[program.index_after(floor):]
    due = sorted(n for n in program.pauses if n > floor)
    if due and on_pause is None:
        n = due[0]
        raise StiacciatoError(
            f"the G-code pauses for the operator here ('{program.pauses[n]}'"
            + (f", and {len(due) - 1} more" if len(due) > 1 else "") + ") and nobody can be "
            "asked to resume: send it from a terminal, or add --resume-pauses to go on by "
            "itself after showing the message", file=program.path, line=n)

    cancel = cancel or Cancel()
    restore = _install_signals(cancel) if handle_signals else None
    link: Link | None = None
    jr: _journal.Journal | None = None
    try:
        link = open_link(port, baud, dtr=dtr)
        opts = dict(options or {})
        if protocol == "grbl":
            streamer: Any = GrblStreamer(link, program, rx_buffer=rx, mode=mode, cancel=cancel,
                                         on_progress=on_progress, on_pause=on_pause,
                                         controls=controls, **opts)
        else:
            streamer = MarlinStreamer(link, program, window=window, cancel=cancel,
                                      on_progress=on_progress, on_pause=on_pause, **opts)
            if check:
                warnings.append("Marlin has no check mode; --check was ignored")
        streamer.on_warning = on_warning
        streamer.handshake()
        sim = port.startswith("sim://")   # a dry run: each connection is a new emulator at 0
        if resume and floor > 0 and getattr(streamer, "rebooted", False):
            # for good: a second try would open the port without the reset and go on from a
            # position the board no longer has
            if jpath is not None:
                _journal.note(jpath, "position_lost", "the printer restarted when the port opened")
            raise StiacciatoError(
                "cannot resume the print: the printer restarted when the port opened (most "
                "boards reset then), so it has lost its position, and homing would crash the "
                "nozzle into the part; this print cannot be resumed. For the next one, open the "
                "port without the reset (--no-dtr, or `stty -F PORT -hupcl` while the board is "
                "up" + ("; the emulator keeps it with ?reset_on_open=0" if sim else "") + ")",
                file=program.path)
        if resume and floor > 0 and protocol == "marlin" and not sim:
            # a restart while nobody listened: no `start`, but the printer woke at 0,0,0 (a dry
            # run's emulator is a new printer at 0 each time: only its restart is told)
            why = _resume.printer_restarted(streamer.position(), program, floor)
            if why:
                if jpath is not None:      # for good, as a restart on open is
                    _journal.note(jpath, "position_lost",
                                  "the printer restarted since the stop (it reported 0,0,0)")
                raise StiacciatoError(why, file=program.path)
        if resume and floor > 0 and protocol == "grbl" and not rehomed:
            # a dry run's emulator is a new board at 0 each time: only its restart is told
            now = None if sim else streamer.machine_pos
            why = reset_since_stop(streamer.restarted, now, state.mpos)
            if why:
                # for good: a second try may open it without a reset (a dry run's next
                # emulator is another board: its hint, reset_on_open=0, must work)
                if jpath is not None and not sim:
                    _journal.note(jpath, "position_doubt", why)
                raise _rehome(why + ("; the emulator keeps power with ?reset_on_open=0"
                                     if sim and streamer.restarted else ""), jpath,
                              then=f"; so that a lost link keeps the position next time, "
                                   f"{KEEP_OPEN}" if streamer.restarted and not sim else "")
        checked = False
        if check and protocol == "grbl":
            streamer.check()
            checked = True
        if jpath is not None:
            jr = _journal.Journal(jpath)
            jr.start(file=str(program.path), sha256=program.sha256, protocol=protocol,
                     lines=len(program.lines), port=port, resume_from=floor or None)
            streamer.journal = jr
        for w in warnings:
            streamer.warn(w)
        result = streamer.run(items, floor=floor)
        result.checked = checked
        result.resumed_from = floor if resume else None
        return result
    except SendStopped as stop:
        stop.result.resumed_from = floor if resume else None
        raise
    finally:
        if jr is not None:
            jr.close()
        if link is not None:
            link.close()
        if restore is not None:
            restore()


def _rehome(why: str, jpath: Path | None, then: str = "") -> StiacciatoError:
    """The refusal of a GRBL resume whose machine position is in doubt, `why` (`then`: how to
    keep it from happening again)."""
    return StiacciatoError(
        f"{why}, and a resume would cut in the wrong place: home it "
        "(`stiacciato jog --port PORT --home`; the work zero is kept relative to "
        "home) or, without switches, zero the tool again at a known point, then "
        f"resume with --rehomed{then}", file=jpath)


def pick_protocol(protocol: str | None, prof: _profiles.Profile | None, port: str) -> str | None:
    """The protocol to speak: as given, else the profile's [serial], else a sim:// port's kind,
    else the profile's kind's (a printer speaks Marlin, a mill GRBL, as check_machine holds it
    to; None if none says). Without the last, a printer profile with no [serial] table
    (prusa-mk4, the default, and ender-3) asked for --protocol on a real port, which
    `build --send` does not have."""
    if protocol is None and prof is not None and prof.serial is not None:
        protocol = prof.serial.protocol
    if protocol is None and port.startswith("sim://"):
        protocol = parse_sim(port)[0]
    if protocol is None and prof is not None:
        protocol = _profiles.KIND_PROTOCOL.get(prof.kind)
    return protocol


def check_machine(prof: _profiles.Profile | None, protocol: str | None, port: str) -> None:
    """Refuse a printer's profile with a mill's protocol or the reverse, an export-only profile,
    and a sim:// port of the other kind (before the port opens, or anything is built).
    `protocol` None: the profile's own ([serial], else its kind's)."""
    if prof is not None:
        wants = _profiles.KIND_PROTOCOL.get(prof.kind)
        if protocol is None:
            protocol = prof.serial.protocol if prof.serial is not None else wants or "none"
        if wants is None:
            raise StiacciatoError(f"profile {prof.name} is a {prof.kind} machine, export only: "
                                  "there is no machine to send to", file=prof.source)
        if wants != protocol:
            raise StiacciatoError(f"profile {prof.name} is a{'n' if prof.kind == 'fdm' else ''} "
                                  f"{prof.kind} machine, which speaks {wants}, not {protocol}",
                                  file=prof.source)
    if port.startswith("sim://") and parse_sim(port)[0] != protocol:
        raise StiacciatoError(f"{port.split('?')[0]} emulates {parse_sim(port)[0]}, "
                              f"but the protocol is {protocol}")


def _install_signals(cancel: Cancel):
    """Ctrl-C / SIGTERM stop the machine safely instead of killing the sender mid-line."""
    if threading.current_thread() is not threading.main_thread():
        return None
    old = {}

    def handler(signum, frame):  # noqa: ARG001
        cancel.signum = signum
        cancel.cancel(f"interrupted ({signal.Signals(signum).name})")

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass

    def restore() -> None:
        for sig, h in old.items():
            signal.signal(sig, h)
    return restore
