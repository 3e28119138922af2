"""G-code for GRBL 1.1: the writer and the dialect's limits.

GRBL 1.1 keeps an 80-byte line buffer (so at most 79 characters before the newline), knows a
fixed set of G and M words (no G64 path blending, no M6 tool change), and reads "(...)"
comments. Tool changes are an M5 / retract / "(MSG,...)" / M0 pause, or one file per tool.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import StiacciatoError
from ..files import write_text
from ..gcode_words import COMMENT, GRBL_G, GRBL_LETTERS, GRBL_M, WORD
from ..profiles import DEFAULT_SPINUP_S
from .model import Pass, Toolpath

MAX_LINE = 79
_COMMENTS_ALL = re.compile(r"\([^)\n]*\)|;[^\n]*")
_LETTER = re.compile(r"[A-Z]")
_GWORD = re.compile(r"G\s*([-+]?\d+(?:\.\d+)?)")
_MWORD = re.compile(r"M\s*([-+]?\d+(?:\.\d+)?)")


def fmt(v: float) -> str:
    """A coordinate to 0.001 mm without trailing zeros ("12.5", "-0.012", "0")."""
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _comment(text: str) -> str:
    """A GRBL-safe comment: ASCII, no nested parentheses, within the line limit."""
    clean = "".join(ch if 32 <= ord(ch) < 127 and ch not in "()" else " " for ch in text)
    clean = " ".join(clean.split())
    return f"({clean[: MAX_LINE - 2]})"


def tool_label(p: Pass) -> str:
    """The tool as the operator reads it: its name, with size and shape unless the name says
    them already ("T2 3 mm ball nose", not "T2 3 mm ball nose 3 mm ball")."""
    t = p.tool
    shape = {"flat": "flat", "ball": "ball", "v": f"V{t.angle_deg:g}"}[t.shape]
    size = f"{t.diameter_mm:g} mm"
    if size in t.name and shape.lower() in t.name.lower():
        return t.name
    return f"{t.name} {size} {shape}"


def zero_hint(tp: Toolpath) -> str:
    """Where to zero the tool that follows roughing (short: it goes in a GRBL message): on
    the patch of stock top roughing left, else on the bed, the stock's thickness below Z0."""
    if tp.touch_off_mm is None:
        return f"no top left: bed is Z-{tp.stock_mm[2]:g}"
    x, y, _, z = tp.touch_off_mm
    if z == 0:
        return f"Z0 on the uncut top at X{x:g} Y{y:g}"
    return f"Z{z:g} on the floor at X{x:g} Y{y:g}"


def pass_lines(p: Pass, safe_z: float, clear_z: float) -> list[str]:
    """The moves of one pass: per run, rapid over the start, plunge at plunge feed, cut, retract.

    Moves that go down more steeply than 45 degrees (the vertical descents at walls) are fed at
    the plunge rate, the rest at the cutting feed.
    """
    t = p.tool
    feed, plunge = fmt(t.feed_mm_min), fmt(t.plunge_mm_min)
    lines: list[str] = []
    out = lines.append
    sz, cz = fmt(safe_z), fmt(clear_z)
    for run in p.runs:
        xs = [fmt(v) for v in run[:, 0]]
        ys = [fmt(v) for v in run[:, 1]]
        zs = [fmt(v) for v in run[:, 2]]
        d = np.diff(run, axis=0)
        steep = ((d[:, 2] < 0) & (-d[:, 2] > np.hypot(d[:, 0], d[:, 1]))).tolist()
        out(f"G0 X{xs[0]} Y{ys[0]}")
        out(f"G0 Z{cz}")
        out(f"G1 Z{zs[0]} F{plunge}")
        px, py, pz = xs[0], ys[0], zs[0]
        current = plunge
        for x, y, z, down in zip(xs[1:], ys[1:], zs[1:], steep):
            words = []
            if x != px:
                words.append("X" + x)
            if y != py:
                words.append("Y" + y)
            if z != pz:
                words.append("Z" + z)
            if not words:
                continue
            want = plunge if down else feed
            if want != current:
                words.append("F" + want)
                current = want
            out(" ".join(words))
            px, py, pz = x, y, z
        out(f"G0 Z{sz}")
    return lines


def program_lines(tp: Toolpath, passes: Iterable[Pass], title: str,
                  rpm_dwell_s: float = DEFAULT_SPINUP_S,
                  after_roughing: bool = False) -> list[str]:
    """A whole GRBL file for `passes`: header, each tool (M0 pause between), end with M30.

    `after_roughing`: the file's first tool follows another file's roughing, so it is zeroed on
    what roughing left of the stock top (`zero_hint`), not anywhere on it.
    """
    passes = list(passes)
    w, h, th = tp.stock_mm
    safe = tp.safe_z_mm
    clear = min(1.0, safe)
    tools = list(dict.fromkeys(tool_label(p) for p in passes))
    lines = [
        _comment(f"stiacciato {__version__}: {title}"),
        _comment(f"stock {w:g} x {h:g} x {th:g} mm; X0 Y0 lower left; Z0 stock top"),
        *(_comment(f"uses {t}") for t in tools),
        "G21 G90 G17 G94",
        "M5",
        f"G0 Z{fmt(safe)}",
    ]
    for k, p in enumerate(passes):
        lines.append(_comment(f"{p.role} with {tool_label(p)} along {p.direction.upper()}"))
        if k > 0 and p.tool == passes[k - 1].tool:
            lines.append(f"G0 Z{fmt(safe)}")   # the same tool, another direction: no pause
        else:
            if k > 0:
                lines += ["M5", f"G0 Z{fmt(safe)}", "G0 X0 Y0",
                          _message("Change to", tool_label(p), f"{zero_hint(tp)}; resume"),
                          *_touch_off_note(tp), "M0"]
            else:
                hint = zero_hint(tp) if after_roughing else "Z0 on the stock top"
                lines.append(_message("Load", tool_label(p), hint))
                if after_roughing:
                    lines += _touch_off_note(tp)
            lines.append(f"M3 S{fmt(p.tool.spindle_rpm)}")
            lines.append(f"G4 P{fmt(rpm_dwell_s)}")
        lines += pass_lines(p, safe, clear)
    lines += ["M5", f"G0 Z{fmt(safe)}", "G0 X0 Y0", "M30"]
    return lines


def _message(lead: str, name: str, tail: str) -> str:
    """A `(MSG,…)` whose instruction always fits GRBL's line: only the tool's name is shortened
    (a cut coordinate, `Y4` for `Y40.2`, would send the operator to the wrong place)."""
    room = MAX_LINE - len(f"(MSG,{lead} ; {tail})")
    if len(name) > room:
        name = name[: max(room - 1, 1)].rstrip() + "~"
    text = _comment(f"MSG,{lead} {name}; {tail}")
    assert text.endswith(f"{tail})"), text      # the tail is ours and short: never cut
    return text


def _touch_off_note(tp: Toolpath) -> list[str]:
    if tp.touch_off_mm is None:
        return []
    _, _, width, z = tp.touch_off_mm
    if z == 0:
        return [_comment(f"roughing left the stock top {width:g} mm wide there; the rest lies "
                         "lower")]
    return [_comment("no usable stock top is left: touch the tool off on the roughed floor"),
            _comment(f"there, {width:g} mm wide, and set its Z to {z:g}: G10 L20 P0 Z{z:g}"),
            _comment("with a feeler or paper, before this file runs: it cuts that floor lower")]


def check_grbl(lines: list[str]) -> None:
    """Refuse anything GRBL 1.1 would reject: long lines, unknown words (a bug if it fires).

    Checked over the whole text at once (C-speed regexes); the slow per-line pass only runs
    to name the line once something is wrong.
    """
    if lines and max(map(len, lines)) > MAX_LINE:
        n = next(i for i, line in enumerate(lines, 1) if len(line) > MAX_LINE)
        raise StiacciatoError(f"G-code line {n} is {len(lines[n - 1])} characters (GRBL takes 79)")
    code = _COMMENTS_ALL.sub("", "\n".join(lines)).upper()
    letters = set(_LETTER.findall(code))
    gs = {_num(v) for v in set(_GWORD.findall(code))}
    ms = {_num(v) for v in set(_MWORD.findall(code))}
    if letters <= GRBL_LETTERS and gs <= GRBL_G and ms <= GRBL_M:
        return
    for n, line in enumerate(lines, 1):
        for letter, value in WORD.findall(COMMENT.sub("", line)):
            letter = letter.upper()
            if letter not in GRBL_LETTERS:
                raise StiacciatoError(f"G-code line {n}: GRBL 1.1 has no '{letter}' word")
            if letter == "G" and _num(value) not in GRBL_G:
                raise StiacciatoError(f"G-code line {n}: GRBL 1.1 does not know G{value}")
            if letter == "M" and _num(value) not in GRBL_M:
                raise StiacciatoError(f"G-code line {n}: GRBL 1.1 does not know M{value}")
    raise StiacciatoError("G-code has a word GRBL 1.1 rejects")


def _num(value: str) -> str:
    v = float(value)
    return str(int(v)) if v == int(v) else f"{v:g}"


def write(tp: Toolpath, out_dir: Path, title: str, split_tools: bool | None = None,
          spinup_s: float = DEFAULT_SPINUP_S) -> list[Path]:
    """Write one relief-N-ROLE.gcode per tool, or relief.gcode when one tool does it all (or
    `split_tools` is False: one file, an M0 pause between tools).

    One file per tool is the default because GRBL cannot be re-zeroed at an M0: held there,
    it refuses jogging and runs nothing new until resumed, so a new tool could not be touched
    off. Consecutive passes with one tool (finishing along X then Y) stay together.
    """
    by_tool: list[list[Pass]] = []
    for p in tp.passes:
        if by_tool and by_tool[-1][-1].tool == p.tool:
            by_tool[-1].append(p)
        else:
            by_tool.append([p])
    split = len(by_tool) > 1 if split_tools is None else split_tools
    groups = by_tool if split else [list(tp.passes)]
    paths = []
    for k, group in enumerate(groups, 1):
        name = "relief.gcode" if len(groups) == 1 else f"relief-{k}-{group[-1].role}.gcode"
        lines = program_lines(tp, group, title, spinup_s,
                              after_roughing=k > 1 and any(p.role == "rough" for p in tp.passes))
        check_grbl(lines)
        path = out_dir / name
        write_text(path, "\n".join(lines) + "\n")
        paths.append(path)
    return paths
