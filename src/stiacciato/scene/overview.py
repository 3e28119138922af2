"""The annotator's picture: regions outlined and labelled, coloured by plane type, V, horizon,
contact points. The first thing to look at when a heightmap looks wrong."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from .model import Heightmap

MAX_SIDE = 3000   # larger paintings are drawn scaled down; labels stay legible
V_ARM = 6        # V's cross reaches this many line widths each way; its letter sits there
V_FONT = 1.4     # the letter V against the labels' font

# BGR colours by plane type
COLOURS = {
    "main": (40, 200, 40),
    "horizontal-lower": (60, 170, 255),
    "horizontal-upper": (0, 110, 255),
    "vertical-left": (255, 120, 40),
    "vertical-right": (255, 40, 160),
    "frontal": (40, 40, 230),
}


def to_bgr8(image: np.ndarray) -> np.ndarray:
    """Any painting (grey/colour, 8/16 bit, alpha) as 8-bit BGR for drawing only."""
    img = image
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(img)


def draw(image: np.ndarray, hm: Heightmap, extra: list[tuple[str, np.ndarray]] | None = None
         ) -> np.ndarray:
    """`extra`: (kind, points) overlays, e.g. ("seeds", pts) / ("contour", pts) from livewire."""
    base = to_bgr8(image)
    rows, cols = hm.labels.shape
    scale = min(1.0, MAX_SIDE / max(rows, cols))
    if scale < 1.0:
        size = (max(1, round(cols * scale)), max(1, round(rows * scale)))
        base = cv2.resize(base, size, interpolation=cv2.INTER_AREA)
        labels = cv2.resize(hm.labels, size, interpolation=cv2.INTER_NEAREST)
    else:
        labels = hm.labels
    canvas = (base.astype(np.float32) * 0.6).astype(np.uint8)
    lut = np.zeros((len(hm.planes) + 1, 3), np.uint8)
    for p in hm.planes:
        lut[p.index] = _colour(p)
    canvas = cv2.addWeighted(canvas, 1.0, lut[labels], 0.35, 0)
    thick = max(1, round(max(canvas.shape[:2]) / 900))
    font = max(0.4, max(canvas.shape[:2]) / 2400)

    def px(pt) -> tuple[int, int]:
        return (int(round(pt[0] * scale)), int(round(pt[1] * scale)))

    boxes = ndimage.find_objects(labels, max_label=len(hm.planes))
    taken: list[tuple[int, int, int, int]] = [_legend_box(font, thick)]
    taken += _v_box(hm.vanishing_point, scale, font, thick)
    for p, box in zip(hm.planes, boxes):
        if box is None:
            continue
        r0, c0 = max(0, box[0].start - 1), max(0, box[1].start - 1)
        sub = labels[r0:box[0].stop + 1, c0:box[1].stop + 1]
        mask = (sub == p.index).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE,
                                       offset=(c0, r0))
        cv2.drawContours(canvas, contours, -1, _colour(p), thick, cv2.LINE_AA)
        # the picture's edge bounds a region too: unpadded, one touching it (a loggia cut by
        # the frame) had its innermost point in the picture's corner, under the legend
        dist = cv2.distanceTransform(cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT,
                                                        value=0), cv2.DIST_L2, 3)[1:-1, 1:-1]
        y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
        text = f"{p.label} ({_short(p)})"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font, thick)
        org = label_origin((x + c0, y + r0), (tw, th), taken, canvas.shape[:2])
        cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), thick + 2,
                    cv2.LINE_AA)
        cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, (255, 255, 255), thick,
                    cv2.LINE_AA)
    xv, yv = hm.vanishing_point
    h, w = canvas.shape[:2]
    hy = int(round(yv * scale))
    if 0 <= hy < h:
        cv2.line(canvas, (0, hy), (w - 1, hy), (0, 255, 255), thick, cv2.LINE_AA)
    vx = int(round(xv * scale))
    if 0 <= vx < w:
        cv2.line(canvas, (vx, 0), (vx, h - 1), (0, 200, 255), max(1, thick // 2), cv2.LINE_AA)
    if 0 <= vx < w and 0 <= hy < h:
        arm = V_ARM * thick
        cv2.drawMarker(canvas, (vx, hy), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 2 * arm, 2 * thick)
        cv2.putText(canvas, "V", (vx + arm, hy - arm), cv2.FONT_HERSHEY_SIMPLEX,
                    font * V_FONT, (0, 0, 255), thick + 1, cv2.LINE_AA)
    for p in hm.planes:
        # a contact off the canvas cannot be drawn, and one far off (a mistyped 1e12, built and
        # warned) is beyond the int32 cv2 draws with
        if p.contact is not None and all(abs(v) * scale < 4 * max(h, w) for v in p.contact):
            c = px(p.contact)
            cv2.circle(canvas, c, 5 * thick, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(canvas, c, 4 * thick, (0, 255, 255), -1, cv2.LINE_AA)
    for kind, pts in extra or []:
        q = np.round(np.asarray(pts, dtype=np.float64) * scale).astype(np.int32)
        if kind == "contour":
            cv2.polylines(canvas, [q.reshape(-1, 1, 2)], True, (255, 255, 0), thick, cv2.LINE_AA)
        else:
            for pt in q:
                cv2.circle(canvas, (int(pt[0]), int(pt[1])), 3 * thick, (255, 0, 255), -1)
    _legend(canvas, font, thick)
    return canvas


def label_origin(centre: tuple[float, float], size: tuple[int, int],
                 taken: list[tuple[int, int, int, int]], shape: tuple[int, int]
                 ) -> tuple[int, int]:
    """Where a label centred on `centre` goes: there, or the nearest step above or below it clear
    of the labels already `taken` (x0, y0, x1, y1; the new one is added), inside the canvas.
    Regions' innermost points lie close together in a crowd of figures, and labels overlapped."""
    (tw, th), (rows, cols) = size, shape
    x = int(min(max(2, centre[0] - tw / 2), cols - tw - 2))
    step = th + 6
    for k in (0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6, -6):
        y = int(min(max(th + 2, centre[1] + th / 2 + k * step), rows - 4))
        box = (x - 2, y - th - 3, x + tw + 2, y + 5)
        if not any(b[0] < box[2] and box[0] < b[2] and b[1] < box[3] and box[1] < b[3]
                   for b in taken):
            break
    else:                               # no room nearby: where it was, overlapping
        y = int(min(max(th + 2, centre[1] + th / 2), rows - 4))
        box = (x - 2, y - th - 3, x + tw + 2, y + 5)
    taken.append(box)
    return x, y


def _v_box(v: tuple[float, float], scale: float, font: float, thick: int
           ) -> list[tuple[int, int, int, int]]:
    """The box V's cross and its letter take (x0, y0, x1, y1), kept clear of region labels: V
    often lies on a figure or a back wall, and on the School of Athens the label of Plato and
    Aristotle was printed through the cross ('plato_ar×totle')."""
    vx, hy = int(round(v[0] * scale)), int(round(v[1] * scale))
    (tw, th), _ = cv2.getTextSize("V", cv2.FONT_HERSHEY_SIMPLEX, font * V_FONT, thick + 1)
    r = V_ARM * thick + 2
    return [(vx - r, hy - r - th, vx + r + tw, hy + r)]


def _colour(p) -> tuple[int, int, int]:
    return COLOURS["main"] if p.main else COLOURS.get(p.type, (200, 200, 200))


def _short(p) -> str:
    if p.main:
        return "main"
    return {"frontal": "F", "vertical-left": "VL", "vertical-right": "VR",
            "horizontal-lower": "HL", "horizontal-upper": "HU"}.get(p.type, p.type)


def _legend_box(font: float, thick: int) -> tuple[int, int, int, int]:
    """The corner the legend takes (x0, y0, x1, y1), kept clear of region labels."""
    wide = max(cv2.getTextSize(n, cv2.FONT_HERSHEY_SIMPLEX, font, thick)[0][0] for n in COLOURS)
    bottom = int(30 * font * 2) + (len(COLOURS) - 1) * int(22 * font * 2) + 6
    return 0, 0, 16 + int(20 * font * 2) + wide + 6, bottom


def _legend(canvas: np.ndarray, font: float, thick: int) -> None:
    y = int(30 * font * 2)
    for name, colour in COLOURS.items():
        cv2.rectangle(canvas, (10, y - int(14 * font * 2)), (10 + int(20 * font * 2), y), colour, -1)
        cv2.putText(canvas, name, (16 + int(20 * font * 2), y), cv2.FONT_HERSHEY_SIMPLEX, font,
                    (255, 255, 255), thick, cv2.LINE_AA)
        y += int(22 * font * 2)
