"""LabelMe JSON -> label map (shapes painted in file order) and `vanishing` lines (spec)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import StiacciatoError
from ..files import read_text
from .model import Segment
from .names import canonical

VANISHING_LABEL = "vanishing"
AREA_SHAPES = ("polygon", "rectangle", "circle")


@dataclass(frozen=True)
class Shape:
    """One area shape as drawn: its label, type and points (image pixels)."""

    label: str
    shape_type: str
    points: np.ndarray            # (n, 2) float64
    flags: dict[str, Any] = field(default_factory=dict)
    index: int | None = None      # its place in the file's `shapes` list, as refusals count it


@dataclass(frozen=True)
class Annotation:
    shapes: tuple[Shape, ...]     # area shapes in painting order
    lines: tuple[Segment, ...]    # "line" shapes labelled "vanishing"
    image_size: tuple[int, int] | None   # (width, height) if the file gives it


def read(path: Path) -> Annotation:
    text = read_text(path, missing="segmentation file not found")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise StiacciatoError(f"malformed JSON: {err.msg} (column {err.colno})",
                              file=path, line=err.lineno) from None
    return parse(data, path)


def parse(data: Any, path: Path) -> Annotation:
    if not isinstance(data, dict) or not isinstance(data.get("shapes"), list):
        raise StiacciatoError("not a LabelMe file: no 'shapes' list", file=path)
    shapes: list[Shape] = []
    lines: list[Segment] = []
    for i, s in enumerate(data["shapes"]):
        where = f"shape {i}"
        if not isinstance(s, dict):
            raise StiacciatoError(f"{where} is not an object", file=path)
        label = s.get("label")
        stype = s.get("shape_type") or "polygon"
        if not isinstance(label, str) or not label:
            raise StiacciatoError(f"{where} has no label", file=path)
        label = canonical(label)
        pts = _points(s.get("points"), f"{where} ('{label}')", path)
        flags = s.get("flags") or {}
        if not isinstance(flags, dict):
            raise StiacciatoError(f"{where} ('{label}'): flags must be an object", file=path)
        if not isinstance(flags.get("livewire", False), bool):
            raise StiacciatoError(f"{where} ('{label}'): flags.livewire must be true or false, "
                                  f"not {json.dumps(flags['livewire'])}", file=path)
        if stype == "line":
            if label != VANISHING_LABEL:
                raise StiacciatoError(f"{where}: a line shape must be labelled '{VANISHING_LABEL}', "
                                      f"not '{label}'", file=path)
            if len(pts) != 2 or np.allclose(pts[0], pts[1]):
                raise StiacciatoError(f"{where}: a vanishing line needs two distinct points", file=path)
            lines.append(((float(pts[0, 0]), float(pts[0, 1])), (float(pts[1, 0]), float(pts[1, 1]))))
            continue
        if stype not in AREA_SHAPES:
            raise StiacciatoError(f"{where} ('{label}'): shape_type '{stype}' is not supported "
                                  f"(use {', '.join(AREA_SHAPES)}, or a 'line' labelled "
                                  f"'{VANISHING_LABEL}')", file=path)
        if label == VANISHING_LABEL:
            raise StiacciatoError(f"{where}: '{VANISHING_LABEL}' is reserved for perspective lines",
                                  file=path)
        need = {"polygon": 3, "rectangle": 2, "circle": 2}[stype]
        if (stype == "polygon" and len(pts) < need) or (stype != "polygon" and len(pts) != need):
            raise StiacciatoError(f"{where} ('{label}'): a {stype} needs "
                                  f"{'at least ' if stype == 'polygon' else ''}{need} points",
                                  file=path)
        if stype == "circle" and circle_radius_px(pts) == 0:   # as rasterise rounds
            raise StiacciatoError(f"{where} ('{label}'): a circle whose rim point is its centre "
                                  "(radius 0): a click that slipped?", file=path)
        shapes.append(Shape(label, stype, pts, dict(flags), i))
    size = None
    w, h = data.get("imageWidth"), data.get("imageHeight")
    if w is not None or h is not None:
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            raise StiacciatoError("imageWidth/imageHeight must be positive whole numbers", file=path)
        size = (w, h)
    return Annotation(tuple(shapes), tuple(lines), size)


MAX_COORD = 1e6  # pixels: far beyond any painting, well inside what cv2 draws with int32


def _points(v: Any, where: str, path: Path) -> np.ndarray:
    numbers = isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p) for p in v)
    if not numbers:
        raise StiacciatoError(f"{where}: points must be a list of [x, y] numbers", file=path)
    try:
        pts = np.asarray(v, dtype=np.float64).reshape(-1, 2)
    except OverflowError:                 # a JSON whole number of 400 digits: beyond any float
        raise StiacciatoError(f"{where}: a point lies beyond ±{MAX_COORD:.0e} px (a whole number "
                              "too large for a float): not a position in the picture",
                              file=path) from None
    if not np.isfinite(pts).all():
        raise StiacciatoError(f"{where}: points must be finite numbers (NaN or infinity found)",
                              file=path)
    if pts.size and np.abs(pts).max() > MAX_COORD:
        raise StiacciatoError(f"{where}: a point lies {np.abs(pts).max():.3g} px away, beyond "
                              f"±{MAX_COORD:.0e} px: not a position in the picture", file=path)
    return pts


def circle_radius_px(points: np.ndarray) -> int:
    """The radius `rasterise` paints a circle (centre, rim point) with: rounded, ties to even."""
    return int(np.rint(np.hypot(*(points[1] - points[0]))))


def _extent(s: Shape) -> tuple[int, int, int, int]:
    """The pixel box (x0, y0, x1, y1) `rasterise` can paint the shape in: vertices rounded as
    it rounds them, a circle's centre +- its rounded radius."""
    pts = np.rint(s.points)
    if s.shape_type == "circle":
        r = circle_radius_px(s.points)
        pts = np.array([pts[0] - r, pts[0] + r])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def outside_warnings(shapes: tuple[Shape, ...], size: tuple[int, int], path: Path) -> list[str]:
    """Shapes wholly outside the picture whose label has other shapes inside it: the spec paints
    shapes into the image, so such a shape paints nothing and its region is its other shapes
    (legal, and kept so), but one drawn nowhere near the picture is almost always a slip (a
    shape pasted from another image's file, a mistyped coordinate). A label with no shape
    inside is a refusal (no visible pixel) where the build reaches it, not a warning."""
    width, height = size
    out_of: dict[str, list[tuple[Shape, tuple[int, int, int, int]]]] = {}
    inside: set[str] = set()
    for s in shapes:
        box = x0, y0, x1, y1 = _extent(s)
        if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
            out_of.setdefault(s.label, []).append((s, box))
        else:
            inside.add(s.label)
    return [f"{path.name}: shape {s.index} ('{s.label}') lies wholly outside the {width}x"
            f"{height} picture (x {x0}..{x1}, y {y0}..{y1}) and paints nothing; region "
            f"'{s.label}' is its other shapes: drawn on another image, or a mistyped coordinate?"
            for label, found in out_of.items() if label in inside
            for s, (x0, y0, x1, y1) in found]


def rasterise(shapes: tuple[Shape, ...], size: tuple[int, int]) -> tuple[np.ndarray, tuple[str, ...]]:
    """Paint shapes in file order into an int32 label map (later shapes cover earlier ones).

    Labels are numbered 1..k in order of first appearance; several shapes with one label are
    one region. Polygons fill like cv2.fillPoly with vertices rounded to the nearest pixel.
    """
    width, height = size
    names: list[str] = []
    index: dict[str, int] = {}
    labels = np.zeros((height, width), dtype=np.int32)
    for s in shapes:
        if s.label not in index:
            names.append(s.label)
            index[s.label] = len(names)
        value = index[s.label]
        pts = np.rint(s.points).astype(np.int32)       # nearest, ties to even (classify.nearest)
        if s.shape_type == "polygon":
            cv2.fillPoly(labels, [pts.reshape(-1, 1, 2)], value)
        elif s.shape_type == "rectangle":
            (x0, y0), (x1, y1) = pts
            cv2.rectangle(labels, (int(min(x0, x1)), int(min(y0, y1))),
                          (int(max(x0, x1)), int(max(y0, y1))), value, thickness=-1)
        else:  # circle: centre, point on the rim
            cv2.circle(labels, (int(pts[0, 0]), int(pts[0, 1])), circle_radius_px(s.points),
                       value, thickness=-1)
    return labels, tuple(names)
