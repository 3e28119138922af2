"""Thin slivers of background between regions: warned, never changed (the spec makes them 0).

A hand-drawn annotation often leaves a gap of a few pixels between polygons meant to touch (the
floor and a wall, a temple and the houses). The spec paints it as background, grey 0, and the
relief turns it into a narrow slot down to the base: a crack a blind visitor's fingers find and
no painting has. A background pixel is in a sliver when no disc `SLIVER_PX + 1` pixels across
fits in the background around it (a morphological opening removes it); the picture's frame
counts as a wall, so a region stopping just short of the edge leaves a sliver too.
"""

from __future__ import annotations

import cv2
import numpy as np

SLIVER_PX = 3           # widest gap warned of, in pixels of the heightmap (= the painting's)
SLIVER_MIN_LENGTH_PX = 20   # shorter ones (a wedge of sky narrowing to a point) say nothing
SLIVERS_LISTED = 10     # the longest ones get a line each, the rest a count
FRAME = "the frame"


def _disc(d: int) -> np.ndarray:
    """The digital disc d pixels across (d even: centred between pixels, 4 -> 4x4 less corners)."""
    c = (d - 1) / 2
    i, j = np.mgrid[:d, :d]
    return (((i - c) ** 2 + (j - c) ** 2) <= (d / 2) ** 2).astype(np.uint8)


def opening(mask: np.ndarray, d: int) -> np.ndarray:
    """The union of every d-disc lying inside `mask` (uint8, 0 outside it); beyond the array
    is a wall.

    cv2 dilates without reflecting the kernel, so an even disc, whose anchor cannot be central,
    is dilated with the kernel flipped and the anchor mirrored: a true opening either way."""
    k = _disc(d)
    a = d // 2
    eroded = cv2.erode(mask, k, anchor=(a, a), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return cv2.dilate(eroded, np.ascontiguousarray(k[::-1, ::-1]), anchor=(d - 1 - a, d - 1 - a),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)


def find(labels: np.ndarray, names: tuple[str, ...] | list[str]) -> list[dict]:
    """Every sliver at least SLIVER_MIN_LENGTH_PX long, longest first: its width and length in
    px, a pixel on it (x, y), its box [x0, y0, x1, y1] and the regions (or frame) along it.

    Whole-picture passes are few and in C (a compare, one opening, a labelling); the rest works
    on the sliver pixels alone, which are few, and on the boxes of the long ones."""
    lab = labels if labels.dtype in (np.int32, np.uint16, np.uint8) else labels.astype(np.int32)
    zero = cv2.compare(np.ascontiguousarray(lab), 0, cv2.CMP_EQ)      # 255 on background
    rows = np.flatnonzero(zero.max(axis=1))
    if rows.size == 0:
        return []
    cols = np.flatnonzero(zero[rows[0]:rows[-1] + 1].max(axis=0))
    # beyond the background's box is a region or the frame: a wall, as the opening treats it
    y0, x0 = int(rows[0]), int(cols[0])
    bg = np.ascontiguousarray(zero[y0:rows[-1] + 1, x0:cols[-1] + 1])
    thin = cv2.subtract(bg, opening(bg, SLIVER_PX + 1))
    count, comp = cv2.connectedComponents(thin, connectivity=8, ltype=cv2.CV_32S)
    if count == 1:
        return []
    xy = cv2.findNonZero(thin).reshape(-1, 2)
    k_at = comp[xy[:, 1], xy[:, 0]]
    order = np.argsort(k_at, kind="stable")
    xy, k_at = xy[order], k_at[order]
    area = np.bincount(k_at, minlength=count)
    start = np.concatenate(([0], np.cumsum(area)))
    found = []
    for k in np.flatnonzero(area >= SLIVER_MIN_LENGTH_PX):   # longer than its area: never
        pts = xy[start[k]:start[k + 1]]
        w = _widths(bg, pts)
        length = len(pts) / w.mean()
        if length >= SLIVER_MIN_LENGTH_PX:
            found.append((length, len(pts), w.mean(), pts + (x0, y0)))
    found.sort(key=lambda f: (-f[0], -f[1]))
    out = []
    for n, (length, _, mean_w, pts) in enumerate(found):
        item = {"width_px": max(1, int(round(mean_w))), "length_px": int(round(length)),
                "box": [int(v) for v in (*pts.min(axis=0), *pts.max(axis=0))]}
        if n < SLIVERS_LISTED:   # where and between what, for the ones given a line
            item.update(_where(labels, pts, names))
        out.append(item)
    return out


def _widths(bg: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Each sliver pixel's width: the narrowest disc that no longer fits there, less 1 (the
    discs are not nested, so the smaller ones only measure what the widest one found)."""
    m = SLIVER_PX + 1                  # every disc holding one of the pixels lies this near it
    (cx, cy), (ex, ey) = np.maximum(pts.min(axis=0) - m, 0), pts.max(axis=0) + m + 1
    crop = np.ascontiguousarray(bg[cy:ey, cx:ex])
    px, py = pts[:, 0] - cx, pts[:, 1] - cy
    w = np.full(len(pts), float(SLIVER_PX))
    for d in range(SLIVER_PX, 1, -1):
        w[opening(crop, d)[py, px] == 0] = d - 1
    return w


def _where(labels: np.ndarray, pts: np.ndarray, names) -> dict:
    """A pixel of the sliver nearest its centroid, and what lies along it: the labels around it
    (and the frame, where it runs along the edge), those touching it over at least a quarter of
    the most-touching one's contact, so that a region across its end is not named."""
    xs, ys = pts[:, 0], pts[:, 1]
    i = int(np.argmin((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2))
    h, w = labels.shape
    c0, r0 = max(0, int(xs.min()) - 1), max(0, int(ys.min()) - 1)
    c1, r1 = min(w, int(xs.max()) + 2), min(h, int(ys.max()) + 2)
    m = np.zeros((r1 - r0, c1 - c0), np.uint8)
    m[ys - r0, xs - c0] = 1
    ring = cv2.dilate(m, np.ones((3, 3), np.uint8)).astype(bool) & ~m.astype(bool)
    touch = np.bincount(labels[r0:r1, c0:c1][ring], minlength=len(names) + 1)[1:]
    contact = {names[j]: int(touch[j]) for j in np.flatnonzero(touch)}
    frame = int(np.count_nonzero(ys == 0) + np.count_nonzero(ys == h - 1)
                + np.count_nonzero(xs == 0) + np.count_nonzero(xs == w - 1))
    if frame:
        contact[FRAME] = frame
    most = max(contact.values(), default=0)
    along = sorted((n for n, c in contact.items() if 4 * c >= most),
                   key=lambda n: (n == FRAME, -contact[n], n))   # the frame last
    return {"at": [int(xs[i]), int(ys[i])], "between": along}


def warnings(labels: np.ndarray, names: tuple[str, ...] | list[str]) -> list[str]:
    """One line per sliver, the SLIVERS_LISTED longest, then how many more."""
    found = find(labels, names)
    out = []
    for s in found[:SLIVERS_LISTED]:
        quoted = [n if n == FRAME else f"'{n}'" for n in s["between"]]
        if len(quoted) == 1:
            what = f"along {quoted[0]}"
        else:
            what = f"between {', '.join(quoted[:-1])} and {quoted[-1]}"
        x, y = s["at"]
        b = s["box"]
        hint = ("a groove down to the base along the relief's edge; draw the region out to the "
                "picture's edge or a region over it" if FRAME in s["between"] else
                "a slot down to the base in the relief; close the gap or draw a region over it")
        out.append(f"background sliver {s['width_px']} px wide and {s['length_px']} px long "
                   f"{what} at ({x}, {y}) (x {b[0]}..{b[2]}, y {b[1]}..{b[3]}): {hint}")
    if len(found) > SLIVERS_LISTED:
        out.append(f"and {len(found) - SLIVERS_LISTED} more background slivers (up to "
                   f"{SLIVER_PX} px wide, at least {SLIVER_MIN_LENGTH_PX} px long)")
    return out
