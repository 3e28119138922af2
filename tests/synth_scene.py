"""Small synthetic heightmaps for the relief and mesh tests (no job loader needed)."""

from __future__ import annotations

import numpy as np

from stiacciato.scene.model import Heightmap, Plane


def _plane(label: str, index: int, kind: str, master: str | None, g_ref: float,
           pixels: int, depth: int = 0, main: bool = False) -> Plane:
    return Plane(label=label, index=index, type=kind, classified="declared", master=master,
                 contact=None, reference=(0.0, 0.0), g_ref=g_ref, depth=depth, pixels=pixels,
                 main=main)


def piazza(rows: int = 240, cols: int = 320) -> Heightmap:
    """A floor ramp to the horizon, a left wall ramp on it, a figure standing on the floor and an
    angel floating in the sky (non-touching): steps, ramps and the background, like a painting."""
    yv, xv = rows * 0.3, cols * 0.55
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    g = np.zeros((rows, cols))
    labels = np.zeros((rows, cols), np.int32)
    floor = y > yv + 2
    g_floor = (y - yv) / (rows - 1 - yv)
    g[floor], labels[floor] = g_floor[floor], 1
    # left wall: vertical-left plane meeting the floor along the line through its corner
    xl = 0.0
    wall = (x < cols * 0.2) & (y > yv * 0.2) & (y < yv + (xv - x) * (rows - 1 - yv) / xv)
    g_wall = (xv - x) / xv * 1.0
    g[wall], labels[wall] = g_wall[wall], 2
    # figure: frontal, standing on the floor at row r_foot + 1
    r0, r1, c0, c1 = int(rows * 0.45), int(rows * 0.8), int(cols * 0.55), int(cols * 0.7)
    fig = np.zeros_like(floor)
    fig[r0:r1, c0:c1] = True
    g_fig = (r1 - yv) / (rows - 1 - yv)
    g[fig], labels[fig] = g_fig, 3
    # angel: frontal, floating in the sky, given height 0.35
    a0, a1, b0, b1 = int(rows * 0.05), int(rows * 0.22), int(cols * 0.6), int(cols * 0.85)
    angel = np.zeros_like(floor)
    angel[a0:a1, b0:b1] = True
    g[angel], labels[angel] = 0.35, 4
    del xl
    g = np.clip(g, 0.0, 1.0).astype(np.float32)
    planes = (
        _plane("floor", 1, "horizontal-lower", None, 1.0, int((labels == 1).sum()), main=True),
        _plane("wall", 2, "vertical-left", "floor", 1.0, int((labels == 2).sum()), depth=1),
        _plane("figure", 3, "frontal", "floor", float(g_fig), int((labels == 3).sum()), depth=1),
        _plane("angel", 4, "frontal", None, 0.35, int((labels == 4).sum())),
    )
    return Heightmap(g=g, labels=labels, planes=planes, vanishing_point=(xv, yv))


def steps(step_g: float, rows: int = 60, cols: int = 80) -> Heightmap:
    """Background, a non-touching plate at G = 0.5 and a non-touching block on it at 0.5 + step."""
    g = np.zeros((rows, cols), np.float32)
    labels = np.zeros((rows, cols), np.int32)
    g[10:50, 10:70], labels[10:50, 10:70] = 0.5, 1
    g[20:40, 25:55], labels[20:40, 25:55] = 0.5 + step_g, 2
    planes = (
        _plane("plate", 1, "frontal", None, 0.5, int((labels == 1).sum())),
        _plane("block", 2, "frontal", None, 0.5 + step_g, int((labels == 2).sum())),
    )
    return Heightmap(g=g, labels=labels, planes=planes, vanishing_point=(40.0, -100.0))
