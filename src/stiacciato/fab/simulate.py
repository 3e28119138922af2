"""The simulated cut: sweep every tool along the generated path over the stock, compare.

Each run's segments are sampled at every pixel they cross, in the same rounded coordinates the
G-code carries, giving each tool a field of tip heights; the tool's grey erosion of that field
(tools.sweep) is the surface it leaves. The machined surface is the stock top cut by every tool.
Against the target: the largest gouge (target above machined), RMS deviation, the share of the
area within 0.1 mm, and the material left where the finishing tool cannot reach at all (the
morphological opening of the target by the tool, minus the target), told apart from what the
step-over leaves (scallops).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ..files import write_image
from ..relief.model import Relief
from .model import Pass, Toolpath
from .tools import BIG, compensate, sweep

NEAR_MM = 0.1


@dataclass(frozen=True)
class Simulation:
    machined: np.ndarray        # float32 (rows, cols), relief frame (z above the back), mm
    target: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)


def tip_field(runs, shape: tuple[int, int], mm_per_px: float) -> np.ndarray:
    """Lowest tip height each pixel sees from these runs (BIG where the tool never passes)."""
    rows, cols = shape
    field_ = np.full(rows * cols, BIG, dtype=np.float32)
    for run in runs:
        if len(run) == 0:
            continue
        c = run[:, 0] / mm_per_px
        r = (rows - 1) - run[:, 1] / mm_per_px
        z = run[:, 2]
        if len(run) == 1:
            ci, ri, zi = c, r, z
        else:
            seg = np.maximum(np.ceil(np.maximum(np.abs(np.diff(c)), np.abs(np.diff(r))) - 0.02), 1)
            seg = seg.astype(np.int64)
            start = np.repeat(np.arange(len(seg)), seg)
            offs = np.arange(int(seg.sum())) - np.repeat(np.cumsum(seg) - seg, seg)
            t = offs / np.repeat(seg, seg)
            ci = np.append(c[start] + (c[start + 1] - c[start]) * t, c[-1])
            ri = np.append(r[start] + (r[start + 1] - r[start]) * t, r[-1])
            zi = np.append(z[start] + (z[start + 1] - z[start]) * t, z[-1])
        ii = np.clip(np.rint(ri).astype(np.int64), 0, rows - 1)
        jj = np.clip(np.rint(ci).astype(np.int64), 0, cols - 1)
        np.minimum.at(field_, ii * cols + jj, zi.astype(np.float32))
    return field_.reshape(rows, cols)


def swept(p: Pass, shape: tuple[int, int], mm_per_px: float) -> np.ndarray:
    """The surface one pass leaves of an unbounded stock (work Z): its tool swept along it."""
    return sweep(tip_field(p.runs, shape, mm_per_px), p.tool, mm_per_px)


def simulate(relief: Relief, tp: Toolpath, tolerance_mm: float) -> Simulation:
    """Cut the stock with every pass and measure the result against the relief."""
    shape = tp.shape
    mm_per_px = tp.mm_per_px
    target = np.asarray(relief.z, dtype=np.float32) - np.float32(tp.z_top_mm)   # work frame
    machined = np.zeros(shape, dtype=np.float32)                                # stock top
    finish = None
    cuts = []       # per pass: the thickest layer it takes off anywhere (one level: its depth of cut)
    for p in tp.passes:
        left = swept(p, shape, mm_per_px)
        cuts.append({"tool": p.tool.name, "role": p.role, "direction": p.direction,
                     "removed_mm": round(float(max(0.0, (machined - left).max())), 3),
                     "stepdown_mm": p.tool.stepdown_mm})
        np.minimum(machined, left, out=machined)
        if p.role == "finish":
            finish = p.tool
    dev = machined - target
    gouge = float(max(0.0, -dev.min()))
    report: dict[str, Any] = {
        "max_gouge_mm": round(gouge, 4),
        "tolerance_mm": tolerance_mm,
        "gouges_within_tolerance": gouge <= tolerance_mm + 1e-6,
        "rms_deviation_mm": round(float(np.sqrt(np.mean(dev.astype(np.float64) ** 2))), 4),
        "within_0.1mm_share": round(float(np.mean(np.abs(dev) <= NEAR_MM)), 4),
        "max_material_left_mm": round(float(max(0.0, dev.max())), 4),
        "cuts": cuts,
    }
    if finish is not None:
        # What no path of this tool could remove: the opening of the target by the tool.
        tips = tp.finish_tips            # the plan's own, of this target and tool
        if tips is None or tips.shape != target.shape:
            tips = compensate(target, finish, mm_per_px)
        reach = sweep(tips, finish, mm_per_px)
        unreach = (reach - target) > NEAR_MM
        report["unreachable_share"] = round(float(unreach.mean()), 4)
        report["unreachable_area_mm2"] = round(float(unreach.sum()) * mm_per_px * mm_per_px, 1)
        extra = machined - reach       # what the scan lines' spacing leaves above the reachable
        report["left_by_stepover_max_mm"] = round(float(max(0.0, extra.max())), 4)
        report["left_by_stepover_share"] = round(float(np.mean(extra > NEAR_MM)), 5)
    return Simulation(machined=machined + np.float32(tp.z_top_mm),
                      target=target + np.float32(tp.z_top_mm), report=report)


def shade(z: np.ndarray, mm_per_px: float) -> np.ndarray:
    """Hill-shaded 8-bit image of a height field, lit from the upper left (as a hand reads it)."""
    gy, gx = np.gradient(z.astype(np.float32) * 3.0, mm_per_px)   # 3x exaggerated, as lit clay
    nz = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    light = np.array([-1.0, 1.0, 1.5])
    light /= np.linalg.norm(light)
    # image rows go down, so the surface's +y is -row
    lum = (light[0] * -gx * nz + light[1] * gy * nz + light[2] * nz)
    return np.clip(255 * (lum - 0.2) / 0.8, 0, 255).astype(np.uint8)


def write_png(path, sim: Simulation, mm_per_px: float, max_side: int = 1600,
              turned: bool = False) -> None:
    """out/cnc-sim.png: the machined surface shaded (left) beside the target (right).

    A relief milled `turned` (`Relief.turned`) is turned back after shading, so the picture
    stands upright like the relief's other previews while its light still falls as on the bed.
    """
    a, b = shade(sim.machined, mm_per_px), shade(sim.target, mm_per_px)
    if turned:
        a, b = (np.ascontiguousarray(np.rot90(x, 1)) for x in (a, b))
    h, w = a.shape
    scale = min(1.0, max_side / max(h, w))
    if scale < 1.0:
        size = (max(1, int(w * scale)), max(1, int(h * scale)))
        a = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
        b = cv2.resize(b, size, interpolation=cv2.INTER_AREA)
    gap = np.full((a.shape[0], max(4, a.shape[1] // 50)), 255, np.uint8)
    img = np.hstack([a, gap, b])
    cv2.putText(img, "machined", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, 0, 2)
    cv2.putText(img, "target", (a.shape[1] + gap.shape[1] + 8, 24), cv2.FONT_HERSHEY_SIMPLEX,
                0.7, 0, 2)
    write_image(path, img)
