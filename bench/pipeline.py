"""Batch wall time for N copies of the example job at 6 megapixels, with -j 1 and -j 2.

    .venv/bin/python bench/pipeline.py [--copies 4] [--until solid] [--megapixels 6]

The piazza job (1200 x 800) is scaled up: the painting resized, every coordinate in its
annotations and job.toml multiplied. Both runs build from scratch (--force) in the same
process tree, so the speed-up is a ratio measured on this machine in one run.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
PIAZZA = REPO / "jobs" / "piazza"


def _scale(v, f: float):
    if isinstance(v, list):
        return [_scale(x, f) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return v * f
    return v


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def scale_job(src: Path, dst: Path, factor: float) -> Path:
    """A copy of a LabelMe job with painting and every coordinate scaled by `factor`."""
    dst.mkdir(parents=True, exist_ok=True)
    cfg = tomllib.loads((src / "job.toml").read_text())
    img = cv2.imread(str(src / cfg["image"]), cv2.IMREAD_UNCHANGED)
    h, w = img.shape[:2]
    size = (round(w * factor), round(h * factor))
    fx, fy = size[0] / w, size[1] / h
    cv2.imwrite(str(dst / "painting.png"), cv2.resize(img, size, interpolation=cv2.INTER_CUBIC),
                [cv2.IMWRITE_PNG_COMPRESSION, 1])
    doc = json.loads((src / cfg["segmentation"]["labelme"]).read_text())
    for s in doc["shapes"]:
        s["points"] = [[x * fx, y * fy] for x, y in s["points"]]
    doc.update(imageWidth=size[0], imageHeight=size[1], imagePath="painting.png")
    (dst / "regions.json").write_text(json.dumps(doc))
    cfg["image"] = "painting.png"
    cfg["segmentation"] = {"labelme": "regions.json"}
    persp = cfg.get("perspective", {})
    for key in ("lines", "vanishing_point"):
        if key in persp:
            persp[key] = _scale(persp[key], fx)
    for table in cfg.get("regions", {}).values():
        for key in ("contact", "height_at"):
            if key in table:
                table[key] = _scale(table[key], fx)
    lines = []
    for k, v in cfg.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in cfg.items():
        if isinstance(v, dict) and k != "regions":
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    for label, table in cfg.get("regions", {}).items():
        lines.append(f"[regions.{label}]")
        lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in table.items()]
    (dst / "job.toml").write_text("\n".join(lines) + "\n")
    return dst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--copies", type=int, default=4)
    ap.add_argument("--megapixels", type=float, default=6.0)
    ap.add_argument("--until", default=None)
    ap.add_argument("--repeats", type=int, default=2, help="runs of each; the fastest counts")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO / "src"))
    from stiacciato import batch

    img = cv2.imread(str(PIAZZA / "painting.png"), cv2.IMREAD_UNCHANGED)
    factor = math.sqrt(args.megapixels * 1e6 / (img.shape[0] * img.shape[1]))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "jobs"
        first = scale_job(PIAZZA, root / "piazza-0", factor)
        for k in range(1, args.copies):
            shutil.copytree(first, root / f"piazza-{k}")
        w, h = cv2.imread(str(first / "painting.png")).shape[1::-1]
        print(f"{args.copies} copies of jobs/piazza at {w}x{h} ({w * h / 1e6:.1f} MP), "
              f"until {args.until or 'solid'}")
        batch.run([first], workers=1, until=args.until, force=True)   # warm the caches
        times: dict[int, float] = {}
        for rep in range(args.repeats):
            for workers in ((1, 2) if rep % 2 == 0 else (2, 1)):
                t0 = time.perf_counter()
                result = batch.run([root], workers=workers, until=args.until, force=True)
                wall = time.perf_counter() - t0
                times[workers] = min(wall, times.get(workers, wall))
                bad = [o for o in result.outcomes if o.status != "built"]
                if bad:
                    raise SystemExit(f"failed: {bad[0].job}: {bad[0].error}")
                per_job = [round(o.seconds, 2) for o in result.outcomes]
                print(f"  -j {workers}: {wall:6.1f} s wall  (per job {per_job})")
        print(f"  best: -j 1 {times[1]:.1f} s, -j 2 {times[2]:.1f} s; "
              f"speed-up -j 2 over -j 1: {times[1] / times[2]:.2f}x")


if __name__ == "__main__":
    main()
