"""G-code as the senders see it: lines tied to their file line numbers, and the modal state.

Kept apart from the protocols because GRBL, Marlin and the resume logic all need the same
answer to "which file line is this?" — the journal is only useful if that number is exact.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import StiacciatoError
from ..files import read_bytes
from ..gcode_words import COMMAND_LINE, GRBL_REALTIME, WORD, control_byte, line_at

_PAREN = re.compile(r"\([^)]*\)")
_MSG = re.compile(r"^MSG\s*,\s*(.*)$", re.I)
# Marlin's M0/M1 with a non-zero P (ms) or S (s) time ends by itself: nobody has to resume it
# (a zero time, `M0 S0`, waits for the user like a bare M0)
_TIMED_PAUSE = re.compile(r"^M0*[01]\s+[PS]\s*\+?0*(?:[1-9]|\.\d*[1-9])", re.I)
MOTION_G = {0.0, 1.0, 2.0, 3.0}
# Marlin keeps the first MAX_CMD_SIZE - 1 = 95 characters of a line (queue.cpp) and drops the
# rest, its `*checksum` with them: such a line draws a Resend for ever. Our frame adds
# `N<n> ` and `*<cs>` around the text; n is given room for 7 digits.
MARLIN_LINE_MAX = 95
MARLIN_TEXT_MAX = MARLIN_LINE_MAX - len("N9999999 ") - len("*255")
# Commands whose completion may legitimately take minutes (homing, probing, heating, waiting;
# M0/M1 wait for the user, and a printer with keep-alives off says nothing meanwhile).
LONG_COMMANDS = ("G28", "G29", "M109", "M190", "M400", "M600", "G4", "M303", "M0", "M1")
# words that only a 3D printer runs: an extruder axis, heaters, fans, extrusion modes, steppers off
# a spindle started: a mill's program (a printer would read G4 P3 as 3 ms, not 3 s, too)
MILL_WORDS = re.compile(r"(?<![A-Z])M0*[34](?![0-9.])", re.I)
PRINTER_WORDS = re.compile(r"(?<![A-Z])(E-?[0-9.]|M10[4-9](?![0-9])|M1[49]0(?![0-9])|M8[2-4](?![0-9]))", re.I)


@dataclass(frozen=True)
class Line:
    """One line to send: `number` is its 1-based line in the file, `text` what goes on the wire."""

    number: int
    text: str

    @property
    def is_motion(self) -> bool:
        return is_motion(self.text)


@dataclass
class GcodeFile:
    """A G-code file as read for streaming: the lines to send, each with its line in the file.

    Not `fab.model.Program` (the files the gcode stage wrote): the senders take any G-code
    file, from this pipeline or another, so the two never meet; the name says which is which.
    """

    path: Path
    lines: list[Line]
    sha256: str
    # file line of each program pause (M0; M1 too on Marlin) -> what the operator should read
    pauses: dict[int, str] = field(default_factory=dict)
    protocol: str = "grbl"
    bed_mm: tuple[float, float] | None = None   # the bed it was sliced for (PrusaSlicer's bed_shape)

    def index_after(self, file_line: int) -> int:
        """Index of the first line to send after file line `file_line` (for resume)."""
        for i, ln in enumerate(self.lines):
            if ln.number > file_line:
                return i
        return len(self.lines)


def strip_comments(raw: str) -> str:
    """Drop `( … )` and `; …` comments and surrounding blanks; `%` tape markers become empty."""
    text = _PAREN.sub("", raw)
    text = text.split(";", 1)[0].strip()
    return "" if text == "%" else text


def comments(raw: str) -> list[str]:
    """The comment texts of one file line, in order: each `( … )`, then what follows a `;`."""
    found = [m.group(0)[1:-1] for m in _PAREN.finditer(raw)]
    rest = _PAREN.sub("", raw)
    if ";" in rest:
        found.append(rest.split(";", 1)[1])
    return [c.strip() for c in found if c.strip()]


def is_pause(text: str, protocol: str) -> bool:
    """Does this line stop the machine until someone resumes it?

    GRBL 1.1 holds at M0 and ignores M1 ("optional stop not supported"); Marlin waits at both,
    unless a P/S time ends the wait by itself.
    """
    if protocol == "grbl":
        return any(k == "M" and v == 0.0 for k, v in words(text))
    return re.match(r"M0*[01](?![0-9.])", text, re.I) is not None and not _TIMED_PAUSE.match(text)


def pause_message(raw_lines: list[str], index: int, text: str, protocol: str) -> str:
    """What the operator should read at the pause on `raw_lines[index]` (0-based).

    Taken from the file as written, since the wire form has its comments stripped: a
    `(MSG,…)` comment on the pause line or on the comment lines right above it (the nearest
    first), else Marlin's `M0 <text>`, else the nearest plain comment there.
    """
    norm = grbl_text if protocol == "grbl" else marlin_text
    near = comments(raw_lines[index])
    j = index - 1
    while j >= 0 and not norm(raw_lines[j]):          # comment-only and blank lines above
        near.extend(reversed(comments(raw_lines[j])))
        j -= 1
    for c in near:
        m = _MSG.match(c)
        if m and m.group(1).strip():
            return m.group(1).strip()
    if protocol == "marlin" and len(text.split(None, 1)) == 2:
        return text.split(None, 1)[1]
    return near[0] if near else f"program pause ({text})"


def grbl_text(raw: str) -> str:
    """GRBL form: comments and all spaces gone (GRBL ignores them; they only cost buffer)."""
    return "".join(strip_comments(raw).split())


def marlin_text(raw: str) -> str:
    """Marlin form: comments gone, inner spaces kept (M117 messages need them), `*` refused."""
    return " ".join(strip_comments(raw).split())


def load(path: str | Path, protocol: str) -> GcodeFile:
    """Read a G-code file into the lines to send, refusing what no controller would accept."""
    p = Path(path)
    data = read_bytes(p, what="a G-code file", missing="no such G-code file")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as err:
        line_no = line_at(data, err.start)
        raise StiacciatoError("G-code must be plain ASCII (a controller would choke on this byte)",
                              file=p, line=line_no) from None
    control = control_byte(data)
    if control is not None:
        # a NUL or a Ctrl-X (GRBL's soft reset) went to the machine with the line around it
        raise StiacciatoError(f"control byte 0x{control[1]:02x} in the G-code: a controller takes "
                              "it as a command or garbage (0x18 resets GRBL); this is not a "
                              "plain text program", file=p, line=control[0])
    norm = grbl_text if protocol == "grbl" else marlin_text
    raw_lines = text.splitlines()
    bare = [t for t in map(strip_comments, raw_lines) if t]
    if bare and not any(COMMAND_LINE.match(t) or t.startswith("$") for t in bare):
        # report.json was refused as "3D-printer G-code" for an 'e' in a hash on its line 831
        raise StiacciatoError("no line starts with a G or M command (or a GRBL $ command): "
                              "this is not G-code", file=p)
    lines: list[Line] = []
    pauses: dict[int, str] = {}
    bed = None
    for i, raw in enumerate(raw_lines, start=1):
        t = norm(raw)
        if not t:
            if raw.startswith("; bed_shape = "):
                bed = _bed_size(raw.split("=", 1)[1])
            continue
        if protocol == "grbl" and PRINTER_WORDS.search(t):
            raise StiacciatoError(f"'{t[:30]}' is 3D-printer G-code, which GRBL cannot run: send "
                                  "it to the printer (--protocol marlin)", file=p, line=i)
        realtime = next((c for c in GRBL_REALTIME if c in t), None) if protocol == "grbl" \
            else None
        if realtime is not None:
            raise StiacciatoError(f"'{realtime}' in '{t[:30]}' is a GRBL realtime command (! feed "
                                  "hold, ~ cycle start, ? status), which GRBL obeys wherever it "
                                  "stands: the line would not run as written", file=p, line=i)
        if protocol == "marlin" and MILL_WORDS.search(t):
            raise StiacciatoError(f"'{t[:30]}' starts a mill's spindle: this is CNC G-code, "
                                  "which a 3D printer must not run: send it to the mill "
                                  "(--protocol grbl)", file=p, line=i)
        if protocol == "marlin" and "*" in t:
            raise StiacciatoError("a '*' in a line clashes with Marlin's checksum marker",
                                  file=p, line=i)
        if protocol == "marlin" and re.match(r"[Nn]\d", t):
            t = re.sub(r"^[Nn]\d+\s*", "", t)  # we number lines ourselves
            if not t:
                continue
        if protocol == "marlin" and len(t) > MARLIN_TEXT_MAX:
            raise StiacciatoError(f"line is {len(t)} characters: Marlin keeps {MARLIN_LINE_MAX} "
                                  "of a line and drops the rest, the checksum with it, so it "
                                  f"would be asked for again and again (with the line number "
                                  f"and checksum, at most {MARLIN_TEXT_MAX} fit)", file=p, line=i)
        lines.append(Line(i, t))
        if is_pause(t, protocol):
            pauses[i] = pause_message(raw_lines, i - 1, t, protocol)
    if not lines:
        raise StiacciatoError("the G-code file has no commands", file=p)
    return GcodeFile(p, lines, hashlib.sha256(data).hexdigest(), pauses, protocol, bed)


def _bed_size(shape: str) -> tuple[float, float] | None:
    """`0x0,250x0,250x210,0x210` -> (250, 210): the extent of PrusaSlicer's bed polygon."""
    try:
        pts = [tuple(float(v) for v in p.split("x")) for p in shape.split(",")]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    except (ValueError, IndexError):
        return None
    return (max(xs) - min(xs), max(ys) - min(ys)) if len(pts) >= 3 else None


def words(text: str) -> list[tuple[str, float]]:
    return [(m.group(1).upper(), float(m.group(2))) for m in WORD.finditer(text)]


def is_motion(text: str) -> bool:
    """Does this line put a block in the planner? (a move, an arc or a dwell)."""
    ws = words(text)
    gs = [v for k, v in ws if k == "G"]
    if any(g in MOTION_G or g == 4.0 for g in gs):
        return True
    # Axis words alone move in the current motion mode.
    return any(k in "XYZABCE" for k, _ in ws) and not any(g in (10.0, 92.0, 28.1, 30.1) for g in gs)


def is_long(text: str) -> bool:
    head = text.split()[0].upper() if text.split() else ""
    head = re.sub(r"^([GM])0*(\d)", r"\1\2", head)
    return any(head == c for c in LONG_COMMANDS)


def marlin_checksum(payload: bytes) -> int:
    """Marlin/RepRap checksum: XOR of every byte before the `*`."""
    cs = 0
    for b in payload:
        cs ^= b
    return cs


def marlin_frame(n: int, text: str) -> bytes:
    """`N<n> <text>*<cs>\\n`, the exact bytes Marlin checks."""
    payload = f"N{n} {text}".encode("ascii")
    return payload + f"*{marlin_checksum(payload)}\n".encode("ascii")


@dataclass
class ModalState:
    """What a controller remembers between lines, tracked to restart a job in the middle and to
    know where a machine held at a pause must stand.

    `pos` is the tool's work position in mm (X Y Z), None where the lines do not tell: a move in
    machine coordinates (G53, G28, G30), a probe (G38.x), a new work frame (G54-G59, G10, G92.1)
    leave the touched axes unknown until an absolute move sets them again. `unsafe` says why a
    restart cannot be computed at all (a G92 or G10 L20 offset, which the restart cannot redo).
    """

    units: str = "G21"
    distance: str = "G90"
    wcs: str = "G54"
    plane: str = "G17"
    feed_mode: str = "G94"
    motion: str = "G0"
    spindle: str = "M5"
    spindle_speed: float | None = None
    coolant: str = "M9"
    feed: float | None = None
    pos: list[float | None] = field(default_factory=lambda: [None, None, None])  # X Y Z, mm
    extruder_mode: str = "M82"
    e: float | None = None
    hotend: float | None = None
    bed: float | None = None
    fan: float | None = None
    unsafe: str | None = None  # why a restart can't be computed, if it can't
    tool_offset: float | None = None   # GRBL's G43.1 Z (mm), which a soft reset clears
    protocol: str = "grbl"     # Marlin reads some G-codes otherwise (G61 restores a position)

    @property
    def mm_per_unit(self) -> float:
        """Millimetres in one of the file's current units (G20: 25.4)."""
        return 25.4 if self.units == "G20" else 1.0

    def file_pos(self) -> tuple[float | None, ...]:
        """`pos` in the file's current units, for moves written back into it."""
        return tuple(None if v is None else v / self.mm_per_unit for v in self.pos)

    def feed_line(self, line: Line) -> None:
        if line.text.startswith("$"):   # settings, jogs and homing leave the program's modes,
            head = line.text[:3].upper()  # but the last two move the tool
            if head.startswith("$H"):
                self.pos = [None, None, None]
            elif head == "$J=":
                for ax, k in enumerate("XYZ"):
                    if k in {w for w, _ in words(line.text[3:])}:
                        self.pos[ax] = None
            return
        ws = words(line.text)
        gs = [v for k, v in ws if k == "G"]
        ms = [v for k, v in ws if k == "M"]
        vals = {k: v for k, v in ws if k not in "GM"}
        for g in gs:
            if g in (20.0, 21.0):
                self.units = f"G{int(g)}"
            elif g in (90.0, 91.0):
                self.distance = f"G{int(g)}"
            elif 54.0 <= g <= 59.0 and g == int(g):
                if f"G{int(g)}" != self.wcs:
                    self.pos = [None, None, None]     # the work frame moved under the tool
                self.wcs = f"G{int(g)}"
            elif g in (17.0, 18.0, 19.0):
                self.plane = f"G{int(g)}"
            elif g in (93.0, 94.0):
                self.feed_mode = f"G{int(g)}"
            elif g in MOTION_G or g == 80.0:
                self.motion = f"G{int(g)}"
            elif 38.0 <= g < 39.0:
                self.motion = f"G{g:g}"            # GRBL: bare axis words probe again
        for m in ms:
            if m in (3.0, 4.0, 5.0):
                self.spindle = f"M{int(m)}"
            elif m in (7.0, 8.0, 9.0):
                self.coolant = f"M{int(m)}"
            elif m in (82.0, 83.0):
                self.extruder_mode = f"M{int(m)}"
            elif m in (104.0, 109.0) and "S" in vals:
                self.hotend = vals["S"]
            elif m in (140.0, 190.0) and "S" in vals:
                self.bed = vals["S"]
            elif m == 106.0:
                self.fan = vals.get("S", 255.0)
            elif m == 107.0:
                self.fan = 0.0
        if "F" in vals:
            self.feed = vals["F"]
        if "S" in vals and not any(m in (104.0, 109.0, 140.0, 190.0, 106.0) for m in ms):
            self.spindle_speed = vals["S"]
        if 43.1 in gs and "Z" in vals:          # GRBL's tool-length offset: the work Z shifts
            self.tool_offset = vals["Z"] * self.mm_per_unit
        if 49.0 in gs:
            self.tool_offset = None
        self._move(line, gs, ms, vals)

    def _move(self, line: Line, gs: list[float], ms: list[float], vals: dict[str, float]) -> None:
        """Where the line leaves the tool (non-modal commands first, then the modal motion)."""
        axes = [ax for ax, k in enumerate("XYZ") if k in vals]
        mm = self.mm_per_unit
        if 92.0 in gs:                          # G92: the current position is declared
            if "E" in vals or not axes:
                self.e = vals.get("E", 0.0)     # printers reset E all the time: that's fine
            if not axes:
                return
            self.unsafe = self.unsafe or f"line {line.number}: {line.text} changes coordinates"
            for ax in axes:
                self.pos[ax] = vals["XYZ"[ax]] * mm
            return
        if 10.0 in gs and "L" in vals:          # G10 L2/L20 (Marlin's bare G10 is a retract)
            if vals["L"] == 20.0:
                self.unsafe = self.unsafe or f"line {line.number}: {line.text} changes coordinates"
            self.pos = [None, None, None]
            return
        if 92.1 in gs or any(38.0 <= g < 39.0 for g in gs):
            self.pos = [None, None, None]       # offsets gone; a probe stops where it touches
            return
        if any(g in (28.0, 30.0, 53.0) for g in gs):
            for ax in axes or range(3):         # machine-frame moves, homing: not in work terms
                self.pos[ax] = None
            return
        if any(g in (4.0, 10.0, 28.1, 30.1) for g in gs) or self.motion == "G80":
            return
        if self.protocol == "marlin" and any(g in _MARLIN_MOVES for g in gs):
            self.pos = [None, None, None]       # probing, cleaning, parking, restoring: the
            return                              # nozzle goes where it needs, Z included
        modal = _MODAL_G if self.protocol == "grbl" else _MODAL_G - {61.0}
        if any(g not in modal for g in gs):     # G43.1 Z-0.2: not a move to those numbers,
            for ax in axes:                     # but the tool may have gone anywhere on
                self.pos[ax] = None             # those axes (Marlin's G10/G11/G60 do not move)
            return
        if any(m not in _MOTION_SAFE_M for m in ms) and not any(g in MOTION_G for g in gs):
            return                              # M201 X4000, M206 X10: settings, not moves
        if self.motion.startswith("G38"):
            for ax in axes:
                self.pos[ax] = None             # another probe: it stops where it touches
            return
        for ax in axes:
            v = vals["XYZ"[ax]] * mm
            cur = self.pos[ax]
            self.pos[ax] = (None if cur is None else cur + v) if self.distance == "G91" else v
        if "E" in vals and self.extruder_mode == "M82":
            self.e = vals["E"]


# G-codes that leave axis words to the modal motion (which then moves to them), and M-codes
# GRBL runs beside a move (`X10 Y10 M8`); an M-code outside these with axis words is a setting
_MODAL_G = MOTION_G | {17.0, 18.0, 19.0, 20.0, 21.0, 40.0, 49.0, 54.0, 55.0, 56.0, 57.0, 58.0,
                       59.0, 61.0, 90.0, 91.0, 93.0, 94.0}
_MOTION_SAFE_M = {0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 8.0, 9.0, 30.0, 56.0}
# Marlin's G-codes that move the nozzle on their own (probe, clean, park, level, calibrate,
# restore a saved position), with or without axis words
_MARLIN_MOVES = {12.0, 26.0, 27.0, 29.0, 34.0, 35.0, 42.0, 61.0, 76.0, 425.0}


def modal_state_at(program: GcodeFile, file_line: int) -> ModalState:
    """The controller's state after file line `file_line` ran (lines after it not yet)."""
    st = ModalState(protocol=program.protocol)
    for ln in program.lines:
        if ln.number > file_line:
            break
        st.feed_line(ln)
    return st
