"""Size, depth and base in millimetres (paper section 2.7: "scale the mesh so to obtain the
desired dimensions"), checked against the machine and the hands.

The part spans (columns - 1) x (rows - 1) sample pitches (see `Relief`): the first and last
samples sit on the edges, so a requested width is met exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import StiacciatoError
from ..profiles import Profile
from .settings import ReliefSettings


MIN_SIDE_MM = 10.0   # smaller than a fingertip: nothing left to explore (and absurd arrays)


@dataclass(frozen=True)
class Size:
    mm_per_px: float
    width_mm: float
    height_mm: float
    depth_mm: float
    base_mm: float
    limit: str            # what fixed the size: "width_mm", "height_mm", "work area x", ...

    @property
    def total_mm(self) -> float:
        return self.base_mm + self.depth_mm


def fit(shape: tuple[int, int], settings: ReliefSettings, profile: Profile,
        file: str | Path | None = None) -> Size:
    """The millimetre size of a (rows, columns) heightmap: as asked, else the largest that fits
    both the work area and max_span_mm with the aspect kept. Too big is an error saying by how
    much; so is a depth the machine cannot give or the hand cannot feel."""
    rows, cols = shape
    if rows < 2 or cols < 2:
        raise StiacciatoError(f"the heightmap is {cols} x {rows} samples; a relief needs 2 x 2",
                              file=file)
    span_x, span_y = cols - 1, rows - 1
    work_x, work_y, work_z = profile.work_area_mm
    name = profile.name
    limits = {
        f"{name} work area x ({work_x:g} mm)": work_x / span_x,
        f"{name} work area y ({work_y:g} mm)": work_y / span_y,
        f"max_span_mm ({profile.max_span_mm:g} mm)": profile.max_span_mm / max(span_x, span_y),
    }
    if settings.width_mm is not None:
        mm_per_px, limit = settings.width_mm / span_x, "width_mm"
    elif settings.height_mm is not None:
        mm_per_px, limit = settings.height_mm / span_y, "height_mm"
    else:
        limit = min(limits, key=limits.__getitem__)
        mm_per_px = limits[limit]
    width, height = span_x * mm_per_px, span_y * mm_per_px
    checks = [
        ("width", width, work_x, f"the {name} work area"),
        ("height", height, work_y, f"the {name} work area"),
        ("width", width, profile.max_span_mm, "max_span_mm (what two arms encompass)"),
        ("height", height, profile.max_span_mm, "max_span_mm (what two arms encompass)"),
    ]
    smaller = min(width, height)
    if smaller < MIN_SIDE_MM:
        raise StiacciatoError(
            f"[relief] the relief would be {width:.3g} x {height:.3g} mm: a side under "
            f"{MIN_SIDE_MM:g} mm is smaller than a fingertip; give a larger width_mm/height_mm",
            file=file)
    for what, value, bound, where in checks:
        if value > bound * (1 + 1e-9):
            raise StiacciatoError(
                f"[relief] the relief's {what} {_mm(value)} mm is {_mm(value - bound)} mm over "
                f"{where} ({bound:g} mm); give a smaller width_mm/height_mm", file=file)

    depth, base = settings.depth_mm, settings.base_mm
    tmin = profile.tactile_min_mm
    if depth < tmin:
        raise StiacciatoError(
            f"[relief] depth_mm {depth:g} is below the {name} minimum perceivable relief "
            f"({tmin:g} mm): no step could be felt", file=file)
    z_limit, z_where = work_z, f"the {name} work area height ({work_z:g} mm)"
    if profile.cnc is not None and profile.cnc.stock_thickness_mm < z_limit:
        z_limit = profile.cnc.stock_thickness_mm
        z_where = f"the {name} stock thickness ({z_limit:g} mm)"
    if base + depth > z_limit * (1 + 1e-9):
        raise StiacciatoError(
            f"[relief] base_mm + depth_mm = {base + depth:g} mm is {_mm(base + depth - z_limit)} mm "
            f"over {z_where}", file=file)
    return Size(mm_per_px=mm_per_px, width_mm=width, height_mm=height, depth_mm=depth,
                base_mm=base, limit=limit)


def _mm(v: float) -> str:
    """Millimetres to 0.01 mm, or in short exponent form past 1e7 (a mistyped size: 1e308)."""
    return f"{v:.2f}" if abs(v) < 1e7 else f"{v:.3g}"
