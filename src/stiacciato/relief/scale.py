"""Size, depth and base in millimetres (paper section 2.7: "scale the mesh so to obtain the
desired dimensions"), checked against the machine and the hands.

The part spans (columns - 1) x (rows - 1) sample pitches (see `Relief`): the first and last
samples sit on the edges, so a requested width is met exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import StiacciatoError
from ..profiles import Profile
from ..scene.model import Heightmap
from .settings import ReliefSettings


MIN_SIDE_MM = 10.0   # smaller than a fingertip: nothing left to explore (and absurd arrays)
# The finest sample pitch a relief keeps: an eighth of a 0.4 mm nozzle, a twentieth of a 1 mm
# ball, far below what a fingertip tells apart. A 108 MP scan sized to 234 mm has 0.02 mm
# pixels; meshed at that pitch it took 400 s and 7 GB, at 0.05 mm it is 16 MP.
FINEST_PITCH_MM = 0.05


@dataclass(frozen=True)
class Size:
    mm_per_px: float
    width_mm: float
    height_mm: float
    depth_mm: float
    base_mm: float
    limit: str            # what fixed the size: "width_mm", "height_mm", "work area x", ...
    turned: bool = False  # lies on the bed turned 90 degrees (its width along the machine's y)


def fits(width: float, height: float, bed: tuple[float, float]) -> bool | None:
    """False if a width x height part fits the bed as it is, True if only turned 90 degrees,
    None if neither. As it is wins a tie, so a part that fits is never turned."""
    x, y = bed
    if width <= x * (1 + 1e-9) and height <= y * (1 + 1e-9):
        return False
    if height <= x * (1 + 1e-9) and width <= y * (1 + 1e-9):
        return True
    return None


def fit(shape: tuple[int, int], settings: ReliefSettings, profile: Profile,
        file: str | Path | None = None) -> Size:
    """The millimetre size of a (rows, columns) heightmap: as asked, else the largest that fits
    both the work area and max_span_mm with the aspect kept, turned 90 degrees on the bed when
    that makes it larger (a portrait painting on a landscape bed). Too big either way is an error
    saying by how much; so is a depth the machine cannot give or the hand cannot feel."""
    rows, cols = shape
    if rows < 2 or cols < 2:
        raise StiacciatoError(f"the heightmap is {cols} x {rows} samples; a relief needs 2 x 2",
                              file=file)
    span_x, span_y = cols - 1, rows - 1
    work_z = profile.work_area_mm[2]
    work_x, work_y = profile.part_area_mm
    name = profile.name
    area = "work area" if profile.part_area_mm == profile.work_area_mm[:2] else \
        f"work area less the {profile.fdm.margin_mm:g} mm margins"        # type: ignore[union-attr]

    def limits(along_x: int, along_y: int, how: str = "") -> dict[str, float]:
        """mm per pixel each bound allows, the picture's `along_x` pitches on the bed's x."""
        return {f"{name} {area} x ({work_x:g} mm){how}": work_x / along_x,
                f"{name} {area} y ({work_y:g} mm){how}": work_y / along_y,
                f"max_span_mm ({profile.max_span_mm:g} mm)":
                    profile.max_span_mm / max(span_x, span_y)}

    upright = limits(span_x, span_y)
    turned = limits(span_y, span_x, ", turned 90 degrees")
    if settings.width_mm is not None:
        mm_per_px, limit = settings.width_mm / span_x, "width_mm"
    elif settings.height_mm is not None:
        mm_per_px, limit = settings.height_mm / span_y, "height_mm"
    else:
        limit = min(upright, key=upright.__getitem__)
        mm_per_px = upright[limit]
        best_turned = min(turned, key=turned.__getitem__)
        if turned[best_turned] > mm_per_px * (1 + 1e-9):
            limit, mm_per_px = best_turned, turned[best_turned]
    width, height = span_x * mm_per_px, span_y * mm_per_px
    # a refusal names what gave the value: an option (--width-mm) or job.toml's [relief]
    src = settings.sources
    sized = [limit] if limit in ("width_mm", "height_mm") else []
    asked = src.name(sized[0]) if sized else "width_mm/height_mm"
    smaller = min(width, height)
    if smaller < MIN_SIDE_MM:
        raise src.refusal(
            f"the relief would be {width:.3g} x {height:.3g} mm: a side under "
            f"{MIN_SIDE_MM:g} mm is smaller than a fingertip; give a larger {asked}", sized, file)
    for what, value in (("width", width), ("height", height)):
        if value > profile.max_span_mm * (1 + 1e-9):
            raise src.refusal(
                f"the relief's {what} {_mm(value)} mm is "
                f"{_mm(value - profile.max_span_mm)} mm over max_span_mm (what two arms "
                f"encompass) ({profile.max_span_mm:g} mm); give a smaller {asked}", sized, file)
    turn = fits(width, height, (work_x, work_y))
    if turn is None:
        # say by how much for the way round that misses by less: a portrait 0.2 mm too tall
        # for the bed turned is not to be told it is 40 mm over upright
        upright_over = max(width / work_x, height / work_y)
        turned_over = max(width / work_y, height / work_x)
        if turned_over < upright_over:
            sides = (("height", height, work_x, "x"), ("width", width, work_y, "y"))
            how, other = " turned 90 degrees", "upright"
        else:
            sides = (("width", width, work_x, "x"), ("height", height, work_y, "y"))
            how, other = "", "turned 90 degrees"
        what, value, bound, axis = max(sides, key=lambda s: s[1] / s[2])
        where = f"its {axis} " if how else ""
        raise src.refusal(
            f"the relief's {what} {_mm(value)} mm is {_mm(value - bound)} mm over the "
            f"{name} {area} ({where}{bound:g} mm){how}, and it does not fit {other} either; "
            f"give a smaller {asked}", sized, file)

    depth, base = settings.depth_mm, settings.base_mm
    tmin = profile.tactile_min_mm
    if depth < tmin:
        raise src.refusal(
            f"{src.name('depth_mm')} {depth:g} is below the {name} minimum perceivable relief "
            f"({tmin:g} mm): no step could be felt", ["depth_mm"], file)
    z_limit, z_where = work_z, f"the {name} work area height ({work_z:g} mm)"
    if profile.cnc is not None and profile.cnc.stock_thickness_mm < z_limit:
        z_limit = profile.cnc.stock_thickness_mm
        z_where = f"the {name} stock thickness ({z_limit:g} mm, its cnc.stock_thickness_mm)"
    if base + depth > z_limit * (1 + 1e-9):
        raise src.refusal(
            f"{src.name('base_mm')} + {src.name('depth_mm')} = {base + depth:g} mm is "
            f"{_mm(base + depth - z_limit)} mm over {z_where}", ["base_mm", "depth_mm"], file)
    return Size(mm_per_px=mm_per_px, width_mm=width, height_mm=height, depth_mm=depth,
                base_mm=base, limit=limit, turned=bool(turn))


def _mm(v: float) -> str:
    """Millimetres to 0.01 mm, or in short exponent form past 1e7 (a mistyped size: 1e308)."""
    return f"{v:.2f}" if abs(v) < 1e7 else f"{v:.3g}"


def coarsen(heightmap: Heightmap, size: Size, pitch_mm: float = FINEST_PITCH_MM
            ) -> tuple[Heightmap, Size]:
    """The heightmap sampled no finer than `pitch_mm` (itself where it already is coarser).

    Nearest samples, of G and labels alike: every sample is a pixel of the painting's own
    heightmap, so region steps stay steps (an area average would ramp them) and each label
    still owns exactly its plane's values. The first and last columns and rows are kept, the
    width exactly; the height moves by under half a pitch so that samples stay square.
    """
    rows, cols = heightmap.g.shape
    if size.mm_per_px >= pitch_mm:
        return heightmap, size
    new_cols = int((cols - 1) * size.mm_per_px // pitch_mm) + 1
    pitch = size.width_mm / (new_cols - 1)
    new_rows = max(2, int(round(size.height_mm / pitch)) + 1)
    c = np.rint(np.linspace(0.0, cols - 1, new_cols)).astype(np.intp)
    r = np.minimum(np.rint(np.arange(new_rows) * (pitch / size.mm_per_px)), rows - 1
                   ).astype(np.intp)
    coarse = replace(heightmap, g=heightmap.g[np.ix_(r, c)], labels=heightmap.labels[np.ix_(r, c)])
    return coarse, replace(size, mm_per_px=pitch, height_mm=(new_rows - 1) * pitch)
