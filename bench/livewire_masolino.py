"""Livewire on the Masolino job: figures from a few seeds, beside the hand-drawn polygons (issue 7).

    .venv/bin/python bench/livewire_masolino.py [--out docs/livewire-masolino.jpg]

The seeds are every k-th vertex of the hand polygon in jobs/masolino/regions.json (k chosen so a
seed falls every ~SPACING px of outline): the points an annotator would click, a fraction of the
hand polygon's. Each figure is snapped with `stiacciato.job.livewire.snap`; printed per figure:
hand vertices, seeds, snapped vertices, IoU(livewire, hand), IoU(seed polygon, hand), seconds.
The picture shows each figure's crop three times: hand polygon, seeds alone, livewire contour.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from stiacciato.files import read_image, write_image  # noqa: E402
from stiacciato.job import livewire  # noqa: E402

JOB = ROOT / "jobs" / "masolino"
IMAGE = ROOT.parent / "shared" / "paintings" / "masolino-healing-of-the-cripple.jpg"
FIGURES = ("youth_pink", "peter_right", "cripple")
SPACING = 110.0


def seeds_of(hand: np.ndarray, spacing: float = SPACING) -> np.ndarray:
    """Every k-th vertex of the hand polygon, k so that seeds are ~`spacing` px of outline apart."""
    closed = np.vstack([hand, hand[:1]])
    perimeter = float(np.hypot(*np.diff(closed, axis=0).T).sum())
    k = max(1, round(len(hand) / max(3, perimeter / spacing)))
    return hand[::k]


def mask(poly: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.floor(poly + 0.5).astype(np.int32).reshape(-1, 1, 2)], 1)
    return m.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def panel(image: np.ndarray, box, poly, colour, dots=None, title="") -> np.ndarray:
    x0, y0, x1, y1 = box
    crop = image[y0:y1, x0:x1].copy()
    off = np.array([x0, y0])
    cv2.polylines(crop, [np.round((poly - off) * 4).astype(np.int32).reshape(-1, 1, 2)], True,
                  colour, 2, cv2.LINE_AA, 2)
    for d in (dots if dots is not None else []):
        cv2.circle(crop, tuple(np.round(d - off).astype(int)), 5, (0, 255, 255), -1, cv2.LINE_AA)
        cv2.circle(crop, tuple(np.round(d - off).astype(int)), 5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(crop, (0, 0), (crop.shape[1], 22), (255, 255, 255), -1)
    cv2.putText(crop, title, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return crop


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "livewire-masolino.jpg")
    ap.add_argument("--seeds", type=Path, default=None,
                    help="also write the seeds as a LabelMe file (livewire polygons)")
    args = ap.parse_args()
    if not IMAGE.is_file():
        print(f"{IMAGE} not found (the paintings live in ../shared/paintings/)", file=sys.stderr)
        return 1
    image = read_image(IMAGE, flags=cv2.IMREAD_COLOR)
    h, w = image.shape[:2]
    doc = json.loads((JOB / "regions.json").read_text())
    hands = {s["label"]: np.asarray(s["points"], float) for s in doc["shapes"]
             if s["label"] in FIGURES}
    rows, strips, shapes = [], [], []
    for name in FIGURES:
        hand = hands[name]
        seeds = seeds_of(hand)
        t = time.perf_counter()
        contour = livewire.snap(image, seeds)
        secs = time.perf_counter() - t
        truth = mask(hand, (h, w))
        row = {"figure": name, "hand_vertices": len(hand), "seeds": len(seeds),
               "snapped_vertices": len(contour), "iou_livewire_hand": iou(mask(contour, (h, w)), truth),
               "iou_seeds_hand": iou(mask(seeds, (h, w)), truth), "seconds": secs}
        rows.append(row)
        print(f"{name:12s} hand {len(hand):3d} vertices, {len(seeds):2d} seeds -> "
              f"{len(contour):3d} vertices; IoU with the hand polygon: livewire "
              f"{row['iou_livewire_hand']:.3f}, seeds alone {row['iou_seeds_hand']:.3f}; {secs:.2f} s")
        lo = np.maximum(np.floor(hand.min(0)).astype(int) - 20, 0)
        hi = np.minimum(np.ceil(hand.max(0)).astype(int) + 20, [w, h])
        box = (lo[0], lo[1], hi[0], hi[1])
        strips.append(np.hstack([
            panel(image, box, hand, (0, 200, 0), title=f"{name}: hand, {len(hand)} pts"),
            panel(image, box, seeds, (0, 140, 255), seeds, title=f"{len(seeds)} seeds"),
            panel(image, box, contour, (255, 0, 255), seeds,
                  title=f"livewire, IoU {row['iou_livewire_hand']:.3f}"),
        ]))
        shapes.append({"label": name, "shape_type": "polygon", "flags": {"livewire": True},
                       "points": seeds.tolist(), "group_id": None, "description": ""})
    height = max(s.shape[0] for s in strips)
    strips = [cv2.copyMakeBorder(s, 0, height - s.shape[0], 0, 8, cv2.BORDER_CONSTANT,
                                 value=(255, 255, 255)) for s in strips]
    picture = np.hstack(strips)
    if picture.shape[1] > 2400:
        f = 2400 / picture.shape[1]
        picture = cv2.resize(picture, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    write_image(args.out, picture)
    print(f"wrote {args.out}")
    if args.seeds:
        seeds_doc = {"version": doc.get("version", "5.4.1"), "flags": {}, "shapes": shapes,
                     "imagePath": doc["imagePath"], "imageData": None,
                     "imageHeight": h, "imageWidth": w}
        args.seeds.write_text(json.dumps(seeds_doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
