"""Helpers for the send tests (no tests here): G-code makers and emulator runs over a real pty."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from stiacciato.send import SendStopped, send_file
from stiacciato.send import journal as jr
from stiacciato.send.jog import Jogger
from stiacciato.send.link import Link, open_link
from stiacciato.send.emulate import Faults, GrblEmulator, MarlinEmulator
from stiacciato.send.gcode import grbl_text, marlin_text


def cnc_lines(n: int) -> list[str]:
    """A CNC job of `n` lines: header, short varied segments, footer; comments and spaces too."""
    head = ["G21 (mm)", "G90", "G54", "M3 S12000", "G0 Z5", "G0 X0 Y0", "G1 Z-0.5 F300"]
    tail = ["G0 Z5", "M5"]
    body = []
    for i in range(n - len(head) - len(tail)):
        x = (i * 37) % 400 / 10.0
        y = (i * 53) % 300 / 10.0
        f = "" if i % 7 else " F1800"
        body.append(f"G1 X{x:.2f} Y{y:.1f}{f}" + (" ; seg" if i % 11 == 0 else ""))
    return head + body + tail


def printer_lines(n: int) -> list[str]:
    head = ["M140 S60", "M104 S200", "G28", "M190 S60", "M109 S200", "G90", "M82", "G92 E0",
            "G1 Z0.2 F600"]
    tail = ["M104 S0", "M140 S0"]
    body = []
    for i in range(n - len(head) - len(tail)):
        if i % 100 == 99:
            body.append(f"G1 Z{0.2 + 0.2 * (i // 100 + 1):.1f}")
            continue
        body.append(f"G1 X{(i * 37) % 200 / 10:.2f} Y{(i * 53) % 200 / 10:.2f} E{i * 0.02:.3f}"
                    + (" F2400" if i % 9 == 0 else ""))
    return head + body + tail


TOOL_CHANGE_MSG = "Change to T2 3 mm ball nose 3 mm ball; set Z0 on stock top; resume"


def tool_change_lines(before: int = 60, after: int = 80) -> list[str]:
    """A two-tool CNC job as the G-code stage writes it: moves, then at the tool change
    `M5`, retract, home XY, a `(MSG,…)` comment and `M0`, then the second tool's moves."""
    first = cnc_lines(before)[:-2]
    second = [line for line in cnc_lines(after + 7)[7:] if "(mm)" not in line]
    change = ["M5", "G0 Z5", "G0 X0 Y0", "(finish with T2 3 mm ball along X)",
              f"(MSG,{TOOL_CHANGE_MSG})", "M0", "M3 S12000", "G4 P0.5", "G1 Z-0.5 F300"]
    return first + change + second


def write(tmp: Path, lines: list[str], name: str = "job.nc") -> Path:
    p = tmp / name
    p.write_text("\n".join(lines) + "\n")
    return p


def expected(lines: list[str], protocol: str) -> list[str]:
    norm = grbl_text if protocol == "grbl" else marlin_text
    out = [norm(x) for x in lines]
    if protocol == "grbl":
        out = [x.upper() for x in out]
    return [x for x in out if x]


def grbl(**kw: Any) -> GrblEmulator:
    kw.setdefault("speed", 400.0)
    emu = GrblEmulator(**kw)
    emu.start()
    return emu


def grbl_again(prev: GrblEmulator, **kw: Any) -> GrblEmulator:
    """The board `prev` met again over a new connection, as a resume needs it: power kept and
    no reset on open (`stty -hupcl`), so its machine position and offsets are where the last
    connection left them (a new emulator counts from 0, as a board that restarted does)."""
    emu = grbl(reset_on_open=False, **kw)
    with emu._lock:
        emu.pos = list(prev.pos)
        emu._block_from = list(prev.pos)
        emu.offsets = {w: list(o) for w, o in prev.offsets.items()}
    return emu


def jog_machine(**kw: Any) -> Iterator[tuple[GrblEmulator, Link, Jogger]]:
    """A GRBL emulator, a traced link to it and a connected Jogger (a fixture's body)."""
    emu = grbl(**kw)
    link = open_link(emu.port, 115200, trace=True)
    j = Jogger(link)
    j.connect()
    yield emu, link, j
    link.close()
    emu.stop()


def marlin(**kw: Any) -> MarlinEmulator:
    kw.setdefault("speed", 2000.0)
    emu = MarlinEmulator(**kw)
    emu.start()
    return emu


def marlin_again(prev: MarlinEmulator, **kw: Any) -> MarlinEmulator:
    """The printer `prev` met again over a new connection, as a resume needs it: power kept and
    no reset on open, so the nozzle and heaters are where the last connection left them (a new
    emulator wakes at 0,0,0, as a printer that restarted does)."""
    emu = marlin(reset_on_open=False, **kw)
    with emu._lock:
        emu.pos = list(prev.pos)
        emu.relative, emu.feed = prev.relative, prev.feed
        emu.temp, emu.target = dict(prev.temp), dict(prev.target)
    return emu


# a mill's job whose first cut is its line 7: lines 1-6 are its header (modes, spindle, retract)
HEADER_THEN_CUT = ["G21 G90", "M5", "G0 Z5", "M3 S12000", "G4 P0.1", "G0 X1 Y1", "G1 Z-1 F100",
                   "X5", "G0 Z5", "M5", "M30"]


def stopped_in_header(tmp_path: Path, journal_name: str = "job.nc.journal",
                      port: str = "sim") -> Path:
    """HEADER_THEN_CUT written, with a journal saying it stopped at line 4 (lines 1-4 complete)."""
    from stiacciato.send import gcode as gc

    path = write(tmp_path, HEADER_THEN_CUT)
    prog = gc.load(path, "grbl")
    j = jr.Journal(path.with_name(journal_name))
    j.start(file=str(path), sha256=prog.sha256, protocol="grbl", lines=len(prog.lines),
            port=port, resume_from=None)
    j.ack(4, complete=4)
    j.event("lost", reason="test", line=4)
    j.close()
    return path


def run(emu, path: Path, protocol: str, **kw: Any):
    """send_file against `emu`; returns (result, None) or (None, SendStopped)."""
    opts = kw.pop("options", {})
    if protocol == "marlin":
        opts.setdefault("temp_poll_s", 0)
    try:
        return send_file(path, emu.port, protocol, options=opts, **kw), None
    except SendStopped as stop:
        return None, stop
    finally:
        emu.stop()


def run_or_give_up(emu, path: Path, protocol: str, after_s: float = 20.0, **kw: Any):
    """`run` for a job that used to wait for ever: one still going after `after_s` is cancelled
    ("stalled", and so fails its test) rather than hang the suite."""
    import threading

    from stiacciato.send import Cancel
    cancel = Cancel()
    guard = threading.Timer(after_s, cancel.cancel, ("stalled",))
    guard.start()
    try:
        return run(emu, path, protocol, cancel=cancel, **kw)
    finally:
        guard.cancel()


__all__ = ["Faults", "HEADER_THEN_CUT", "stopped_in_header", "TOOL_CHANGE_MSG", "cnc_lines", "printer_lines", "tool_change_lines",
           "write", "expected", "grbl", "marlin", "run", "run_or_give_up"]
