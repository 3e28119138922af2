"""The job's `[gcode]` table (and the `gcode` command's overrides) -> frozen `GcodeSettings`.

Keys (all optional; the command line's have the same names): direction (x | y | both),
stepover_mm, allowance_mm, finish_tool, rough_tool, rough (bool), split_tools (bool: one file
per tool, the default when tools change; false: one file, M0 pauses), simulate (bool),
rapid_mm_min. Unknown keys, wrong types and impossible values are refused naming job.toml, or
the option when the command line gave the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import StiacciatoError
from ..profiles import MIN_CUT_MM, Profile
from . import toolpath
from .info import DEFAULT_RAPID_MM_MIN

KEYS: dict[str, tuple[type, ...]] = {
    "direction": (str,), "stepover_mm": (int, float), "allowance_mm": (int, float),
    "finish_tool": (str,), "rough_tool": (str,), "rough": (bool,), "split_tools": (bool,),
    "simulate": (bool,), "rapid_mm_min": (int, float),
}


@dataclass(frozen=True)
class GcodeSettings:
    toolpath: toolpath.Settings = toolpath.Settings()
    split_tools: bool | None = None    # None: one file per tool when the tool changes
    simulate: bool = True              # prove the program by a simulated cut
    rapid_mm_min: float = DEFAULT_RAPID_MM_MIN   # for the time estimate
    # the keys the job and the command line gave, as given: the fingerprint's record (defaults
    # left out, as builds before this class recorded them, so their G-code stays up to date;
    # a key given at its default value is left out too)
    given: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


def parse(table: dict[str, Any] | None, options: dict[str, Any] | None = None,
          file: str | Path | None = None, profile: Profile | None = None) -> GcodeSettings:
    """[gcode] (named in errors by `file`) under `options` (the same keys, from the command line);
    tool names are checked against `profile`'s table when it is a CNC one."""
    table = dict(table or {})
    path = Path(file) if file is not None else None
    merged: dict[str, Any] = {}
    for source, where in ((table, path), (options or {}, None)):
        for key, value in source.items():
            if value is None:
                continue
            if key not in KEYS:
                raise StiacciatoError(f"unknown key 'gcode.{key}' (allowed: "
                                      f"{', '.join(sorted(KEYS))})", file=where)
            ok = isinstance(value, KEYS[key]) and (bool in KEYS[key] or not isinstance(value, bool))
            if not ok:
                raise StiacciatoError(f"'gcode.{key}' has the wrong type "
                                      f"({type(value).__name__})", file=where)
            _check_value(key, value, where)
            merged[key] = value
    if profile is not None and profile.cnc is not None:    # other kinds use no tools
        named_in_table = any(k in table for k in ("finish_tool", "rough_tool"))
        toolpath.check_tool_names(profile.cnc, [merged.get(k) for k in ("finish_tool",
                                                                      "rough_tool")],
                                  profile.name, path if named_in_table else None)
    base = toolpath.Settings()
    tp = toolpath.Settings(
        direction=merged.get("direction", base.direction),
        allowance_mm=float(merged.get("allowance_mm", base.allowance_mm)),
        stepover_mm=float(merged["stepover_mm"]) if "stepover_mm" in merged else None,
        finish_tool=merged.get("finish_tool"), rough_tool=merged.get("rough_tool"),
        rough=bool(merged.get("rough", base.rough)))
    # a key given at its default (`--direction x`, `allowance_mm = 0.3`) makes the same G-code
    # as no key: left out of the record, it does not rebuild the stage (split_tools and the
    # tool names are kept: what they default to depends on the profile's tools)
    defaults = {"direction": base.direction, "allowance_mm": base.allowance_mm,
                "rough": base.rough, "simulate": True, "rapid_mm_min": DEFAULT_RAPID_MM_MIN}
    given = {k: v for k, v in merged.items() if not (k in defaults and v == defaults[k])}
    return GcodeSettings(tp, merged.get("split_tools"), bool(merged.get("simulate", True)),
                         float(merged.get("rapid_mm_min", DEFAULT_RAPID_MM_MIN)), given)


_OPTION_NAMES = {"stepover_mm": "--stepover", "allowance_mm": "--allowance",
                 "direction": "--direction"}


def _check_value(key: str, value: Any, where: Path | None) -> None:
    """Impossible values are refused where they are read, naming job.toml or the option."""
    name = f"gcode.{key}" if where is not None else _OPTION_NAMES.get(key, key)
    problem = None
    if key == "direction" and value not in toolpath.DIRECTIONS:
        problem = f"must be one of {', '.join(toolpath.DIRECTIONS)}, not {value!r}"
    elif key in ("stepover_mm", "rapid_mm_min") and not (math.isfinite(value) and value > 0):
        problem = f"must be a positive number, not {value!r}"
    elif key == "stepover_mm" and value < MIN_CUT_MM:
        problem = (f"{value:g} is below {MIN_CUT_MM:g} mm: finer than any scallop a hand feels, "
                   "and a toolpath that would run for days (a typo for 0.1?)")
    elif key == "allowance_mm" and not (math.isfinite(value) and value >= 0):
        problem = f"must be zero or more, not {value!r}"
    elif key in ("finish_tool", "rough_tool") and not value:
        problem = "must name a tool of the profile"
    if problem:
        raise StiacciatoError(f"{name} {problem}", file=where)
