"""The job's `[relief]` table (and CLI overrides) -> frozen `ReliefSettings`, strictly checked.

Every key is optional; unknown keys and impossible values are errors naming job.toml, because a
silently ignored typo (`dept_mm`) would build a relief the user did not ask for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import StiacciatoError

OPERATORS = ("linear", "stiacciato", "gradient")
DEFAULT_DEPTH_MM = 10.0   # relief above the base: deep enough for 25 perceivable 0.4 mm steps
DEFAULT_BASE_MM = 3.0     # a flat back that does not warp (FDM) or break (CNC, 20 mm stock)

_KEYS = {"width_mm", "height_mm", "depth_mm", "base_mm", "operator", "lift", "stiacciato",
         "gradient"}
_STIACCIATO_KEYS = {"foreground", "compression"}
_GRADIENT_KEYS = {"alpha"}
# CLI override name -> [relief] key (ctx.options; None means "not given")
OPTION_KEYS = ("width_mm", "height_mm", "depth_mm", "base_mm", "operator", "lift")


@dataclass(frozen=True)
class Stiacciato:
    """Paper section 2.7: G >= foreground keeps its depth, G < foreground is divided by compression."""

    foreground: float = 0.5
    compression: float = 4.0


@dataclass(frozen=True)
class Gradient:
    """Weyrich et al. 2007: gradient magnitudes g (G per image size) become log(1 + alpha g)/alpha."""

    alpha: float = 0.1


@dataclass(frozen=True)
class ReliefSettings:
    width_mm: float | None = None     # None: the largest that fits work area and max span
    height_mm: float | None = None
    depth_mm: float = DEFAULT_DEPTH_MM
    base_mm: float = DEFAULT_BASE_MM
    operator: str = "stiacciato"
    lift: bool = True                 # lift regions to meet the tactile minimum (else fail)
    stiacciato: Stiacciato = Stiacciato()
    gradient: Gradient = Gradient()


def parse(table: dict[str, Any] | None, options: dict[str, Any] | None = None,
          file: str | Path | None = None) -> ReliefSettings:
    """Validate `[relief]` (job.toml) and apply CLI overrides (`options`, None = not given)."""
    table = dict(table or {})

    def fail(msg: str) -> StiacciatoError:
        return StiacciatoError(f"[relief] {msg}", file=file)

    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise fail(f"unknown key '{unknown[0]}' (allowed: {', '.join(sorted(_KEYS))})")
    for key in OPTION_KEYS:
        value = (options or {}).get(key)
        if value is not None:
            table[key] = value
    if table.get("width_mm") is not None and table.get("height_mm") is not None:
        raise fail("give width_mm or height_mm, not both: the painting's aspect fixes the other")

    width = _opt_pos(table, "width_mm", fail)
    height = _opt_pos(table, "height_mm", fail)
    depth = _pos(table.get("depth_mm", DEFAULT_DEPTH_MM), "depth_mm", fail)
    base = _pos(table.get("base_mm", DEFAULT_BASE_MM), "base_mm", fail)
    operator = table.get("operator", "stiacciato")
    if operator not in OPERATORS:
        raise fail(f"operator must be one of {', '.join(OPERATORS)}, not {operator!r}")
    lift = table.get("lift", True)
    if not isinstance(lift, bool):
        raise fail(f"lift must be true or false, not {lift!r}")

    st = _sub(table, "stiacciato", _STIACCIATO_KEYS, fail)
    fg = _num(st.get("foreground", Stiacciato.foreground), "stiacciato.foreground", fail)
    if not 0.0 <= fg < 1.0:
        raise fail(f"stiacciato.foreground must be in [0, 1) (a grey level), not {fg}")
    comp = _num(st.get("compression", Stiacciato.compression), "stiacciato.compression", fail)
    if comp < 1.0:
        raise fail(f"stiacciato.compression must be >= 1 (1 = no compression), not {comp}")
    gr = _sub(table, "gradient", _GRADIENT_KEYS, fail)
    alpha = _pos(gr.get("alpha", Gradient.alpha), "gradient.alpha", fail)
    return ReliefSettings(width_mm=width, height_mm=height, depth_mm=depth, base_mm=base,
                          operator=operator, lift=lift, stiacciato=Stiacciato(fg, comp),
                          gradient=Gradient(alpha))


def _sub(table: dict[str, Any], key: str, allowed: set[str], fail) -> dict[str, Any]:
    sub = table.get(key, {})
    if not isinstance(sub, dict):
        raise fail(f"{key} must be a table, e.g. {key} = {{ ... }}")
    unknown = sorted(set(sub) - allowed)
    if unknown:
        raise fail(f"unknown key '{key}.{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")
    return sub


def _num(v: Any, key: str, fail) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise fail(f"{key} must be a number, not {v!r}")
    if not math.isfinite(v):
        raise fail(f"{key} must be a finite number, not {v!r}")
    return float(v)


def _pos(v: Any, key: str, fail) -> float:
    x = _num(v, key, fail)
    if not x > 0:
        raise fail(f"{key} must be positive, not {v!r}")
    return x


def _opt_pos(table: dict[str, Any], key: str, fail) -> float | None:
    v = table.get(key)
    return None if v is None else _pos(v, key, fail)
