"""Emulated controllers on a pseudo-terminal: GRBL 1.1 and Marlin 2.x, with fault injection.

`sim://grbl?speed=50&garble_line=12` builds one from a URL (see `make_device`); `check_options`
refuses a bad option before anything starts, since inside the device thread it would only show
as a traceback and a controller that "stopped answering".
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from ...errors import StiacciatoError
from ...job.names import did_you_mean
from .base import Emulator, Faults
from .grbl import GrblEmulator
from .marlin import MarlinEmulator

__all__ = ["DEFAULT_SIM_SPEED", "Emulator", "Faults", "GrblEmulator", "MarlinEmulator",
           "OPTIONS", "check_options", "make_device"]

DEFAULT_SIM_SPEED = 50.0  # a dry run should not take as long as the job (the README says so)

_BOTH = ("grbl", "marlin")
# option -> (the emulators that take it, what its value is)
OPTIONS: dict[str, tuple[tuple[str, ...], str]] = {
    "speed": (_BOTH, "speed"),             # times real time
    "baud": (_BOTH, "count"),              # the wire's byte rate (none: instant)
    "latency_s": (_BOTH, "seconds"),       # one-way delay on the wire
    "rx_buffer": (("grbl",), "count"),     # GRBL's serial receive ring, bytes
    "garble_line": (_BOTH, "count"),
    "drop_line": (_BOTH, "count"),
    "stray_ok_after": (_BOTH, "count"),
    "reset_after": (_BOTH, "count"),
    "vanish_after": (_BOTH, "count"),
    "nul_before_ok": (_BOTH, "count"),
    "drop_ok": (_BOTH, "count"),
    "wait_s": (("marlin",), "seconds"),    # Marlin's NO_TIMEOUTS: `wait` when idle that long
    "temps_on_ok": (("marlin",), "flag"),  # 0: M105's temperatures before a bare `ok`
    "alarm_after": (("grbl",), "count"),
    "alarm_lost": (("grbl",), "flag"),
    "alarm_code": (("grbl",), "count"),    # alarm_after's ALARM:N (1 and 2 answer nothing)
    "stale_status_ack": (("grbl",), "count"),
    "always_garble_n": (("marlin",), "count"),
    "lcd_cancel_after": (("marlin",), "count"),
    "lcd_pause_after": (("marlin",), "count"),
    "firmware_pause_after": (("marlin",), "count"),   # //action:paused, then resumed
    "resumed_lost": (("marlin",), "flag"),            # ... that resumed lost on the wire
    "disconnect_after": (("marlin",), "count"),       # //action:disconnect
    "poweroff_after": (("marlin",), "count"),         # //action:poweroff (killed)
    "no_ok_after_resend": (("marlin",), "flag"),
    "resume_continue": (("marlin",), "flag"),   # 0: a Marlin without M0/M1 (no display, no
                                                # EMERGENCY_PARSER)
    "hold_lost": (("grbl",), "flag"),      # every `!` lost on the wire
    "door_after": (("grbl",), "count"),    # the safety door opens (Door:2, then 1)
    "door_close_s": (("grbl",), "seconds"),   # ... and closes that much later (Door:0)
    "park_s": (("grbl",), "seconds"),      # how long parking (and restoring from it) moves
    "decel_s": (("grbl",), "seconds"),     # how long a feed hold decelerates (Hold:1)
    "probe_z": (("grbl",), "mm"),          # machine Z of a touch plate's top (G38.2 meets it)
    # 0: a board that keeps power and position when the port opens (stty -hupcl), without
    # which a printer's --resume can never be rehearsed: every connection restarts the board
    "reset_on_open": (_BOTH, "flag"),
}


def check_options(kind: str, raw: dict[str, str]) -> dict[str, float]:
    """sim:// options as typed values, or a one-line StiacciatoError naming the bad one."""
    out: dict[str, float] = {}
    for key, text in raw.items():
        spec = OPTIONS.get(key)
        if spec is None:
            mine = [k for k, (kinds, _) in OPTIONS.items() if kind in kinds]
            raise StiacciatoError(f"unknown emulator option '{key}' for sim://{kind}"
                                  f"{did_you_mean(key, mine)} (options: {', '.join(mine)})")
        kinds, what = spec
        if kind not in kinds:
            raise StiacciatoError(f"emulator option '{key}' is for sim://{kinds[0]}, "
                                  f"not sim://{kind}")
        out[key] = _value(key, text, what)
    return out


_FLAG = {"": True, "1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


def _value(key: str, text: str, what: str) -> float:
    """One option's value, checked for what it means (a count, seconds, the speed, a flag)."""
    if what == "flag":
        if text.strip().lower() not in _FLAG:
            raise StiacciatoError(f"emulator option {key}={text}: give {key}=1 or {key}=0")
        return _FLAG[text.strip().lower()]
    try:
        val = float(text)
    except ValueError:
        val = math.nan
    if what == "speed" and not (math.isfinite(val) and val > 0):
        raise StiacciatoError(f"emulator option speed={text} must be a number above 0: how many "
                              f"times faster than real time (1 = real time; "
                              f"{DEFAULT_SIM_SPEED:g} if not given)")
    if what == "mm" and not math.isfinite(val):
        raise StiacciatoError(f"emulator option {key}={text} must be a position in mm, like "
                              f"{key}=-30")
    if what == "seconds" and not (math.isfinite(val) and val >= 0):
        raise StiacciatoError(f"emulator option {key}={text} must be 0 or more seconds")
    if what == "count":
        if not (math.isfinite(val) and val >= 1 and val == int(val)):
            unit = {"rx_buffer": "bytes", "baud": "bits a second"}.get(key, "lines received")
            raise StiacciatoError(f"emulator option {key}={text} must be a whole number, 1 or "
                                  f"more ({unit})")
        return int(val)
    return val


def make_device(kind: str, opts: dict[str, Any]) -> Emulator:
    """An emulator from sim:// options (`OPTIONS`: speed, the wire, any Faults field), checked
    again here for callers that build one without a URL."""
    opts = check_options(kind, {k: str(v) for k, v in opts.items()})
    fault_names = {f.name for f in fields(Faults)}
    faults = Faults()
    kw: dict[str, Any] = {"speed": opts.get("speed", DEFAULT_SIM_SPEED)}
    for key, val in opts.items():
        if key in fault_names:
            setattr(faults, key, val)
        elif key != "speed":
            kw[key] = val
    kw["faults"] = faults
    return GrblEmulator(**kw) if kind == "grbl" else MarlinEmulator(**kw)
