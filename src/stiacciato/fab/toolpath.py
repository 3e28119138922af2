"""Raster toolpaths from the millimetre heightmap: flat roughing in step-downs, ball finishing.

The strategy of LinuxCNC's image-to-gcode and pngcam, vectorised: the tool-tip height at every
pixel is the grey dilation of the surface with the tool profile (tools.py), scan lines run along
pixel rows (X) or columns (Y) at the step-over rounded down to whole pixels, and each scan line
is simplified by Douglas–Peucker within half the profile's tolerance.

Frames: work X0 Y0 is the relief's lower-left corner (relief/model.py), Z0 the stock top, level
with the relief's highest point; the stock's extra thickness stays at the back. Finishing runs
one continuous zigzag; the step from one line to the next climbs to the highest tip height
along that edge segment so it never cuts the target. Roughing cuts each level only where the
level removes material and leaves `allowance_mm` on the surface. Where the stock left is still
thicker than the finishing tool's step-down (beside walls, in gaps the roughing tool is too
wide for, everywhere without roughing), rest machining steps the finishing tool down first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import StiacciatoError
from ..profiles import Cnc, Tool
from ..relief.model import Relief
from .model import Pass, Toolpath
from .simplify import simplify_flat
from .simulate import swept
from .tools import compensate, profile_mm, tip_at, tip_between

DIRECTIONS = ("x", "y", "both")


class ReachError(StiacciatoError):
    """The relief is deeper than a tool's flutes reach: the gcode stage names the depth's
    source (job.toml's depth_mm or --depth-mm), which is what to change."""


@dataclass(frozen=True)
class Settings:
    direction: str = "x"           # finishing scan lines along x, y or both
    allowance_mm: float = 0.3      # stock the roughing leaves on the surface for the finish
    stepover_mm: float | None = None   # finishing step-over; None: the finishing tool's
    finish_tool: str | None = None     # tool names; None: the first finish / rough tool
    rough_tool: str | None = None
    rough: bool = True             # False: finish only (soft material, shallow relief)


MIN_TOUCH_OFF_MM = 1.0    # the narrowest patch a tool can be zeroed on
COMFORTABLE_TOUCH_OFF_MM = 5.0   # below this, a wider roughing floor is the better reference
FLOOR_CLEARANCE_MM = 2.0   # a floor to zero on is this much wider than the tool touching it


def check_tool_names(cnc: Cnc, names: Sequence[str | None], profile: str | None = None,
                     where: Path | None = None) -> None:
    """Every named tool is in the profile's table (the build checks early, naming job.toml)."""
    known = [t.name for t in cnc.tools]
    for name in names:
        if name is not None and name not in known:
            raise StiacciatoError(f"no tool '{name}' in profile {profile or '(this one)'} "
                                  f"(tools: {', '.join(known)})", file=where)


def pick_tools(cnc: Cnc, s: Settings) -> tuple[Tool | None, Tool]:
    """The roughing tool (or None) and the finishing tool from the profile's tool table."""
    check_tool_names(cnc, (s.finish_tool, s.rough_tool))
    by_name = {t.name: t for t in cnc.tools}
    finish = by_name[s.finish_tool] if s.finish_tool else next(
        (t for t in cnc.tools if t.role == "finish"), None)
    if finish is None:
        raise StiacciatoError("the profile has no finishing tool (role = \"finish\")")
    rough = None
    if s.rough:
        rough = by_name[s.rough_tool] if s.rough_tool else next(
            (t for t in cnc.tools if t.role == "rough"), None)
    return rough, finish


def plan(relief: Relief, cnc: Cnc, settings: Settings = Settings(),
         work_area_mm: tuple[float, float, float] | None = None, progress=None) -> Toolpath:
    """Check the job fits the machine, stock and tools, then plan roughing and finishing."""
    say = progress or (lambda msg, frac=None: None)
    if settings.direction not in DIRECTIONS:
        raise StiacciatoError(f"direction must be one of {', '.join(DIRECTIONS)}, "
                              f"not '{settings.direction}'")
    if not settings.allowance_mm >= 0:
        raise StiacciatoError("allowance_mm must be zero or more")
    z = np.asarray(relief.z, dtype=np.float32)
    mm_per_px = float(relief.mm_per_px)
    rows, cols = z.shape
    width, height = relief.width_mm, relief.height_mm
    z_top = float(z.max())
    rough, finish = pick_tools(cnc, settings)
    if work_area_mm is not None and (width > work_area_mm[0] + 1e-6 or height > work_area_mm[1] + 1e-6):
        raise StiacciatoError(f"the relief ({width:.1f} x {height:.1f} mm) is larger than the "
                              f"machine's work area ({work_area_mm[0]:g} x {work_area_mm[1]:g} mm)")
    if z_top > cnc.stock_thickness_mm + 1e-6:
        raise StiacciatoError(f"the relief is {z_top:.2f} mm thick, deeper than the stock "
                              f"({cnc.stock_thickness_mm:g} mm): use thicker stock or a "
                              f"thinner relief")
    stepover = settings.stepover_mm if settings.stepover_mm is not None else finish.stepover_mm
    for tool, so in ((finish, stepover), (rough, rough.stepover_mm if rough else 1.0)):
        if tool is None:
            continue
        if tool.diameter_mm > min(width, height):
            raise StiacciatoError(f"tool '{tool.name}' ({tool.diameter_mm:g} mm) is larger than "
                                  f"the relief ({width:.1f} x {height:.1f} mm)")
        if not so > 0:
            raise StiacciatoError(f"tool '{tool.name}': step-over must be positive, not {so:g}")
        if so > tool.diameter_mm:
            raise StiacciatoError(f"tool '{tool.name}': step-over {so:g} mm is wider than the "
                                  f"tool ({tool.diameter_mm:g} mm) and would leave ridges")
        if tool.diameter_mm / 2 < mm_per_px:
            raise StiacciatoError(f"tool '{tool.name}' ({tool.diameter_mm:g} mm) is finer than "
                                  f"two pixels ({mm_per_px:g} mm each): use a finer relief")
    work = z - np.float32(z_top)            # work Z of the target surface (<= 0)
    tol = cnc.tolerance_mm
    passes: list[Pass] = []
    report: dict = {}
    warnings: list[str] = []
    touch_off = None

    say("gcode: finishing tool compensation", 0.1)
    tip_f = compensate(work, finish, mm_per_px)
    deepest = -float(tip_f.min())
    if deepest > finish.flute_length_mm + 1e-6:
        raise ReachError(f"the relief needs a cut {deepest:.2f} mm deep, beyond the reach "
                         f"of tool '{finish.name}' ({finish.flute_length_mm:g} mm flutes)")

    _check_engagement(deepest, rough, finish, settings)
    if rough is not None and rough.shape != "flat":
        raise StiacciatoError(f"roughing tool '{rough.name}' must be a flat end mill")
    if rough is not None:
        say("gcode: roughing", 0.3)
        tip_r = compensate(work, rough, mm_per_px) + np.float32(settings.allowance_mm)
        r_deep = -float(tip_r.min())
        if r_deep > rough.flute_length_mm + 1e-6:
            raise ReachError(f"the relief needs roughing {r_deep:.2f} mm deep, beyond the "
                                  f"reach of tool '{rough.name}' ({rough.flute_length_mm:g} mm)")
    # no pass of the finishing tool may take more than its step-down (rest machining below);
    # none can where the whole depth is less
    rest_needed = deepest > finish.stepdown_mm + tol / 2.0
    left = np.zeros_like(work)              # the stock before the finish (work Z)
    if rough is not None:
        rp = (_rough(tip_r, work, rough, mm_per_px, settings.allowance_mm, tol)
              if r_deep > 0 else None)
        if rp is not None and rp.runs:
            passes.append(rp)
            touch_off = _touch_off(tip_r, rp, mm_per_px, finish.diameter_mm + FLOOR_CLEARANCE_MM)
            if rest_needed:     # exactly as the roughing file cuts it: the simulation's sweep
                left = np.minimum(swept(rp, work.shape, mm_per_px), left)
        else:
            report["roughing"] = ("skipped: nothing to remove beyond the allowance" if rp is None
                                  else "skipped: the roughing tool fits on none of its scan "
                                       "lines")
    elif rest_needed:
        warnings.append(f"the finishing tool takes all {deepest:.2f} mm in step-downs of "
                        f"{finish.stepdown_mm:g} mm over the whole relief: a flat end mill "
                        "roughing first would be much faster")

    say("gcode: finishing paths", 0.6)
    dirs = ("x", "y") if settings.direction == "both" else (settings.direction,)
    levels = 0
    for k, d in enumerate(dirs):
        stock = None
        if rest_needed:
            if k:               # what the finish along the first direction left (Y after X)
                left = np.minimum(swept(passes[-1], work.shape, mm_per_px), left)
            # rest levels on this finish's own scan lines: the step-down bound holds per line
            rest, stock = _rest(tip_f, work, left, finish, mm_per_px, stepover, tol, d)
            passes += rest
            levels += len(rest)
        passes.append(_finish(tip_f, work, finish, mm_per_px, stepover, d, tol / 2.0, stock))
    if levels:
        report["rest"] = (f"{levels} level(s) of {finish.name} where the stock left was more "
                          f"than its {finish.stepdown_mm:g} mm step-down above the finish")
    tp = Toolpath(passes=tuple(passes), mm_per_px=mm_per_px, shape=(rows, cols), z_top_mm=z_top,
                  stock_mm=(round(width, 3), round(height, 3), cnc.stock_thickness_mm),
                  safe_z_mm=cnc.safe_z_mm, report=report, warnings=tuple(warnings),
                  touch_off_mm=touch_off, finish_tips=tip_f)
    return tp


def _check_engagement(deepest: float, rough: Tool | None, finish: Tool, s: Settings) -> None:
    """Refuse an allowance deeper than the finishing tool's step-down: rest levels would then
    run over the whole relief, the slow ball doing the roughing's work, which is surely not what
    was meant. Thicker stock anywhere else (beside walls roughing cannot reach, or all of it
    without roughing) gets rest levels (`_rest`)."""
    limit = finish.stepdown_mm + 1e-6
    if rough is not None and s.allowance_mm > limit and deepest > limit:
        raise StiacciatoError(
            f"the allowance ({s.allowance_mm:g} mm) is more than the finishing tool "
            f"'{finish.name}' may cut in one pass (its step-down, {finish.stepdown_mm:g} mm), so "
            "it would step down over the whole relief: leave less for the finish "
            "(--allowance / allowance_mm)")


def _touch_off(tip: np.ndarray, rough: Pass, mm_per_px: float, min_floor_mm: float
               ) -> tuple[float, float, float, float] | None:
    """Where the tool after roughing is zeroed: X, Y (work mm) and width of the widest flat
    patch roughing leaves at a known height, and that height Z.

    First the stock top itself (Z 0), of which little is left (on piazza a 1.5 mm strip): a
    roughing tool centred where its tip goes below Z0 takes the top within its radius, so the
    top survives farther than a radius from every such centre, and inside the stock's edges.
    Where that is narrower than `COMFORTABLE_TOUCH_OFF_MM`, the floor of the `rough` pass's last
    level if wider: flat within a radius of where the tool went down to it, on the rows its runs
    follow only (a pocket between two scan lines is never roughed to the floor), and at least
    `min_floor_mm` wide, so the next tool touches the floor, not the walls around it. None if
    neither will do.
    """
    rows, cols = tip.shape
    r_px = rough.tool.diameter_mm / 2.0 / mm_per_px
    floor_z = rough.levels_mm[-1]
    lines = np.unique(np.rint(rows - 1 - np.concatenate([r[:, 1] for r in rough.runs]) / mm_per_px)
                      ).astype(np.int64)                        # the rows the tool ran along
    ry = np.arange(rows, dtype=np.float32)          # the stock's edges pass through the outer
    rx = np.arange(cols, dtype=np.float32)          # samples (x = 0 at column 0)
    edge = np.minimum(np.minimum(ry, rows - 1 - ry)[:, None],
                      np.minimum(rx, cols - 1 - rx)[None, :])

    def dist_to(mask: np.ndarray) -> np.ndarray:    # pixels to the nearest True of `mask`
        if not mask.any():
            return np.full(mask.shape, np.float32(1e9))
        return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)

    top = np.minimum(edge, dist_to(tip < -1e-6) - np.float32(r_px))
    down = np.zeros(tip.shape, dtype=bool)                      # where the tool went to it
    down[lines] = tip[lines] <= floor_z + 1e-3
    floor_area = dist_to(down) <= r_px                          # swept flat at the last level
    floor = np.minimum(edge, dist_to(~floor_area)) if floor_z < 0 else np.zeros_like(edge)
    best_top, best_floor = float(top.max()) * mm_per_px, float(floor.max()) * mm_per_px
    if 2 * best_floor < min_floor_mm:
        best_floor = 0.0                # the next tool would meet the walls round it
    if 2 * best_top >= COMFORTABLE_TOUCH_OFF_MM or best_top >= best_floor:
        free, best, z = top, best_top, 0.0
    else:
        free, best, z = floor, best_floor, floor_z
    if 2 * best < MIN_TOUCH_OFF_MM:
        return None                     # a point or a sliver: nothing to touch a tool off on
    # of the (near) widest spots, the one nearest the middle: a strip's middle, not its corner
    rr, cc = np.nonzero(free * mm_per_px >= best - 0.05)
    k = int(np.argmin((rr - rows / 2.0) ** 2 + (cc - cols / 2.0) ** 2))
    r, c = int(rr[k]), int(cc[k])
    return (round(c * mm_per_px, 1), round((rows - 1 - r) * mm_per_px, 1),
            round(2.0 * float(free[r, c]) * mm_per_px, 1), round(z, 3))


def _to_work(cols_px: np.ndarray, rows_px: np.ndarray, z: np.ndarray, rows: int, mm_per_px: float,
             ) -> np.ndarray:
    """Pixel (column, row, z) to work (x, y, z) mm, rounded to the G-code's 0.001 mm."""
    pts = np.empty((len(z), 3), dtype=np.float64)
    pts[:, 0] = cols_px * mm_per_px
    pts[:, 1] = (rows - 1 - rows_px) * mm_per_px
    pts[:, 2] = z
    return np.round(pts, 3) + 0.0   # + 0.0 turns -0.0 into 0.0


def _step_px(stepover: float, mm_per_px: float) -> int:
    """Step-over in whole pixels: at most the asked one (2 % slack for inexact pixel sizes)."""
    return max(1, int(np.floor(stepover / mm_per_px * 1.02 + 1e-9)))


def _scan_lines(n: int, step_px: int) -> np.ndarray:
    idx = np.arange(0, n, step_px)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _finish(tip: np.ndarray, work: np.ndarray, tool: Tool, mm_per_px: float, stepover: float,
            direction: str, tol: float, stock: np.ndarray | None = None) -> Pass:
    """One continuous zigzag along X (rows) or Y (columns), links climbing over the edge.

    `stock`: an upper bound of the stock rest machining leaves (`_rest`). The links along the
    edge cross rows no rest level visited, so they stay high enough there to take at most a
    step-down of it.
    """
    rows = tip.shape[0]
    grid = tip if direction == "x" else tip.T          # lines are the rows of `grid`
    surface = work if direction == "x" else work.T
    step_px = _step_px(stepover, mm_per_px)
    lines = _scan_lines(grid.shape[0], step_px)
    zl = grid[lines]
    floor = None                                       # per link: the lowest it may cross at
    if stock is not None and len(lines) > 1:
        edges = np.where(np.arange(len(lines) - 1) % 2, 0, grid.shape[1] - 1)
        rr = np.concatenate([np.arange(a, b + 1) for a, b in zip(lines[:-1], lines[1:])])
        cc = np.repeat(edges, np.diff(lines) + 1)
        lim = tip_at(stock if direction == "x" else stock.T, tool, mm_per_px, rr, cc)
        floor = np.maximum.reduceat(lim, np.concatenate([[0], np.cumsum(np.diff(lines) + 1)[:-1]]))
        floor -= np.float32(tool.stepdown_mm)

    def mid_at(k: np.ndarray, c: np.ndarray) -> np.ndarray:
        return tip_between(surface, tool, mm_per_px, lines[k], c)

    samples = _Samples(zl, tol, mid_at)
    keep = simplify_flat(samples.x, samples.z, samples.force(None), tol)
    chunks: list[np.ndarray] = []
    for k, li in enumerate(lines):
        lo, hi = samples.line_range(k)
        sel = np.flatnonzero(keep[lo:hi]) + lo
        if k % 2:
            sel = sel[::-1]
        cols_k = samples.x[sel].astype(np.float64)
        line_pts = np.stack([cols_k, np.full(len(sel), li, dtype=np.float64),
                             samples.z[sel].astype(np.float64)], axis=1)
        if k + 1 < len(lines):
            edge = int(cols_k[-1])
            nxt = lines[k + 1]
            z_link = float(grid[li: nxt + 1, edge].max())
            if floor is not None:
                z_link = max(z_link, float(floor[k]))
            link = np.array([[edge, li, z_link], [edge, nxt, z_link]], dtype=np.float64)
            line_pts = np.vstack([line_pts, link])
        chunks.append(line_pts)
    pts = np.vstack(chunks)
    a, b = (pts[:, 0], pts[:, 1]) if direction == "x" else (pts[:, 1], pts[:, 0])
    run = _dedupe(_to_work(a, b, pts[:, 2], rows, mm_per_px))
    return Pass(tool=tool, role="finish", direction=direction, runs=(run,),
                stepover_mm=step_px * mm_per_px)


def _rough(tip: np.ndarray, work: np.ndarray, tool: Tool, mm_per_px: float, allowance: float,
           tol: float) -> Pass:
    """Step-down levels along X; at each level cut only where it removes material."""
    rows, cols = tip.shape
    step_px = _step_px(tool.stepover_mm, mm_per_px)
    lines = _scan_lines(rows, step_px)
    tl = tip[lines]
    bottom = float(tl.min())
    levels: list[float] = []
    k = 1
    while True:
        lv = max(-k * tool.stepdown_mm, bottom)
        levels.append(lv)
        if lv <= bottom:
            break
        k += 1
    gap_px = int(np.ceil(tool.diameter_mm / mm_per_px))
    dp_tol = min(tol, allowance / 2.0) if allowance > 0 else tol / 2.0
    runs: list[np.ndarray] = []
    prev_level = 0.0
    for lv in levels:
        cut = _close_gaps(tl < np.float32(prev_level) - 1e-6, gap_px)
        prev_level = lv

        def mid_at(k: np.ndarray, c: np.ndarray, lv: float = lv) -> np.ndarray:
            m = tip_between(work, tool, mm_per_px, lines[k], c) + np.float32(allowance)
            return np.maximum(m, np.float32(lv))

        runs += _level_runs(np.maximum(tl, np.float32(lv)), cut, lines, mid_at, dp_tol, rows,
                            mm_per_px)
    return Pass(tool=tool, role="rough", direction="x", runs=tuple(runs),
                stepover_mm=step_px * mm_per_px, levels_mm=tuple(round(v, 3) for v in levels))


def _rest(tip: np.ndarray, work: np.ndarray, left: np.ndarray, tool: Tool, mm_per_px: float,
          stepover: float, tol: float, direction: str = "x"
          ) -> tuple[list[Pass], np.ndarray | None]:
    """Rest machining: the finishing tool's own step-down levels wherever the stock left is more
    than its step-down above the finish (beside walls and in gaps the roughing tool is too wide
    for; on piazza the 3 mm ball would otherwise take 3.6 mm in one pass). One pass per level,
    and an upper bound of the stock they leave, for the finish's links (None if no level).

    `left` is the stock as the passes before leave it (roughing; the stock top where there is
    none or the roughing tool fits nowhere; for the second of two finishing directions, the
    first as well: beside a wall along X the X finish leaves more than the Y finish may take in
    one pass) and `meet` the tip height where the finishing tool first touches it, so the finish
    would take `meet - tip` there. Level j runs the finish's own scan lines at
    max(tip, meet - j * stepdown) wherever that is still above the finish: each level, and
    the finish after the last, then lowers the tool by at most one step-down at every point
    it visits, and a surface swept by a tool lowered that little loses at most that much
    (plus the simplification's tolerance). Between nearby runs the tool stays down, crossing
    at a height clear of the stock the level before left (`_linked`).
    """
    rows = tip.shape[0]
    d = tool.stepdown_mm
    slack = np.float32(d + tol / 2.0)       # the finish's own simplification adds tol / 2
    # meet - tip never exceeds the thickest stock left within the tool's radius, so all of
    # this runs on the box round where that exceeds a step-down, grown by two radii: contact
    # heights are exact within one radius of it, and farther out nothing needs a rest level
    thick = (left - work) > slack
    if not thick.any():
        return [], None
    r_px = int(np.ceil(tool.diameter_mm / 2.0 / mm_per_px)) + 1
    rr, cc = np.nonzero(thick)
    r0, c0 = max(int(rr.min()) - 2 * r_px, 0), max(int(cc.min()) - 2 * r_px, 0)
    box = (slice(r0, int(rr.max()) + 2 * r_px + 1), slice(c0, int(cc.max()) + 2 * r_px + 1))
    t, w, lf = tip[box], work[box], left[box]
    near = cv2.dilate(thick[box].astype(np.uint8), np.ones((2 * r_px + 1,) * 2, np.uint8)) > 0
    meet = np.where(near, compensate(lf, tool, mm_per_px, where=near), t)
    excess = meet - t
    most = float(excess.max())
    if most <= slack:
        return [], None
    step_px = _step_px(stepover, mm_per_px)
    across = direction == "y"               # lines are columns: work on the transposed box
    g_t, g_w, g_l, g_m, g_e = ((a.T if across else a) for a in (t, w, lf, meet, excess))
    first, along0 = (c0, r0) if across else (r0, c0)
    lines = _scan_lines(tip.shape[1] if across else rows, step_px)   # the finish's own
    lines = lines[(lines >= first) & (lines < first + g_t.shape[0])]
    local = lines - first
    tl, ml, el = g_t[local], g_m[local], g_e[local]
    # the stock on the box, bounded from above (for the links): what was left, then lowered to
    # the surface each level's tool positions on the nearest scan line leave (`_line_sweep`)
    bound = lf.copy()
    b_g = bound.T if across else bound
    nearest, off = _nearest_line(local, g_t.shape[0])
    gap_px = int(np.ceil(tool.diameter_mm / mm_per_px))
    passes: list[Pass] = []
    for j in range(1, int(np.ceil(most / d - 1e-6))):
        cut = _close_gaps(el > np.float32(j * d), gap_px)
        if not cut.any():
            break

        def mid_at(k: np.ndarray, c: np.ndarray, j: int = j) -> np.ndarray:
            # the contact with `left` unmasked (not only near thick stock): higher, so safe
            return np.maximum(tip_between(g_w, tool, mm_per_px, local[k], c),
                              tip_between(g_l, tool, mm_per_px, local[k], c) - np.float32(j * d))

        zl = np.maximum(tl, ml - np.float32(j * d))
        runs = _level_runs(zl, cut, lines, mid_at, tol / 2.0, rows, mm_per_px, col0=along0,
                           across=across)
        runs = _linked(_nearest_first(runs), bound, t, (r0, c0), rows, tool, mm_per_px,
                       2.0 * tool.diameter_mm)
        passes.append(Pass(tool=tool, role="rest", direction=direction, runs=runs,
                           stepover_mm=step_px * mm_per_px, levels_mm=(round(-j * d, 3),)))
        at = np.where(cut, zl + np.float32(tol / 2.0), np.float32(np.inf))
        for o in np.unique(off):
            sel = np.flatnonzero(off == o)
            b_g[sel] = np.minimum(b_g[sel], _line_sweep(at, int(o), tool, mm_per_px)[nearest[sel]])
    if not passes:
        return [], None
    stock = left.copy()
    stock[box] = bound
    return passes, stock


def _nearest_line(lines: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """For each of n rows, the index in `lines` (sorted) of the nearest, and how far it is."""
    rows = np.arange(n)
    hi = np.clip(np.searchsorted(lines, rows), 0, len(lines) - 1)
    lo = np.maximum(hi - 1, 0)
    nearest = np.where(np.abs(rows - lines[lo]) <= np.abs(lines[hi] - rows), lo, hi)
    return nearest, np.abs(rows - lines[nearest])


def _line_sweep(at: np.ndarray, off: int, tool: Tool, mm_per_px: float) -> np.ndarray:
    """Per scan line (a row of `at`, tip heights along it, inf where the tool did not go), the
    height the tool leaves `off` pixels beside the line: min over dx of at[c + dx] + p(o, dx).
    Only the line's own positions count, so this is an upper bound of the stock there."""
    radius_px = tool.diameter_mm / 2.0 / mm_per_px
    full = np.full(at.shape, np.inf, dtype=np.float32)
    if off > radius_px:
        return full
    span = int(np.floor(np.sqrt(max(radius_px * radius_px - off * off, 0.0)) + 1e-9))
    # only the box round where the tool went, `span` columns wider, can be below inf: outside
    # it every position within reach is inf, and inside it those left out are (a deep level
    # cuts a few walls' feet, not the whole box)
    went = at < np.inf
    lines, cols = np.flatnonzero(went.any(axis=1)), np.flatnonzero(went.any(axis=0))
    if not len(lines):
        return full
    ra, rb = int(lines[0]), int(lines[-1]) + 1
    ca, cb = max(int(cols[0]) - span, 0), min(int(cols[-1]) + span + 1, at.shape[1])
    at, out = at[ra:rb, ca:cb], full[ra:rb, ca:cb]
    n = at.shape[1]
    raised = np.empty_like(at)       # at + rise once, read shifted either way (the same sums)
    for dx in range(0, min(span, n - 1) + 1):
        rise = np.float32(profile_mm(tool, np.hypot(off, dx) * mm_per_px))
        np.add(at, rise, out=raised)
        np.minimum(out[:, dx:], raised[:, : n - dx], out=out[:, dx:])
        if dx:
            np.minimum(out[:, : n - dx], raised[:, dx:], out=out[:, : n - dx])
    return full


def _nearest_first(runs: list[np.ndarray]) -> list[np.ndarray]:
    """The runs in a chain, each next the one whose end lies nearest (run backwards if its end
    is the nearer): a ring of stock round a pillar is followed round, not crossed at each line.

    Exactly the greedy scan over all runs it replaces (the first run at the least np.hypot
    distance of either end, its start winning a tie), but k-d trees find the few ends worth
    measuring instead of measuring every end at each step, which was quadratic (9-20 s of a
    24 MP relief's G-code). Tree distances differ from np.hypot's by a few ulps, so every end
    within 1e-6 of the nearest is measured again as the scan did: near-ties resolve alike."""
    if len(runs) < 3:
        return runs
    from scipy.spatial import cKDTree

    n = len(runs)
    starts = np.array([r[0, :2] for r in runs])
    ends = np.array([r[-1, :2] for r in runs])
    pts = np.concatenate([starts, ends]).astype(np.float64)    # point p is an end of run p % n
    # each step starts at an end (the last run's far one): the 16 nearest ends of every end in
    # one query; a step whose nearest ends are all chained asks a tree of the others instead
    big = min(16, 2 * n)
    nd, nj = (a.tolist() for a in cKDTree(pts).query(pts, big))
    todo = [True] * n                   # plain lists: each step reads a few dozen of them
    todo[0] = False
    out = [runs[0]]
    ids = [e for e in range(2 * n) if e % n]    # the tree's points, run 0's ends left out
    tree, dead = None, 0
    p = n
    for _ in range(n - 1):
        at = out[-1][-1, :2]
        near = [(q, i % n) for q, i in zip(nd[p], nj[p])]
        complete = big == 2 * n
        k = 32
        while True:
            live = [(q, i) for q, i in near if todo[i]]
            if live:
                # tree distances differ from np.hypot's by a few ulps: take all within 1e-6
                lim = live[0][0] * (1.0 + 1e-6) + 1e-9
                if near[-1][0] > lim or complete:
                    break
            if tree is None or 2 * dead > len(ids):     # drop the chained ends: rebuild
                ids = [e for e in ids if todo[e % n]]
                tree, dead = cKDTree(pts[ids]), 0
            kk = min(k, len(ids))
            d, j = tree.query(pts[p], kk)
            near = [(q, ids[r] % n) for q, r in zip(np.atleast_1d(d).tolist(),
                                                    np.atleast_1d(j).tolist())]
            complete = kk == len(ids)
            k *= 4
        cand = np.array(sorted({i for q, i in live if q <= lim}))    # the first index wins
        ds = np.hypot(*(starts[cand] - at).T)
        de = np.hypot(*(ends[cand] - at).T)
        w = int(np.argmin(np.minimum(ds, de)))
        i = int(cand[w])
        todo[i] = False
        forward = bool(ds[w] <= de[w])
        out.append(runs[i] if forward else runs[i][::-1].copy())
        p = n + i if forward else i
        dead += 2
    return out


def _level_runs(zl: np.ndarray, cut: np.ndarray, lines: np.ndarray, mid_at, dp_tol: float,
                rows: int, mm_per_px: float, col0: int = 0, across: bool = False
                ) -> list[np.ndarray]:
    """The runs of one level: tip heights `zl` on scan `lines` (rows of the relief's `rows`;
    columns if `across`) where `cut`, samples along them from `col0`, simplified, zigzag (odd
    lines backwards). Only the lines and columns `cut` touches are sampled."""
    if not cut.any():
        return []
    sub = np.flatnonzero(cut.any(axis=1))
    used = np.flatnonzero(cut.any(axis=0))
    ca, cb = int(used[0]), int(used[-1]) + 1
    zl, cut = zl[sub, ca:cb], cut[sub, ca:cb]

    def mid_sub(k: np.ndarray, c: np.ndarray) -> np.ndarray:
        return mid_at(sub[k], c + ca)

    pad = np.zeros((cut.shape[0], 1), dtype=bool)
    edges = np.diff(np.hstack([pad, cut, pad]).astype(np.int8), axis=1)
    r0, c0 = np.nonzero(edges == 1)
    r1, c1 = np.nonzero(edges == -1)      # each run is [c0, c1) on line r0 (same order)
    samples = _Samples(zl, dp_tol, mid_sub)
    s0, s1 = samples.pixel_first(r0, c0), samples.pixel_last(r1, c1 - 1)
    keep = simplify_flat(samples.x, samples.z, samples.force(np.concatenate([s0, s1])), dp_tol)
    per_line: dict[int, list[np.ndarray]] = {}
    for r, a, b in zip(sub[r0], s0, s1):
        sel = np.flatnonzero(keep[a: b + 1]) + a
        if r % 2:
            sel = sel[::-1]
        along = samples.x[sel].astype(np.float64) + (ca + col0)
        line = np.full(len(sel), lines[r], dtype=np.float64)
        pts = _to_work(*((line, along) if across else (along, line)),
                       samples.z[sel].astype(np.float64), rows, mm_per_px)
        per_line.setdefault(int(r), []).append(_dedupe(pts))
    runs: list[np.ndarray] = []
    for r in sorted(per_line):
        runs += per_line[r][::-1] if r % 2 else per_line[r]
    return runs


def _linked(runs: list[np.ndarray], stock: np.ndarray, tip: np.ndarray,
            origin: tuple[int, int], rows: int, tool: Tool, mm_per_px: float, reach_mm: float
            ) -> tuple[np.ndarray, ...]:
    """Join runs whose end and next start are within `reach_mm`: up, across and down instead of
    a retract to the safe height, a rapid and a plunge. The crossing is as high as the tool
    must be not to touch `stock` (an upper bound of the stock, pixel [0, 0] at the relief's
    `origin`) nor to go below the finish `tip` anywhere along it."""
    if len(runs) < 2:
        return tuple(runs)
    h, w = stock.shape
    pix = [np.array([rows - 1 - v[1] / mm_per_px - origin[0], v[0] / mm_per_px - origin[1]])
           for v in (p for r in runs for p in (r[0], r[-1]))]
    near = [k for k in range(len(runs) - 1)
            if np.hypot(*(runs[k + 1][0, :2] - runs[k][-1, :2])) <= reach_mm]
    if not near:
        return tuple(runs)
    paths = []
    for k in near:
        # every pixel next to a point of the crossing (floor and ceil of samples half a pixel
        # apart): any rasterisation of the segment (the simulation's rounds its own samples)
        # lands on one of them, and the finish tip jumps from pixel to pixel at a wall's edge
        a, b = pix[2 * k + 1], pix[2 * k + 2]
        n = int(np.ceil(2.0 * np.abs(b - a).max())) + 1
        q = a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]
        lo, hi = np.floor(q).astype(np.int64), np.ceil(q).astype(np.int64)
        nb = np.stack([lo, hi, np.stack([lo[:, 0], hi[:, 1]], 1), np.stack([hi[:, 0], lo[:, 1]], 1)])
        paths.append(np.clip(nb.reshape(-1, 2), 0, [h - 1, w - 1]))
    starts = np.cumsum([0] + [len(q) for q in paths[:-1]])
    allp = np.vstack(paths)
    need = np.maximum(tip_at(stock, tool, mm_per_px, allp[:, 0], allp[:, 1]),
                      tip[allp[:, 0], allp[:, 1]])
    cross = np.maximum.reduceat(need, starts)
    out = [runs[0]]
    joins = dict(zip(near, cross))
    for k, run in enumerate(runs[1:]):
        if k not in joins:
            out.append(run)
            continue
        a, b = out[-1][-1], run[0]
        z = max(float(joins[k]), a[2], b[2])
        hop = np.round(np.array([[a[0], a[1], z], [b[0], b[1], z]]), 3) + 0.0
        out[-1] = _dedupe(np.vstack([out[-1], hop, run]))
    return tuple(out)


class _Samples:
    """Scan lines as a flat sample sequence, with vertical moves where a chord would cut.

    The compensation is exact at pixels, and `mid_at(line, column)` gives it half-way to the
    next pixel.
    Where the straight move from one pixel to the next would pass more than `steep` below the
    mid-point tip (the tool's rim meeting a wall's top edge), the move becomes vertical at one
    pixel and level at the higher height: climbing, rise first then move over; falling, move
    over first then descend. Each pixel j thus has up to three samples at x = j: arriving
    height, its own tip, leaving height.
    """

    def __init__(self, t: np.ndarray, steep: float, mid_at) -> None:
        t = np.ascontiguousarray(t, dtype=np.float32)
        n_lines, n = t.shape
        z_in, z_out = t.copy(), t.copy()
        a, b = t[:, :-1], t[:, 1:]
        # the mid-point tip never exceeds max(a, b), so only big steps can hide a cut
        kk, cc = np.nonzero(np.abs(b - a) > 2 * steep)
        if kk.size:
            mid = mid_at(kk, cc)
            lo, hi = a[kk, cc], b[kk, cc]
            cut = mid - (lo + hi) * np.float32(0.5) > steep     # the chord would cut in between
            kk, cc = kk[cut], cc[cut]
            level = np.maximum(a[kk, cc], b[kk, cc])
            z_out[kk, cc] = level
            z_in[kk, cc + 1] = level
        # flat sequence: per pixel [arrival if different] own tip [departure if different]
        flat_t = t.ravel()
        p_in = np.flatnonzero(z_in.ravel() != flat_t)
        p_out = np.flatnonzero(z_out.ravel() != flat_t)
        pos = np.concatenate([p_out + 1, p_in])        # insert before these base positions
        kind = np.concatenate([np.zeros(len(p_out), np.int8), np.ones(len(p_in), np.int8)])
        order = np.lexsort((kind, pos))                # a departure before the next arrival
        pos = pos[order]
        vals = np.concatenate([z_out.ravel()[p_out], z_in.ravel()[p_in]])[order]
        xs = np.tile(np.arange(n, dtype=np.float32), n_lines)
        xv = np.concatenate([xs[p_out], xs[p_in]])[order]
        self.z = np.insert(flat_t, pos, vals)
        self.x = np.insert(xs, pos, xv)
        self._pos = pos
        self._has_in = np.zeros(flat_t.size, bool)
        self._has_in[p_in] = True
        self._has_out = np.zeros(flat_t.size, bool)
        self._has_out[p_out] = True
        self.n = n
        # final index of pixel p's own tip: p + inserts before it (positions <= p)
        line_first = np.arange(n_lines + 1) * n
        before = np.searchsorted(pos, line_first, side="left")
        self.starts = line_first + before

    def _final(self, p: np.ndarray) -> np.ndarray:
        return p + np.searchsorted(self._pos, p, side="right")

    def line_range(self, k: int) -> tuple[int, int]:
        return int(self.starts[k]), int(self.starts[k + 1])

    def pixel_first(self, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        p = r * self.n + c
        return self._final(p) - self._has_in[p]

    def pixel_last(self, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        p = r * self.n + c
        return self._final(p) + self._has_out[p]

    def force(self, extra: np.ndarray | None) -> np.ndarray:
        f = np.zeros(len(self.z), dtype=bool)
        f[self.starts[:-1]] = True
        f[self.starts[1:] - 1] = True
        if extra is not None:
            f[extra] = True
        return f


def _close_gaps(mask: np.ndarray, gap: int) -> np.ndarray:
    """Join runs of True separated by fewer than `gap` False samples (stay down, no retract)."""
    if gap <= 0 or not mask.any():
        return mask
    import cv2

    k = np.ones((1, 2 * (gap // 2) + 1), np.uint8)
    closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, k,
                              borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return closed | mask


def _dedupe(pts: np.ndarray) -> np.ndarray:
    if len(pts) < 2:
        return pts
    same = np.all(pts[1:] == pts[:-1], axis=1)
    return pts[np.concatenate([[True], ~same])]
