"""Synthetic reliefs and tools for the fab tests (no pipeline needed)."""

from __future__ import annotations

import numpy as np

from stiacciato.profiles import Cnc, Tool
from stiacciato.relief.model import Relief


def tool(shape: str = "ball", d: float = 3.0, **kw) -> Tool:
    vals = dict(name=f"{shape}{d:g}", shape=shape, diameter_mm=d, angle_deg=kw.pop("angle", 0.0),
                flute_length_mm=20.0, stepdown_mm=2.0, stepover_mm=0.3 if shape != "flat" else 2.4,
                feed_mm_min=1500.0, plunge_mm_min=300.0, spindle_rpm=18000.0,
                role="finish" if shape != "flat" else "rough")
    vals.update(kw)
    return Tool(**vals)


def relief(z: np.ndarray, mm: float, base: float | None = None) -> Relief:
    z = np.asarray(z, dtype=np.float32)
    b = float(z.min()) if base is None else base
    return Relief(z=z, mm_per_px=mm, base_mm=b, depth_mm=float(z.max()) - b,
                  labels=np.zeros(z.shape, np.int32), names=())


def dome_and_box(mm: float = 0.2, rows: int = 200, cols: int = 260) -> Relief:
    """A 3 mm plate with a spherical cap and a raised box (vertical walls): slopes and cliffs."""
    yy, xx = np.mgrid[0:rows, 0:cols] * mm
    z = np.full((rows, cols), 3.0, np.float32)
    r = np.hypot(xx - cols * mm * 0.3, yy - rows * mm * 0.45)
    cap = np.sqrt(np.maximum(15.0 ** 2 - r * r, 0)) * 0.35
    z += cap.astype(np.float32)
    z[int(rows * 0.6): int(rows * 0.85), int(cols * 0.55): int(cols * 0.9)] += 4.0
    return relief(z, mm, 3.0)


def cnc(*tools: Tool, stock: float = 20.0, tol: float = 0.05) -> Cnc:
    return Cnc(safe_z_mm=5.0, stock_thickness_mm=stock,
               tools=tools or (tool("flat", 6.0), tool("ball", 3.0)), tolerance_mm=tol)


def ball_rise(r_mm, radius: float = 1.5):
    """Height of a ball's surface above its tip at r from its axis: R - sqrt(R^2 - r^2)."""
    return radius - np.sqrt(radius * radius - np.asarray(r_mm, dtype=np.float64) ** 2)


def grooves(widths: tuple[int, ...], depths: tuple[float, ...], mm: float = 0.1, rows: int = 40,
            gap: int = 30, top: float = 3.0) -> tuple[Relief, list[slice]]:
    """A plate with straight grooves the length of it (columns), `gap` pixels of plate between
    them and beside them: the grooves' column slices too."""
    cols = gap + sum(w + gap for w in widths)
    z = np.full((rows, cols), top, np.float32)
    where, c = [], gap
    for w, d in zip(widths, depths):
        z[:, c: c + w] = np.float32(top - d)
        where.append(slice(c, c + w))
        c += w + gap
    return relief(z, mm, float(z.min())), where


def disk_rects(disk: np.ndarray) -> list[tuple[int, int]]:
    """A centred disk kernel as the union of rectangles (half-height, half-width), one per
    distinct row half-width s: the rows where the disk is at least 2s+1 wide. Exact, since
    row widths never grow away from the centre. (`tools.disk_rects` until the flat morphology
    went row by row; test_fab_exact's reference uses it now.)"""
    w = disk.shape[0] // 2
    span = (disk.sum(axis=1).astype(int) - 1) // 2
    dist = np.abs(np.arange(-w, w + 1))
    return [(int(dist[span >= s].max()), int(s)) for s in sorted(set(span.tolist())) if s >= 0]
