"""Read any G-code file: line count, bounds, estimated time, and a slicer's own estimates.

The time is feed-rate arithmetic (no acceleration; arcs counted as chords): feed moves take length / F, rapids length /
`rapid_mm_min`, G4 dwells their P seconds. It is what the gcode-info command and the build
report show; PrusaSlicer's own estimate (which models acceleration) is read from its comments.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from ..errors import StiacciatoError
from ..files import read_bytes

DEFAULT_RAPID_MM_MIN = 3000.0
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_COMMENT = re.compile(r"\([^)]*\)|;.*$")
_PRUSA = {
    "estimated_time": re.compile(r";\s*estimated printing time \(normal mode\)\s*=\s*(.+)"),
    "filament_mm": re.compile(r";\s*filament used \[mm\]\s*=\s*([\d.]+)"),
    "filament_cm3": re.compile(r";\s*filament used \[cm3\]\s*=\s*([\d.]+)"),
    "filament_g": re.compile(r";\s*(?:total )?filament used \[g\]\s*=\s*([\d.]+)"),
}


def parse_duration(text: str) -> float:
    """PrusaSlicer's "1d 2h 3m 4s" as seconds."""
    units = {"d": 86400, "h": 3600, "m": 60, "s": 1}
    return float(sum(int(n) * units[u] for n, u in re.findall(r"(\d+)\s*([dhms])", text)))


def info(path: str | Path, rapid_mm_min: float = DEFAULT_RAPID_MM_MIN) -> dict[str, Any]:
    """Lines, bounds (of positions the program reaches), path lengths and estimated time."""
    path = Path(path)
    if not (isinstance(rapid_mm_min, (int, float)) and math.isfinite(rapid_mm_min)
            and rapid_mm_min > 0):
        raise StiacciatoError(f"the rapid rate (--rapid) must be a positive number of "
                              f"mm/min, not {rapid_mm_min!r}")
    data = read_bytes(path, what="a G-code file", missing="no such G-code file")
    if b"\0" in data:
        raise StiacciatoError("binary data, not G-code (a text file of commands)", file=path,
                              line=data[: data.index(b"\0")].count(b"\n") + 1)
    text = data.decode("utf-8", errors="replace")
    if not text.strip():
        raise StiacciatoError("the file is empty: no G-code in it", file=path)
    if not _COMMAND_LINE.search(text):       # job.toml, a LabelMe file: text, but no program
        raise StiacciatoError("no line starts with a G or M command: this is not G-code",
                              file=path)
    return parse(text, rapid_mm_min)


_COMMAND_LINE = re.compile(r"^[ \t]*(?:N\d+[ \t]*)?[GgMm]\d", re.M)


def parse(text: str, rapid_mm_min: float = DEFAULT_RAPID_MM_MIN) -> dict[str, Any]:
    pos = {"X": 0.0, "Y": 0.0, "Z": 0.0}
    lo = {a: math.inf for a in "XYZ"}
    hi = {a: -math.inf for a in "XYZ"}
    absolute, scale, motion, feed = True, 1.0, 0, 0.0
    feed_len = rapid_len = feed_time = rapid_time = dwell = 0.0
    lines = moves = pauses = layers = 0
    marlin = False
    slicer: dict[str, Any] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        lines += 1
        if ";" in line or "(" in line:
            if line.startswith(";"):
                if line.startswith(";LAYER_CHANGE"):
                    layers += 1
                elif "used" in line or "estimated" in line:
                    for key, rx in _PRUSA.items():
                        m = rx.match(line)
                        if m and key not in slicer:
                            slicer[key] = (parse_duration(m.group(1)) if key == "estimated_time"
                                           else float(m.group(1)))
                continue
            line = _COMMENT.sub("", line)
        words = _WORD.findall(line)
        if not words:
            continue
        target: dict[str, float] = {}
        gs: list[float] = []
        ms: list[float] = []
        p_word = None
        for letter, value in words:
            letter = letter.upper()
            v = float(value)
            if letter == "G":
                gs.append(v)
            elif letter == "M":
                ms.append(v)
            elif letter in "XYZ":
                target[letter] = v
            elif letter == "F":
                feed = v * scale
            elif letter == "P":
                p_word = v
            elif letter == "E":
                marlin = True
        g92 = False
        for g in gs:
            if g in (0, 1, 2, 3):
                motion = int(g)
            elif g == 90:
                absolute = True
            elif g == 91:
                absolute = False
            elif g == 20:
                scale = 25.4
            elif g == 21:
                scale = 1.0
            elif g == 4 and p_word is not None:
                dwell += p_word / 1000.0 if marlin else p_word  # Marlin: ms, GRBL: s
            elif g == 92:
                g92 = True
            elif g == 28:
                target = {}
                for a in "XYZ":
                    pos[a] = 0.0
        if any(m in (104, 109, 140, 190) for m in ms):
            marlin = True
        if any(m in (0, 1) for m in ms):
            pauses += 1
        if not target:
            continue
        new = dict(pos)
        for a, v in target.items():
            new[a] = v * scale if absolute else pos[a] + v * scale
        if g92:
            pos = new
            continue
        d = math.dist((pos["X"], pos["Y"], pos["Z"]), (new["X"], new["Y"], new["Z"]))
        moves += 1
        if motion == 0:
            rapid_len += d
            rapid_time += d / rapid_mm_min * 60.0
        else:
            feed_len += d
            if feed > 0:
                feed_time += d / feed * 60.0
        pos = new
        for a in "XYZ":
            if pos[a] < lo[a]:
                lo[a] = pos[a]
            if pos[a] > hi[a]:
                hi[a] = pos[a]
    bounds = {a: [round(lo[a], 3), round(hi[a], 3)] for a in "XYZ" if lo[a] <= hi[a]}
    out: dict[str, Any] = {
        "lines": lines,
        "moves": moves,
        "bounds_mm": bounds,
        "feed_length_mm": round(feed_len, 1),
        "rapid_length_mm": round(rapid_len, 1),
        "estimated_time_s": round(feed_time + rapid_time + dwell, 1),
        "rapid_mm_min": rapid_mm_min,
        "pauses": pauses,
    }
    if layers:
        out["layers"] = layers
    if slicer:
        out["slicer"] = slicer
    return out


def hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h {s % 3600 // 60:02d}m {s % 60:02d}s"
