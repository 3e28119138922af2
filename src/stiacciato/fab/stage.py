"""The gcode stage: solid -> the G-code the job's machine needs (Program).

FDM profiles slice the solid's STL with PrusaSlicer (slicer.py); CNC profiles mill the relief's
heightmap (toolpath.py, gcode.py) and prove it with a simulated cut (simulate.py), refusing a
program that would gouge beyond the profile's tolerance; mesh profiles (PolyJet) make no G-code.

Settings come from the job's [gcode] table, overridden by `ctx.options["gcode"]` (same keys;
settings.py says which).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import StiacciatoError
from ..files import read_report
from ..fingerprint import file_digest
from ..relief import scale
from ..relief.model import Relief
from . import gcode as gcode_mod
from . import simulate as sim_mod
from . import slicer, toolpath
from .info import hms, info
from .model import Pass, Program, Toolpath
from .settings import GcodeSettings, parse

SIM_IMAGE = "cnc-sim.png"


def settings(ctx: Any) -> GcodeSettings:
    """The job's [gcode] table, strictly checked, with the command line's overrides on top."""
    return parse(ctx.config.tables.get("gcode"), ctx.options.get("gcode"), file=ctx.config.path,
                 profile=ctx.profile)


# What the stage writes from the same inputs changed (one file per tool, the touch-off message,
# the step-down refusal, resampling, rest machining): a program built before must be rebuilt, not kept as up to
# date and sent. Raise it whenever the same inputs would give other G-code.
FORMAT = 3


def fingerprint(ctx: Any) -> dict[str, Any]:
    """The profile (and its slicer config), the [gcode] table, the gcode options, FORMAT.
    Only a mill's toolpath reads [gcode]: a printer's slicing and an export-only profile do not,
    so for them an edit there (a mill's `direction`) does not slice the print again."""
    prof = ctx.profile
    cfg = prof.fdm.slicer_config if prof.fdm is not None else None
    given = settings(ctx).given
    return {"format": FORMAT, "profile": prof.values, "kind": prof.kind,
            "slicer_config": file_digest(cfg) if cfg is not None else None,
            "settings": given if prof.kind == "cnc" else {}}


def _relief_of(solid: Any) -> Relief:
    if isinstance(solid, Relief):
        return solid
    relief = getattr(solid, "relief", None)
    if relief is None:
        raise StiacciatoError("the gcode stage needs the solid's relief")
    return relief


def run(ctx: Any, solid: Any) -> tuple[Program, dict[str, Any]]:
    prof = ctx.profile
    opts = settings(ctx)     # checked for every kind: a typo in [gcode] fails FDM builds too
    if prof.kind == "mesh":
        section = {"machine": "mesh", "files": [],
                   "note": f"profile {prof.name} prints from the STL/3MF: no G-code"}
        return Program("none", (), section), {"gcode": section}
    if prof.kind == "fdm":
        return _fdm(ctx, solid)
    return _cnc(ctx, solid, opts)


def _fdm(ctx: Any, solid: Any) -> tuple[Program, dict[str, Any]]:
    prof = ctx.profile
    stl = getattr(solid, "stl", None)
    if stl is None or not Path(stl).is_file():
        raise StiacciatoError("the gcode stage needs the solid's STL (build the solid stage)")
    verts = getattr(solid, "vertices", None)
    if verts is not None and len(verts):
        v = np.asarray(verts, dtype=np.float64)
        size = tuple(float(s) for s in (v.max(0) - v.min(0)))
    else:
        r = _relief_of(solid)
        size = (r.width_mm, r.height_mm, float(np.max(r.z)))
    relief = getattr(solid, "relief", None)
    step = None
    if relief is not None:
        step = smallest_step(getattr(relief, "report", {}) or {})
    ctx.progress("gcode: slicing with PrusaSlicer", 0.1)
    out = ctx.stage_dir / "relief.gcode"
    t0 = time.perf_counter()
    section = slicer.slice_solid(Path(stl), out, prof, size, step)  # type: ignore[arg-type]
    section["files"] = [out.name]
    section["slice_s"] = round(time.perf_counter() - t0, 2)
    return Program("fdm", (out,), section), {"gcode": section}


def smallest_step(relief_report: dict[str, Any]) -> float | None:
    """The smallest step a hand must feel: the least min_step_mm of the relief's neighbour pairs
    that neither touch nor meet (relief stage report), None if it reports none."""
    steps = [s.get("min_step_mm") for s in relief_report.get("steps", []) or []
             if isinstance(s, dict) and not s.get("touching") and not s.get("meets")]
    steps = [float(v) for v in steps if isinstance(v, (int, float)) and v > 0]
    return min(steps) if steps else None


def pass_time(p: Pass, safe_z: float, rapid: float) -> tuple[float, float]:
    """Path length (mm) and time (s) of a pass from its feeds: cuts, plunges, rapids."""
    t = p.tool
    length = time_s = 0.0
    last = None
    for run in p.runs:
        d = np.diff(run, axis=0)
        seg = np.linalg.norm(d, axis=1)
        down = (d[:, 2] < 0) & (-d[:, 2] > np.hypot(d[:, 0], d[:, 1]))   # fed at plunge rate
        plunge = 1.0 - float(run[0, 2]) + float(seg[down].sum())
        cut = float(seg[~down].sum())
        hop = 0.0 if last is None else float(np.hypot(*(run[0, :2] - last[:2])))
        length += cut + plunge
        time_s += cut / t.feed_mm_min * 60 + plunge / t.plunge_mm_min * 60
        time_s += (hop + 2 * safe_z) / rapid * 60
        last = run[-1]
    return length, time_s


def _cnc(ctx: Any, solid: Any, opts: GcodeSettings) -> tuple[Program, dict[str, Any]]:
    prof = ctx.profile
    cnc = prof.cnc
    assert cnc is not None
    relief = _relief_of(solid)
    s = opts.toolpath
    rapid = opts.rapid_mm_min
    # a part that fits the machine only turned (a portrait on a landscape bed) is milled turned
    turn = scale.fits(relief.width_mm, relief.height_mm, prof.work_area_mm[:2]) is True
    if turn:
        relief = relief.turned()
    relief, refined = _fine_enough(relief, cnc, s)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    try:
        tp = toolpath.plan(relief, cnc, s, prof.work_area_mm, ctx.progress)
    except toolpath.ReachError as err:   # say what to change: the depth, where it was given
        src = relief.sources
        raise src.refusal(f"{err.message}; give a smaller {src.name('depth_mm')} "
                          f"({relief.depth_mm:g} mm now), or a profile whose tool reaches "
                          "deeper", ["depth_mm"], ctx.config.path) from None
    timings["toolpath"] = time.perf_counter() - t0
    title = ctx.config.title or "relief"
    t0 = time.perf_counter()
    files = gcode_mod.write(tp, ctx.stage_dir, title, opts.split_tools, cnc.spinup_s)
    timings["write"] = time.perf_counter() - t0
    section = cnc_report(tp, files, rapid)
    section["turned_90"] = turn
    if refined:
        section["resampled"] = refined
    if turn:
        section["origin"] = ("X0 Y0 = the lower-left corner of the relief turned 90 degrees "
                             "clockwise (the painting's top toward X+); Z0 = stock top = highest "
                             "point")
    if opts.simulate:
        ctx.progress("gcode: simulated cut", 0.8)
        t0 = time.perf_counter()
        sim = sim_mod.simulate(relief, tp, cnc.tolerance_mm)
        sim_mod.write_png(ctx.stage_dir / SIM_IMAGE, sim, tp.mm_per_px, turned=turn)
        timings["simulate"] = time.perf_counter() - t0
        section["simulation"] = {**sim.report, "image": SIM_IMAGE}
        heavy = [c for c in sim.report["cuts"] if c["role"] != "rough"
                 and c["removed_mm"] > c["stepdown_mm"] + cnc.tolerance_mm]
        if heavy:   # rest machining prevents it; the simulated cut stays the judge
            c = max(heavy, key=lambda c: c["removed_mm"])
            section.setdefault("warnings", []).append(
                f"a {c['role']} pass with {c['tool']} cuts up to {c['removed_mm']:g} mm deep in "
                f"one pass (its step-down is {c['stepdown_mm']:g} mm): watch the first minutes, "
                "or feed slower")
        if not sim.report["gouges_within_tolerance"]:
            raise StiacciatoError(f"the simulated cut gouges {sim.report['max_gouge_mm']:.3f} mm "
                                  f"into the relief, beyond the tolerance "
                                  f"({cnc.tolerance_mm:g} mm); no G-code written",
                                  file=prof.source)
    section["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
    return Program("cnc", tuple(files), section, tp), {"gcode": section}


MAX_MILL_SAMPLES = 30_000_000     # the densest heightmap the toolpath and simulation take


def _fine_enough(relief, cnc, s: toolpath.Settings) -> tuple[Any, dict[str, Any] | None]:
    """The relief sampled at least as finely as the finishing step-over.

    Scan lines lie on the heightmap's rows, so a painting of 800 px milled 600 mm wide
    (0.75 mm a pixel) would be finished at 0.75 mm instead of the ball's 0.3 mm: scallops six
    times deeper, and a simulation on the same grid that cannot see them. Resampled k times
    denser (`Relief.refined`), within `MAX_MILL_SAMPLES`.
    """
    stepover = s.stepover_mm if s.stepover_mm is not None else \
        toolpath.pick_tools(cnc, s)[1].stepover_mm
    mm = relief.mm_per_px
    if not stepover > 0 or mm <= stepover * 1.02:
        return relief, None
    rows, cols = relief.z.shape
    k = math.ceil(mm / stepover - 1e-9)
    k = max(1, min(k, int(math.sqrt(MAX_MILL_SAMPLES / (rows * cols)))))
    if k == 1:
        return relief, None
    fine = relief.refined(k)
    note = {"from_mm_per_px": round(mm, 4), "mm_per_px": round(fine.mm_per_px, 4),
            "why": f"the heightmap's {mm:.3g} mm pixel is coarser than the finishing "
                   f"step-over ({stepover:g} mm): resampled {k}x, heights bilinear"}
    if fine.mm_per_px > stepover * 1.02:
        note["warning"] = (f"step-over {fine.mm_per_px:.3g} mm, coarser than the "
                           f"{stepover:g} mm asked: the relief would pass {MAX_MILL_SAMPLES:,} "
                           "samples sampled finer")
    return fine, note


def cnc_report(tp: Toolpath, files: list[Path], rapid: float) -> dict[str, Any]:
    passes = []
    for p in tp.passes:
        length, secs = pass_time(p, tp.safe_z_mm, rapid)
        passes.append({
            "tool": p.tool.name, "shape": p.tool.shape, "diameter_mm": p.tool.diameter_mm,
            "role": p.role, "direction": p.direction, "stepover_mm": round(p.stepover_mm, 4),
            **({"below_contact_mm": [-v for v in p.levels_mm]} if p.role == "rest" else
               {"levels_mm": list(p.levels_mm)}), "runs": len(p.runs),
            "points": int(sum(len(r) for r in p.runs)), "cut_length_mm": round(length, 1),
            "time_s": round(secs, 1), "feed_mm_min": p.tool.feed_mm_min,
            "spindle_rpm": p.tool.spindle_rpm})
    infos = [info(f, rapid) for f in files]
    total = sum(i["estimated_time_s"] for i in infos)
    return {
        "machine": "cnc",
        "dialect": "GRBL 1.1",
        "files": [f.name for f in files],
        "origin": "X0 Y0 = the relief's lower-left corner; Z0 = stock top = highest point",
        "stock_mm": list(tp.stock_mm),
        "relief_thickness_mm": round(tp.z_top_mm, 3),
        "deepest_cut_mm": round(-min(float(r[:, 2].min()) for p in tp.passes for r in p.runs), 3),
        "passes": passes,
        "lines": sum(i["lines"] for i in infos),
        "bytes": sum(f.stat().st_size for f in files),
        "bounds_mm": infos[0]["bounds_mm"] if len(infos) == 1 else [i["bounds_mm"] for i in infos],
        "cutting_time_s": round(total, 1),
        "cutting_time": hms(total),
        "rapid_mm_min": rapid,
        **({"note": tp.report} if tp.report else {}),
        **({"warnings": list(tp.warnings)} if tp.warnings else {}),
        **({"zero_after_roughing": gcode_mod.zero_hint(tp)}
           if any(p.role == "rough" for p in tp.passes) else {}),
        **({"touch_off": {"x_mm": tp.touch_off_mm[0], "y_mm": tp.touch_off_mm[1],
                          "width_mm": tp.touch_off_mm[2], "z_mm": tp.touch_off_mm[3],
                          "why": "zero the tool after roughing here: the stock top roughing "
                                 "left uncut" if tp.touch_off_mm[3] == 0 else
                                 "touch the tool off here and set Z to z_mm: the floor of "
                                 "roughing's last level (no usable stock top is left)"}}
           if tp.touch_off_mm else {}),
    }


def load(ctx: Any) -> Program:
    """The Program a previous build published in ctx.out_dir (the stage protocol's load)."""
    rep = read_report(ctx.out_dir).get("gcode")
    if not isinstance(rep, dict):
        raise StiacciatoError("no G-code built yet: run `stiacciato gcode JOB`",
                              file=ctx.out_dir)
    files = tuple(ctx.out_dir / f for f in rep.get("files", []))
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise StiacciatoError("G-code file missing: rebuild with `stiacciato gcode JOB`",
                              file=missing[0])
    kind = {"fdm": "fdm", "cnc": "cnc"}.get(rep.get("machine", ""), "none")
    return Program(kind, files, rep)
