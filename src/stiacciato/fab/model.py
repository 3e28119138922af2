"""What the gcode stage hands on: the toolpath it planned (CNC) and the program it wrote."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..profiles import Tool


@dataclass(frozen=True)
class Pass:
    """One tool's cuts. Each run is a plunge, a feed along `points` (k, 3) and a retract.

    Points are in work coordinates, mm: X0 Y0 at the relief's lower-left corner (the relief
    frame of relief/model.py), Z0 at the stock top, which is level with the relief's highest
    point; so Z is `relief z - z_top` and never positive. Coordinates are already rounded to
    the G-code's 0.001 mm, so the simulated cut sweeps exactly what the file says.
    """

    tool: Tool
    role: str                      # rough | rest (the finishing tool's step-downs) | finish
    direction: str                 # x | y (scan lines along X or along Y)
    runs: tuple[np.ndarray, ...]
    stepover_mm: float             # effective (a whole number of pixels, never above the asked)
    levels_mm: tuple[float, ...] = ()  # roughing: its step-down levels (work Z); rest: how
    # far below where the tool first meets the stock left (-1, -2, ...); empty when finishing


@dataclass(frozen=True)
class Toolpath:
    passes: tuple[Pass, ...]
    mm_per_px: float
    shape: tuple[int, int]         # relief rows, columns
    z_top_mm: float                # relief height at the stock top (work Z0)
    stock_mm: tuple[float, float, float]   # x, y, thickness
    safe_z_mm: float
    report: dict[str, Any] = field(default_factory=dict, compare=False)
    warnings: tuple[str, ...] = field(default=(), compare=False)   # what the operator must read
    # where the tool after roughing is zeroed: X, Y (work mm) of the widest flat patch roughing
    # leaves at a known height, its width and that height Z (0: the uncut stock top; else the
    # floor of roughing's last level); None without roughing or without such a patch
    touch_off_mm: tuple[float, float, float, float] | None = None
    # the finishing tool's lowest safe tips over the whole relief (work Z), as planned: the
    # simulated cut's reach is their sweep, and compensating again costs a 24 MP ball dilation
    finish_tips: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Program:
    """The G-code files written for the job's machine, and what they will take."""

    kind: str                      # fdm | cnc | none (mesh profiles make no G-code)
    files: tuple[Path, ...]
    report: dict[str, Any] = field(default_factory=dict, compare=False)
    toolpath: Toolpath | None = field(default=None, compare=False, repr=False)
