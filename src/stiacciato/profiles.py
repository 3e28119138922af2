"""Machine profiles (profiles.d/*.toml in the package) -> frozen `Profile`: what the machine is and its limits.

Profiles sit at the top of the package, not inside one stage, because the relief (size, tactile
limits), fabrication (nozzle, tools) and sending (protocol, baud) stages each read their part.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import StiacciatoError
from .files import read_text

PROFILES_DIR = Path(__file__).resolve().parent / "profiles.d"   # shipped in the package
DEFAULT_PROFILE = "prusa-mk4"
DEFAULT_MIN_RELIEF_MM = 0.4  # the paper, section 2.7
DEFAULT_MAX_SPAN_MM = 600.0  # see README: two hands spread over a relief held at the chest
DEFAULT_FDM_MARGIN_MM = 8.0  # a skirt 3 mm out plus its line, and a purge line at the edge
DEFAULT_SPINUP_S = 3.0       # dwell after M3 for the spindle to reach speed (a VFD: 5-10 s)
MIN_CUT_MM = 0.05            # the finest step-down or step-over taken: finer is a typo
MAX_SPINUP_S = 60.0         # a slow VFD takes 10 s; beyond a minute the figure was milliseconds
MAX_SPINDLE_RPM = 100_000.0  # beyond the fastest air-bearing spindles

KINDS = ("fdm", "cnc", "mesh")
# the protocol each kind speaks without a [serial] table (a mesh profile is export only)
KIND_PROTOCOL = {"fdm": "marlin", "cnc": "grbl"}
TOOL_SHAPES = ("flat", "ball", "v")


@dataclass(frozen=True)
class Tool:
    name: str
    shape: str                 # flat | ball | v
    diameter_mm: float
    angle_deg: float           # included angle, V tools only (0 otherwise)
    flute_length_mm: float     # reach: deepest cut below the stock top this tool can make
    stepdown_mm: float
    stepover_mm: float
    feed_mm_min: float
    plunge_mm_min: float
    spindle_rpm: float
    role: str                  # rough | finish


@dataclass(frozen=True)
class Fdm:
    nozzle_mm: float
    layer_height_mm: float
    slicer_config: Path | None  # PrusaSlicer .ini kept beside the profile
    slicer_path: str | None = None  # PrusaSlicer executable (else $STIACCIATO_PRUSA_SLICER, PATH)
    margin_mm: float = DEFAULT_FDM_MARGIN_MM  # kept free on each side: skirt and purge line


@dataclass(frozen=True)
class Cnc:
    safe_z_mm: float
    stock_thickness_mm: float
    tools: tuple[Tool, ...]
    tolerance_mm: float = 0.05  # path simplification and the simulated cut's gouge limit
    spinup_s: float = DEFAULT_SPINUP_S


@dataclass(frozen=True)
class Serial:
    protocol: str              # grbl | marlin
    baud: int = 115200
    rx_buffer: int = 128       # GRBL character-counting buffer
    dtr: bool = True           # toggle DTR on open (resets many boards)


@dataclass(frozen=True)
class Profile:
    name: str
    kind: str                  # fdm | cnc | mesh
    description: str
    work_area_mm: tuple[float, float, float]   # x, y, z
    min_relief_mm: float
    max_span_mm: float
    fdm: Fdm | None = None
    cnc: Cnc | None = None
    serial: Serial | None = None
    source: Path | None = field(default=None, compare=False)
    values: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def part_area_mm(self) -> tuple[float, float]:
        """Where the part itself may lie (x, y): the work area, less the FDM margin on each
        side, so that neither the skirt nor the start G-code's purge line falls off the bed
        or under the part when the default size fills the bed."""
        m = self.fdm.margin_mm if self.fdm is not None else 0.0
        return self.work_area_mm[0] - 2 * m, self.work_area_mm[1] - 2 * m

    @property
    def tactile_min_mm(self) -> float:
        """Smallest step a hand must feel; for FDM it must also span two layers (issue 3)."""
        if self.fdm is not None:
            return max(self.min_relief_mm, 2.0 * self.fdm.layer_height_mm)
        return self.min_relief_mm


_TOP_KEYS = {"name", "kind", "description", "work_area_mm", "min_relief_mm", "max_span_mm",
             "fdm", "cnc", "serial"}
_FDM_KEYS = {"nozzle_mm", "layer_height_mm", "slicer_config", "slicer_path",
             "margin_mm"}
_CNC_KEYS = {"safe_z_mm", "stock_thickness_mm", "tools", "tolerance_mm", "spinup_s"}
_TOOL_KEYS = {"name", "shape", "diameter_mm", "angle_deg", "flute_length_mm", "stepdown_mm",
              "stepover_mm", "feed_mm_min", "plunge_mm_min", "spindle_rpm", "role"}
_SERIAL_KEYS = {"protocol", "baud", "rx_buffer", "dtr"}


def available() -> list[Path]:
    return sorted(PROFILES_DIR.glob("*.toml"))


def resolve(name_or_path: str | Path, base: Path | None = None) -> Path:
    """A profile name from profiles.d/, or a path: relative to `base` (the job folder, for a job's
    own `profile =`), else to the working folder (a `--profile` typed in it); never both, so
    that what a job builds with does not depend on where it is built from."""
    text = str(name_or_path)
    candidates = []
    if text.endswith(".toml") or "/" in text:
        p = Path(text)
        candidates.append(p if p.is_absolute() or base is None else base / p)
    candidates.append(PROFILES_DIR / f"{text}.toml")
    for c in candidates:
        if c.is_file():
            return c
    for c in candidates[:-1]:
        if c.is_dir():
            raise StiacciatoError("is a folder, not a profile .toml file", file=c)
        raise StiacciatoError("no such profile file (a name from `stiacciato profiles`, or a "
                              "path to a .toml)", file=c)
    from .job.names import did_you_mean

    known = [p.stem for p in available()]
    raise StiacciatoError(f"no profile '{text}'{did_you_mean(text, known)} (known: "
                          f"{', '.join(known)})")


def load(name_or_path: str | Path, base: Path | None = None) -> Profile:
    path = resolve(name_or_path, base)
    text = read_text(path, kind="a profile is a TOML file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise StiacciatoError(f"malformed TOML: {err}", file=path) from None
    return parse(data, path)


def parse(data: dict[str, Any], path: Path) -> Profile:
    def fail(msg: str) -> StiacciatoError:
        return StiacciatoError(msg, file=path)

    _strict(data, _TOP_KEYS, "", fail)
    kind = _get(data, "kind", str, fail)
    if kind not in KINDS:
        raise fail(f"kind must be one of {', '.join(KINDS)}, not '{kind}'")
    area = data.get("work_area_mm")
    if not (isinstance(area, list) and len(area) == 3 and all(_num(a) and a > 0 for a in area)):
        raise fail("work_area_mm must be three positive numbers [x, y, z]")
    min_relief = _pos(data.get("min_relief_mm", DEFAULT_MIN_RELIEF_MM), "min_relief_mm", fail)
    span = _pos(data.get("max_span_mm", DEFAULT_MAX_SPAN_MM), "max_span_mm", fail)

    fdm = cnc = serial = None
    if "fdm" in data:
        t = data["fdm"]
        _strict(t, _FDM_KEYS, "fdm.", fail)
        nozzle = _pos(_get(t, "nozzle_mm", (int, float), fail), "fdm.nozzle_mm", fail)
        layer = _pos(_get(t, "layer_height_mm", (int, float), fail), "fdm.layer_height_mm", fail)
        if layer > nozzle:
            raise fail(f"fdm.layer_height_mm {layer} is thicker than the nozzle ({nozzle} mm)")
        cfg = t.get("slicer_config")
        cfg_path = (path.parent / cfg) if cfg else None
        if cfg_path is not None and not cfg_path.is_file():
            raise fail(f"fdm.slicer_config '{cfg}' not found beside the profile")
        exe = t.get("slicer_path")
        if exe is not None and not isinstance(exe, str):
            raise fail("fdm.slicer_path must be a string (the PrusaSlicer executable)")
        margin = t.get("margin_mm", DEFAULT_FDM_MARGIN_MM)
        if not _num(margin) or not 0 <= margin < min(area[:2]) / 4:
            raise fail(f"'fdm.margin_mm' must be a number from 0 to a quarter of the bed's "
                       f"smaller side, not {margin!r}")
        fdm = Fdm(float(nozzle), float(layer), cfg_path, exe,  # type: ignore[arg-type]
                  float(margin))
    if "cnc" in data:
        t = data["cnc"]
        _strict(t, _CNC_KEYS, "cnc.", fail)
        tools = []
        for i, tool in enumerate(t.get("tools", [])):
            tools.append(_tool(tool, i, fail))
        if not tools:
            raise fail("cnc.tools must list at least one tool")
        stock = _pos(_get(t, "stock_thickness_mm", (int, float), fail), "cnc.stock_thickness_mm", fail)
        spinup = _pos(t.get("spinup_s", DEFAULT_SPINUP_S), "cnc.spinup_s", fail)
        if spinup > MAX_SPINUP_S:   # 3000 meant as ms: a 50-minute G4 P3000 after every M3
            raise fail(f"cnc.spinup_s {spinup:g} s is over {MAX_SPINUP_S:g} s: a spindle is at "
                       "speed in seconds (a VFD in 5-10); milliseconds meant?")
        cnc = Cnc(
            safe_z_mm=_pos(_get(t, "safe_z_mm", (int, float), fail), "cnc.safe_z_mm", fail),
            stock_thickness_mm=stock,
            tools=tuple(tools),
            tolerance_mm=_pos(t.get("tolerance_mm", 0.05), "cnc.tolerance_mm", fail),
            spinup_s=spinup,
        )
    if "serial" in data:
        t = data["serial"]
        _strict(t, _SERIAL_KEYS, "serial.", fail)
        proto = _get(t, "protocol", str, fail)
        if proto not in ("grbl", "marlin"):
            raise fail(f"serial.protocol must be grbl or marlin, not '{proto}'")
        baud = t.get("baud", 115200)
        rx = t.get("rx_buffer", 128)
        if not (isinstance(baud, int) and baud > 0) or not (isinstance(rx, int) and rx > 0):
            raise fail("serial.baud and serial.rx_buffer must be positive whole numbers")
        serial = Serial(proto, baud, rx, bool(t.get("dtr", True)))
    if kind == "fdm" and fdm is None:
        raise fail("an fdm profile needs an [fdm] table (nozzle_mm, layer_height_mm)")
    if kind == "cnc" and cnc is None:
        raise fail("a cnc profile needs a [cnc] table (safe_z_mm, stock_thickness_mm, tools)")
    return Profile(
        name=str(data.get("name", path.stem)),
        kind=kind,
        description=str(data.get("description", "")),
        work_area_mm=tuple(float(a) for a in area),  # type: ignore[arg-type]
        min_relief_mm=float(min_relief),
        max_span_mm=float(span),
        fdm=fdm,
        cnc=cnc,
        serial=serial,
        source=path,
        values=data,
    )


def _tool(t: Any, i: int, fail) -> Tool:
    where = f"cnc.tools[{i}]"
    if not isinstance(t, dict):
        raise fail(f"{where} must be a table")
    _strict(t, _TOOL_KEYS, where + ".", fail)
    shape = _get(t, "shape", str, fail)
    if shape not in TOOL_SHAPES:
        raise fail(f"{where}.shape must be one of {', '.join(TOOL_SHAPES)}, not '{shape}'")
    angle = float(t.get("angle_deg", 0.0))
    if shape == "v" and not 0 < angle < 180:
        raise fail(f"{where}.angle_deg must be between 0 and 180 for a V tool")
    role = t.get("role", "finish")
    if role not in ("rough", "finish"):
        raise fail(f"{where}.role must be rough or finish")
    vals = {}
    for key in ("diameter_mm", "flute_length_mm", "stepdown_mm", "stepover_mm", "feed_mm_min",
                "plunge_mm_min", "spindle_rpm"):
        vals[key] = float(_pos(_get(t, key, (int, float), fail), f"{where}.{key}", fail))
    for key, lo, hi in (("stepdown_mm", MIN_CUT_MM, None), ("stepover_mm", MIN_CUT_MM, None),
                        ("spindle_rpm", None, MAX_SPINDLE_RPM)):
        if lo is not None and vals[key] < lo:
            raise fail(f"{where}.{key} {vals[key]:g} is below {lo:g} mm: a typo, and a toolpath "
                       "that would run for days")
        if hi is not None and vals[key] > hi:
            raise fail(f"{where}.{key} {vals[key]:g} is beyond any spindle ({hi:g} rpm)")
    if vals["stepover_mm"] > vals["diameter_mm"]:
        raise fail(f"{where}.stepover_mm ({vals['stepover_mm']:g}) is wider than the tool "
                   f"({vals['diameter_mm']:g} mm): it would leave ridges standing between passes")
    if vals["stepdown_mm"] > vals["flute_length_mm"]:
        raise fail(f"{where}.stepdown_mm ({vals['stepdown_mm']:g}) is deeper than the flutes "
                   f"({vals['flute_length_mm']:g} mm): the shank would rub")
    if vals["plunge_mm_min"] > vals["feed_mm_min"]:
        raise fail(f"{where}.plunge_mm_min ({vals['plunge_mm_min']:g}) is faster than the cutting "
                   f"feed ({vals['feed_mm_min']:g}): a plunge is the heaviest cut, not the lightest")
    return Tool(name=str(t.get("name", f"T{i + 1}")), shape=shape, angle_deg=angle, role=role, **vals)


def _strict(table: Any, allowed: set[str], prefix: str, fail) -> None:
    if not isinstance(table, dict):
        raise fail(f"{prefix.rstrip('.') or 'profile'} must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise fail(f"unknown key '{prefix}{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")


def _get(table: dict, key: str, kind, fail):
    if key not in table:
        raise fail(f"missing key '{key}'")
    value = table[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise fail(f"'{key}' has the wrong type ({type(value).__name__})")
    return value


def _num(v: Any) -> bool:
    """A finite number: TOML's inf passed, and min_relief_mm = inf was blamed on the job's depth."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _pos(v: Any, key: str, fail) -> float:
    if not _num(v) or not v > 0:
        raise fail(f"'{key}' must be a positive number, not {v!r}")
    return float(v)
