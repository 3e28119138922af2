"""Emulated controllers on a pseudo-terminal: GRBL 1.1 and Marlin 2.x, with fault injection.

`sim://grbl?speed=50&garble_line=12` builds one from a URL (see `make_device`).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from ...errors import StiacciatoError
from .base import Emulator, Faults
from .grbl import GrblEmulator
from .marlin import MarlinEmulator

__all__ = ["Emulator", "Faults", "GrblEmulator", "MarlinEmulator", "make_device"]

DEFAULT_SIM_SPEED = 50.0  # a dry run should not take as long as the job


def make_device(kind: str, opts: dict[str, float]) -> Emulator:
    """An emulator from sim:// options: speed, baud, latency_s, rx_buffer and any Faults field."""
    fault_names = {f.name for f in fields(Faults)}
    faults = Faults()
    kw: dict[str, Any] = {"speed": opts.get("speed", DEFAULT_SIM_SPEED)}
    for key, val in opts.items():
        if key in fault_names:
            setattr(faults, key, bool(val) if key == "no_ok_after_resend" else int(val))
        elif key == "baud":
            kw["baud"] = int(val)
        elif key == "latency_s":
            kw["latency_s"] = val
        elif key == "rx_buffer" and kind == "grbl":
            kw["rx_buffer"] = int(val)
        elif key != "speed":
            raise StiacciatoError(f"unknown emulator option '{key}'")
    kw["faults"] = faults
    return GrblEmulator(**kw) if kind == "grbl" else MarlinEmulator(**kw)
