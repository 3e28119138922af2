"""Livewire polygons (paper 2.1.1, its reference [25]): a few seeds, the boundary from the picture.

A LabelMe polygon with `"livewire": true` in its `flags` is a closed loop of seeds; between
consecutive seeds the region's boundary is the cheapest path through the picture's edges, found
with OpenCV's intelligent scissors (`cv2.segmentation.IntelligentScissorsMB`, Mortensen &
Barrett's livewire). Headless, the snapping happens at load time, deterministically.

Speed on a 24 MP painting with hundreds of seeds: the edge features (Canny, gradient direction
and magnitude) are computed once per region, over the seeds' bounding box padded; each seed
pair's shortest path (Dijkstra inside the scissors) then runs only in a window around that pair,
cut from those features, never over the whole picture.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import StiacciatoError

PAD = 24              # pixels around a region's seeds where its boundary may run
PAIR_PAD = 0.4        # a pair's window: its box widened by this share of the seed distance ...
PAIR_PAD_MIN = 12     # ... and at least this many pixels
SEED_SNAP = 3         # a seed moves to the strongest edge within this radius (pixels)
BORDER = 1.0          # a seed this near the picture's edge (pixels) is on it: the edge is the
                      # boundary there, so it is not snapped, and two on one edge join straight
SIMPLIFY = 0.5        # the snapped pixel path is simplified to within this (pixels)
SPUR_STEPS = 64       # a spur (the path out to a seed off the edge and back) is this long at most
SPUR_WIDTH = 1.0      # ... and no wider than this on average (pixels): a hair, not a lobe
GRAD_TOP = 99.5       # gradient magnitude cost reaches 0 at this percentile of the crop's


def features(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The scissors' features for a crop: non-edge {0,1} u8, unit gradient f32x2, magnitude cost
    f32 in [0, 1]; and the gradient magnitude itself (for snapping seeds).

    Gradients are taken per channel after a light blur (paint texture and JPEG noise are not
    edges), keeping at each pixel the channel with the strongest one, so a boundary between two
    colours of equal brightness still counts. Edges are Canny's on that magnitude, with
    thresholds from its own distribution so that dark and light paintings behave alike.
    """
    channels = image[..., None] if image.ndim == 2 else image[..., :3]
    scale = 255.0 / 65535.0 if image.dtype == np.uint16 else 1.0
    gx = gy = mag2 = None
    for c in range(channels.shape[2]):          # one channel at a time: 24 MP crops fit in memory
        ch = cv2.GaussianBlur(channels[..., c].astype(np.float32) * np.float32(scale), (0, 0), 1.0)
        cx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=3)
        cy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=3)
        m2 = cx * cx + cy * cy
        if mag2 is None:
            gx, gy, mag2 = cx, cy, m2
        else:
            better = m2 > mag2
            np.copyto(gx, cx, where=better)
            np.copyto(gy, cy, where=better)
            np.copyto(mag2, m2, where=better)
    mag = np.sqrt(mag2)
    top = float(np.percentile(mag, GRAD_TOP)) or 1.0
    hi = max(float(np.percentile(mag, 90)), 1e-3)
    edges = cv2.Canny(gx.astype(np.int16), gy.astype(np.int16), 0.4 * hi, hi, L2gradient=True)
    non_edge = (edges == 0).astype(np.uint8)
    safe = np.where(mag > 1e-6, mag, 1.0)
    direction = np.dstack([np.where(mag > 1e-6, gx / safe, 1.0),
                           np.where(mag > 1e-6, gy / safe, 0.0)]).astype(np.float32)
    cost = (1.0 - np.minimum(mag / top, 1.0)).astype(np.float32)
    return non_edge, direction, cost, mag


def _path(feats: tuple[np.ndarray, ...], a: np.ndarray, b: np.ndarray, box: tuple[int, int, int, int]
          ) -> np.ndarray:
    """The livewire path (pixels, int) from seed a to seed b inside box (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    non_edge, direction, cost = (np.ascontiguousarray(f[y0:y1, x0:x1]) for f in feats[:3])
    tool = cv2.segmentation.IntelligentScissorsMB()
    tool.setWeights(0.43, 0.43, 0.14)               # Mortensen & Barrett's weights
    tool.applyImageFeatures(non_edge, direction, cost)
    src = (int(a[0]) - x0, int(a[1]) - y0)
    dst = (int(b[0]) - x0, int(b[1]) - y0)
    tool.buildMap(src)
    path = tool.getContour(dst).reshape(-1, 2).astype(np.int64)
    if len(path) and tuple(path[0]) != src:
        path = path[::-1]
    return path + np.array([x0, y0])


def _snap_seed(seed: np.ndarray, mag: np.ndarray, origin: np.ndarray, radius: int) -> np.ndarray:
    """The seed moved to the strongest gradient within `radius` (the annotator's click is rough)."""
    h, w = mag.shape
    p = np.rint(seed).astype(int) - origin
    p = np.clip(p, 0, [w - 1, h - 1])
    if radius <= 0:
        return p + origin
    xa, xb = max(p[0] - radius, 0), min(p[0] + radius + 1, w)
    ya, yb = max(p[1] - radius, 0), min(p[1] + radius + 1, h)
    win = mag[ya:yb, xa:xb]
    yy, xx = np.mgrid[ya:yb, xa:xb]
    inside = (xx - p[0]) ** 2 + (yy - p[1]) ** 2 <= radius * radius
    # strongest edge, the nearer one on a tie (deterministic)
    score = np.where(inside, win, -1.0) - 1e-6 * ((xx - p[0]) ** 2 + (yy - p[1]) ** 2)
    k = int(np.argmax(score))
    return np.array([xx.ravel()[k], yy.ravel()[k]]) + origin


def snap(image: np.ndarray, seeds: np.ndarray, *, pad: int = PAD, seed_snap: int = SEED_SNAP,
         simplify: float = SIMPLIFY) -> np.ndarray:
    """The closed boundary through `seeds` (N, 2; x, y) along the picture's edges, as (M, 2) float.

    The polygon is the concatenated seed-to-seed livewire paths, simplified to within
    `simplify` pixels (so it stays editable in LabelMe); it is not closed explicitly (LabelMe's
    convention: the last vertex joins the first).
    """
    seeds = np.asarray(seeds, dtype=np.float64).reshape(-1, 2)
    if len(seeds) < 3:
        raise StiacciatoError(f"a livewire polygon needs at least 3 seeds, not {len(seeds)}")
    h, w = image.shape[:2]
    lo = np.maximum(np.floor(seeds.min(axis=0)).astype(int) - pad, 0)
    hi = np.minimum(np.ceil(seeds.max(axis=0)).astype(int) + pad + 1, [w, h])
    if np.any(hi <= lo):          # an empty crop: cv2 would fail with an assertion, not a message
        raise StiacciatoError(f"the livewire seeds lie outside the picture ({w}x{h}): drawn on "
                              "another image?")
    crop = image[lo[1]:hi[1], lo[0]:hi[0]]
    feats = features(crop)
    mag = feats[3]
    # a figure cut by the frame: seeds on the picture's edge stay there (no painted edge runs
    # along the frame, so a livewire between two of them cut through the figure instead)
    last = np.array([w - 1, h - 1])
    near = (seeds <= BORDER) | (seeds >= last - BORDER)
    on_edge = np.any(near, axis=1)
    # onto the edge itself, not the nearest pixel: x = w - 2 is within BORDER of the last
    # column, and left there it was neither snapped nor joined straight to its neighbour
    framed = np.where(seeds <= BORDER, 0, np.where(seeds >= last - BORDER, last, np.rint(seeds)))
    local = np.array([f if edge else _snap_seed(s, mag, lo, seed_snap)
                      for s, f, edge in zip(seeds, framed, on_edge)]).astype(int) - lo
    # drop seeds that snapped onto their predecessor
    keep = np.ones(len(local), dtype=bool)
    keep[1:] = np.any(local[1:] != local[:-1], axis=1)
    local = local[keep]
    if len(local) > 1 and np.all(local[0] == local[-1]):
        local = local[:-1]
    at = local + lo       # which edges of the picture each seed lies on: left, top, right, bottom
    sides = np.hstack([at <= 0, at >= last])
    if len(local) < 3:
        raise StiacciatoError("the livewire seeds are too close together to enclose anything")
    ch, cw = crop.shape[:2]
    pieces = []
    for i in range(len(local)):
        a, b = local[i], local[(i + 1) % len(local)]
        if np.any(sides[i] & sides[(i + 1) % len(local)]):      # along the frame: straight
            pieces.append(a[None])
            continue
        m = max(PAIR_PAD_MIN, int(np.ceil(PAIR_PAD * np.hypot(*(b - a)))))
        box = (max(min(a[0], b[0]) - m, 0), max(min(a[1], b[1]) - m, 0),
               min(max(a[0], b[0]) + m + 1, cw), min(max(a[1], b[1]) + m + 1, ch))
        p = _path(feats, a, b, box)
        pieces.append(p[:-1] if len(p) > 1 else p)          # b starts the next piece
    path = np.concatenate(pieces)
    # start mid-way along the first piece: spurs hang at seeds, and one must not straddle the seam
    path = _drop_spurs(np.roll(path, -(len(pieces[0]) // 2), axis=0)).astype(np.int32)
    if simplify > 0 and len(path) > 3:
        path = cv2.approxPolyDP(path.reshape(-1, 1, 2), simplify, True).reshape(-1, 2)
    return (path + lo).astype(np.float64)


def _drop_spurs(path: np.ndarray, steps: int = SPUR_STEPS, width: float = SPUR_WIDTH
                ) -> np.ndarray:
    """The closed pixel path without its spurs: where a seed lies off the painted edge (a click
    in a flat patch, 10 px out), the path runs out to it and back along the same or the
    neighbouring pixels, and fillPoly paints that hairline into the region (a 1-px ridge on the
    relief, seen on Steenwijck's St Jerome). A stretch i..j whose ends touch (8-neighbours or
    the same pixel) and whose loop encloses at most `width` px per step of it is cut to i, j."""
    n = len(path)
    if n < 8:
        return path
    p = path.astype(np.int64)
    nxt = np.roll(p, -1, axis=0)
    twice = np.concatenate([[0], np.cumsum(p[:, 0] * nxt[:, 1] - p[:, 1] * nxt[:, 0])])
    far = np.full(n, -1)
    for d in range(3, min(steps, n - 2) + 1):           # the farthest j for each i wins
        i = np.arange(n - d)
        j = i + d
        touch = np.abs(p[i] - p[j]).max(axis=1) <= 1
        area2 = np.abs(twice[j] - twice[i] + p[j, 0] * p[i, 1] - p[j, 1] * p[i, 0])
        ok = touch & (area2 <= 2.0 * width * d / 2.0)   # area <= width x half the loop's length
        far[i[ok]] = j[ok]
    keep = np.ones(n, dtype=bool)
    i = 0
    while i < n:
        if far[i] > i:
            keep[i + 1:far[i]] = False
            i = far[i]
        else:
            i += 1
    q = p[keep]
    q = q[np.r_[True, np.any(q[1:] != q[:-1], axis=1)]]
    return q[:-1] if len(q) > 1 and np.all(q[0] == q[-1]) else q


# ---------------------------------------------------------------------------------------------
# the loader's and the build's side


def snap_shapes(image: np.ndarray, shapes: tuple[Any, ...], *, file: str | Path | None = None
                ) -> tuple[tuple[Any, ...], dict[str, list[tuple[np.ndarray, np.ndarray]]]]:
    """Shapes with livewire polygons replaced by their snapped contours, and what was snapped.

    The second value, `{label: [(seeds, contour), ...]}` in file order, is what the overview
    draws and `snapped_labelme` writes back. `file`, the LabelMe file holding the seeds, is
    what a refusal names.
    """
    out = []
    snapped: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for s in shapes:
        if s.flags.get("livewire") is True and s.shape_type == "polygon":
            try:
                contour = snap(image, s.points)
            except StiacciatoError as err:
                raise StiacciatoError(err.message, file=file, region=s.label) from None
            snapped.setdefault(s.label, []).append((np.asarray(s.points, float), contour))
            out.append(replace(s, points=contour))
        elif s.flags.get("livewire") is True:
            raise StiacciatoError(f"livewire applies to polygons, not to a {s.shape_type}",
                                  file=file, region=s.label)
        else:
            out.append(s)
    return tuple(out), snapped


def far_seeds(shapes: tuple[Any, ...], size: tuple[int, int], path: Path) -> list[str]:
    """Livewire seeds more than PAD px outside the picture: `snap` moves every seed outside
    onto the picture's edge (a figure cut by the frame), which a seed a few pixels out is; one
    this far out is a slip, and its region's edge runs where it was not drawn."""
    width, height = size
    out = []
    for s in shapes:
        if s.flags.get("livewire") is not True or s.shape_type != "polygon":
            continue
        pts = np.asarray(s.points, dtype=np.float64).reshape(-1, 2)
        beyond = np.maximum(np.maximum(-pts, pts - [width - 1, height - 1]), 0).max(axis=1)
        for k in np.flatnonzero(beyond > PAD):
            x, y = pts[k]
            out.append(f"{path.name}: shape {s.index} ('{s.label}'): livewire seed {k} at "
                       f"({x:g}, {y:g}) lies {beyond[k]:.0f} px outside the {width}x{height} "
                       "picture and was moved onto its edge: drawn on another image, or a "
                       "mistyped coordinate?")
    return out


def snapped_labelme(raw: dict[str, Any], snapped: dict[str, list[tuple[np.ndarray, np.ndarray]]],
                    *, image_path: str | None = None) -> dict[str, Any]:
    """The LabelMe document with each livewire polygon's seeds replaced by its snapped contour.

    Each becomes a plain polygon (flags.livewire false): opening the file in LabelMe shows what
    the build used, ready for correction (and, copied over the job's file, builds the same).
    `image_path` re-points imagePath, since the file lands in out/.
    """
    doc = dict(raw)
    doc["shapes"] = []
    taken = {label: 0 for label in snapped}
    for shape in raw.get("shapes", []):
        shape = dict(shape)
        flags = dict(shape.get("flags") or {})
        label = shape.get("label")
        if flags.get("livewire") is True and label in snapped and taken[label] < len(snapped[label]):
            _, contour = snapped[label][taken[label]]
            taken[label] += 1
            shape["points"] = [[round(float(x), 2), round(float(y), 2)] for x, y in contour]
            flags["livewire"] = False
            shape["flags"] = flags
        doc["shapes"].append(shape)
    if image_path is not None:
        doc["imagePath"] = image_path
    doc["imageData"] = None
    return doc


def write_snapped(out_dir: Path, labelme_path: Path, image_path: Path,
                  snapped: dict[str, list[tuple[np.ndarray, np.ndarray]]],
                  *, final_dir: Path | None = None) -> Path:
    """out/regions.snapped.json: the job's LabelMe file with livewire polygons snapped.

    Written into `out_dir`; imagePath is relative to `final_dir` (where the build publishes it,
    when it stages outputs elsewhere first), so LabelMe finds the painting from there.
    """
    import json
    import os

    from ..files import read_text, write_json

    raw = json.loads(read_text(labelme_path))    # as the loader read it: a BOM is no error
    rel = os.path.relpath(Path(image_path).resolve(), Path(final_dir or out_dir).resolve())
    path = Path(out_dir) / "regions.snapped.json"
    write_json(path, snapped_labelme(raw, snapped, image_path=Path(rel).as_posix()))
    return path
