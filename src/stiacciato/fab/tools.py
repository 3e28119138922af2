"""Tool shapes and tool compensation: where the tool tip may go without cutting the target.

A tool of radius R is described by its profile p(r), the height of its cutting surface above its
tip at distance r from the axis (flat: 0, ball: R - sqrt(R^2 - r^2), V: r / tan(angle / 2)).
With its tip at height t over (x, y) the tool touches the surface s where
t + p(|d|) = s(x + d), so the lowest safe tip is

    t(x) = max over |d| <= R of  s(x + d) - p(|d|)           (grey dilation with -p)

and the surface the tool leaves when swept over tip heights t is the dual grey erosion

    m(q) = min over |d| <= R of  t(q - d) + p(|d|).

Both are computed exactly on the pixel grid, vectorised: the footprint is split into rings of
offsets at the same distance (so p is one constant per ring) and each ring is a flat
`cv2.dilate`/`cv2.erode` with that ring as kernel, which OpenCV runs in SIMD. A 3 mm ball at
0.1 mm per pixel has 709 offsets but only 87 rings. The image border replicates the edge
(conservative: the tool never dips past the relief's edge height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import StiacciatoError
from ..profiles import Tool

BIG = np.float32(1e9)  # "no tool here" in a tip field; finite so OpenCV arithmetic stays exact


def profile_mm(tool: Tool, r_mm: np.ndarray) -> np.ndarray:
    """Height of the tool's cutting surface above its tip at radius r (inside the footprint)."""
    radius = tool.diameter_mm / 2.0
    r = np.asarray(r_mm, dtype=np.float64)
    if tool.shape == "flat":
        return np.zeros_like(r)
    if tool.shape == "ball":
        return radius - np.sqrt(np.maximum(radius * radius - r * r, 0.0))
    if tool.shape == "v":
        return r / math.tan(math.radians(tool.angle_deg) / 2.0)
    raise StiacciatoError(f"tool '{tool.name}': unknown shape '{tool.shape}'")


@dataclass(frozen=True)
class Rings:
    """The tool footprint on the grid, grouped by distance: kernels[k] at height heights[k]."""

    kernels: tuple[np.ndarray, ...]   # uint8 (2w+1, 2w+1) masks, centre anchored
    heights: tuple[float, ...]        # p(r) of each ring, mm
    half_px: int                      # w: footprint half-width in pixels


def rings(tool: Tool, mm_per_px: float) -> Rings:
    """Split the tool's footprint into rings of equal distance (exact: one p value per ring)."""
    radius_px = tool.diameter_mm / 2.0 / mm_per_px
    w = int(math.floor(radius_px + 1e-9))
    yy, xx = np.mgrid[-w: w + 1, -w: w + 1]
    r2 = yy * yy + xx * xx
    inside = r2 <= radius_px * radius_px + 1e-9
    if tool.shape == "flat":  # one flat disk: p = 0 everywhere
        return Rings((inside.astype(np.uint8),), (0.0,), w)
    kernels, heights = [], []
    for v in np.unique(r2[inside]):
        kernels.append((r2 == v).astype(np.uint8))
        heights.append(float(profile_mm(tool, np.sqrt(v) * mm_per_px)))
    return Rings(tuple(kernels), tuple(heights), w)


def tip_between(surface: np.ndarray, tool: Tool, mm_per_px: float, rows: np.ndarray,
                cols: np.ndarray, chunk: int = 16384) -> np.ndarray:
    """Tip heights half-way between pixel (row, col) and (row, col + 1), at the given points only.

    Every surface sample is nearer to one of the two pixels than to the point between them, so
    this never exceeds the higher of their tips; it only matters where they differ much, and is
    computed there alone (a gather per footprint offset over those points).
    """
    return _tips(surface, tool, mm_per_px, rows, cols, 0.5, chunk)


def tip_at(surface: np.ndarray, tool: Tool, mm_per_px: float, rows: np.ndarray,
           cols: np.ndarray, chunk: int = 16384) -> np.ndarray:
    """`compensate` at the given pixels only: for a few points, not worth a whole-grid pass."""
    return _tips(surface, tool, mm_per_px, rows, cols, 0.0, chunk)


def tip_footprint(tool: Tool, mm_per_px: float, shift: float
                  ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The footprint round (row, col + shift): its half-width w in pixels, each offset's row
    and column, its squared distance (pixels) and its height (float32), row by row."""
    radius_px = tool.diameter_mm / 2.0 / mm_per_px
    w = int(math.floor(radius_px + 0.5 + 1e-9))
    dy, dx = np.mgrid[-w: w + 1, -w: w + 2]
    r2 = dy * dy + (dx - shift) ** 2
    inside = r2 <= radius_px * radius_px + 1e-9
    heights = profile_mm(tool, np.sqrt(r2[inside]) * mm_per_px).astype(np.float32)
    return w, dy[inside], dx[inside], r2[inside], heights


def padded(surface: np.ndarray, w: int, rows: np.ndarray, cols: np.ndarray
           ) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """The surface padded by w + 1 (its edges repeated) and flattened, its row length, and
    the points' rows and columns in it."""
    s = np.pad(np.asarray(surface, dtype=np.float32), w + 1, mode="edge")
    return (s.ravel(), s.shape[1], np.asarray(rows, dtype=np.int64) + w + 1,
            np.asarray(cols, dtype=np.int64) + w + 1)


def _tips(surface: np.ndarray, tool: Tool, mm_per_px: float, rows: np.ndarray,
          cols: np.ndarray, shift: float, chunk: int) -> np.ndarray:
    """Lowest safe tips at (row, col + shift): a gather per footprint offset.

    Offsets at the same distance share a height, so each such group takes its max first and
    its height off once (exact: rounding s - h is monotone in s); each gather reads a view of
    the padded surface shifted by its offset into a buffer, with no index arithmetic and no
    temporaries (the rest levels' mid-points and links spent 12 s here on the 24 MP
    Masolino relief)."""
    w, offs_y, offs_x, r2, heights = tip_footprint(tool, mm_per_px, shift)
    flat, width, rows, cols = padded(surface, w, rows, cols)
    out = np.full(len(rows), -np.inf, dtype=np.float32)
    offs = offs_y * width + offs_x
    first = int(offs.min())
    _, group = np.unique(r2, return_inverse=True)
    by_height = [(offs[k] - first, heights[k[0]]) for k in
                 (np.flatnonzero(group == g) for g in range(int(group.max()) + 1))]
    val = np.empty(min(chunk, len(rows)), dtype=np.float32)
    tmp = np.empty_like(val)
    for lo in range(0, len(rows), chunk):
        base = rows[lo: lo + chunk] * width + cols[lo: lo + chunk] + first
        acc = out[lo: lo + chunk]
        v, t = val[: len(acc)], tmp[: len(acc)]
        for shifted, h in by_height:
            np.take(flat[shifted[0]:], base, out=v, mode="clip")
            for o in shifted[1:]:
                np.take(flat[o:], base, out=t, mode="clip")
                np.maximum(v, t, out=v)
            np.subtract(v, h, out=v)
            np.maximum(acc, v, out=acc)
    return out


BAND_ROWS = 64  # rows per band: the working set of all rings stays in cache (2-3x faster)


FLAT_BAND_ROWS = 128   # a flat tool's bands: its halo is two radii of rows (88 for 6 mm)


def _flat_morph(src: np.ndarray, disk: np.ndarray, dilate: bool) -> np.ndarray:
    """A flat tool's disk, row by row: each disk row dy spans |dx| <= a(dy), so the max (min)
    over it is the row-window max of half-width a(dy) read dy rows away. The windows grow one
    column a side at a time (two ops each) and every disk row adds one op, band by band: about
    4 w ops a pixel, where the disk as rectangles (26 of them for a 6 mm end mill at 0.067 mm
    a pixel; tests/test_fab_exact.py keeps that as its reference) ran each separably at
    2 h + 2 s + 2. The image is padded as OpenCV's borders are (edges repeated for a dilation,
    BIG round an erosion), so every output reads the same pixels as the disk kernel did: the
    same value, to the bit."""
    w = disk.shape[0] // 2
    half = ((disk.sum(axis=1).astype(int) - 1) // 2).tolist()   # a(dy), row i = dy + w
    rows, cols = src.shape
    op = np.maximum if dilate else np.minimum
    pad = np.pad(src, w, mode="edge") if dilate else \
        np.pad(src, w, mode="constant", constant_values=BIG)
    at: dict[int, list[int]] = {}
    for i, a in enumerate(half):
        if a >= 0:
            at.setdefault(a, []).append(i)
    out = np.empty_like(src)
    for r0 in range(0, rows, FLAT_BAND_ROWS):
        r1 = min(rows, r0 + FLAT_BAND_ROWS)
        part = pad[r0: r1 + 2 * w]          # the band's rows with w rows of halo each side
        win = part[:, w: w + cols].copy()   # the row-window of half-width 0
        acc = out[r0:r1]
        first = True
        for a in range(max(at) + 1):
            if a:
                op(win, part[:, w - a: w - a + cols], out=win)
                op(win, part[:, w + a: w + a + cols], out=win)
            for i in at.get(a, ()):         # band row k reads window row k + i (dy = i - w)
                if first:
                    acc[...] = win[i: i + r1 - r0]
                    first = False
                else:
                    op(acc, win[i: i + r1 - r0], out=acc)
    return out


def _morph(src: np.ndarray, rg: Rings, dilate: bool,
           where: np.ndarray | None = None) -> np.ndarray:
    """max (dilate) of src - p, or min (erode) of src + p, over the rings, band by band.

    Each band carries `half_px` halo rows each side, so its inner rows are exact; only the
    image's own top and bottom edges see the border rule. An erosion works only on the columns
    within w of a visited pixel (the rest is BIG, as the full kernel would leave it: on the
    24 MP Masolino relief the rest levels visit a few per mille of the pixels). A dilation
    given `where` computes only the bands and column spans holding a pixel of it (each span
    read with w halo columns, so exact there) and leaves src elsewhere. A flat tool (one ring,
    p = 0) goes row by row instead (`_flat_morph`).
    """
    if rg.heights == (0.0,):
        return _flat_morph(src, rg.kernels[0], dilate)
    rows, ncols = src.shape
    w = rg.half_px
    out = np.empty_like(src) if where is None else src.copy()
    for r0 in range(0, rows, BAND_ROWS):
        r1 = min(rows, r0 + BAND_ROWS)
        a, b = max(0, r0 - w), min(rows, r1 + w)
        part = src[a:b]
        if dilate:
            spans = [(0, ncols)] if where is None else \
                _spans(where[r0:r1].any(axis=0), 0, 8 * w)
            for s, e in spans:      # each span with its halo: exact on [s, e)
                lo, hi = max(s - w, 0), min(e + w, ncols)
                acc = _rings(part[:, lo:hi], rg, True, r0 - a, r1 - a)
                out[r0:r1, s:e] = acc[:, s - lo: e - lo]
            continue
        # a sweep's tips are sparse (scan lines; rest passes beside walls): farther than w
        # from every visited pixel it leaves BIG, so erode only round them
        out[r0:r1] = BIG
        spans = _spans((part < BIG).any(axis=0), w, 2 * w)
        if not spans:
            continue
        acc = _rings(part[:, spans[0][0]:spans[0][1]] if len(spans) == 1 else
                     np.concatenate([part[:, s:e] for s, e in spans], axis=1), rg, False,
                     r0 - a, r1 - a)
        k = 0
        for s, e in spans:          # the spans side by side in acc, back to their columns
            out[r0:r1, s:e] = acc[:, k: k + e - s]
            k += e - s
    return out


def _rings(part: np.ndarray, rg: Rings, dilate: bool, top: int, bottom: int) -> np.ndarray:
    """One band: each ring a flat dilation (erosion) of `part`, less (plus) its height; rows
    [top, bottom) only (the rest is the band's halo, which its caller drops: the heights and
    the running max are not spent on it)."""
    acc: np.ndarray | None = None
    for kernel, h in zip(rg.kernels, rg.heights):
        if dilate:
            d = cv2.dilate(part, kernel, borderType=cv2.BORDER_REPLICATE)[top:bottom]
            if h:
                cv2.subtract(d, h, dst=d)
            acc = d if acc is None else cv2.max(acc, d, dst=acc)
        else:
            d = cv2.erode(part, kernel, borderType=cv2.BORDER_CONSTANT,
                          borderValue=float(BIG))[top:bottom]
            if h:
                cv2.add(d, h, dst=d)
            acc = d if acc is None else cv2.min(acc, d, dst=acc)
    assert acc is not None
    return acc


def _spans(used: np.ndarray, margin: int, gap: int) -> list[tuple[int, int]]:
    """Column spans [s, e) within `margin` of a `used` column, split where used columns lie
    more than `gap` apart. An erosion's spans (margin w, gap 2w) can be eroded side by side:
    each span's outer w columns are BIG, so across a seam a kernel reads BIG, as it would in
    the gap; on the Masolino relief at 24 MP the rest levels' sweeps shrink 4-5x this way."""
    cols = np.flatnonzero(used)
    if not len(cols):
        return []
    brk = np.flatnonzero(np.diff(cols) > gap)
    first = np.concatenate(([cols[0]], cols[brk + 1])) - margin
    last = np.concatenate((cols[brk], [cols[-1]])) + margin + 1
    return list(zip(np.maximum(first, 0).tolist(), np.minimum(last, len(used)).tolist()))


def compensate(surface: np.ndarray, tool: Tool, mm_per_px: float,
               where: np.ndarray | None = None) -> np.ndarray:
    """Lowest tip height at every grid point that keeps the tool out of `surface` (grey dilation);
    given a mask `where`, exact at its pixels (and the bands and spans round them) only: the
    rest is left at the surface, which is below the tip."""
    s = np.ascontiguousarray(surface, dtype=np.float32)
    return _morph(s, rings(tool, mm_per_px), dilate=True, where=where)


def sweep(tips: np.ndarray, tool: Tool, mm_per_px: float) -> np.ndarray:
    """Surface the tool leaves when its tip visits `tips` (BIG where it never goes): grey erosion."""
    t = np.ascontiguousarray(tips, dtype=np.float32)
    return _morph(t, rings(tool, mm_per_px), dilate=False)
