"""Heightmap build time and peak memory at 1, 6 and 24 megapixels with 10 and 100 regions.

    .venv/bin/python bench/heightmap.py            # the whole table
    .venv/bin/python bench/heightmap.py --case 6 100

Each case runs in a fresh process so its peak RSS (ru_maxrss) is its own. The scene is a
synthetic single-point-perspective job: a floor (main), two walls (trapezoid contacts) and
figures standing on the floor, as an indexed 16-bit label map; the painting is noise.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

CASES = [(1, 10), (1, 100), (6, 10), (6, 100), (24, 10), (24, 100)]


def make_job(root: Path, megapixels: float, regions: int) -> Path:
    w = int(round(np.sqrt(megapixels * 1e6 * 3 / 2)))
    h = int(round(w * 2 / 3))
    xv, yv = w / 2, h * 0.35
    lab = np.zeros((h, w), np.uint16)
    lab[int(yv) + 1:, :] = 1                                      # floor
    s = (h - 1 - yv) / xv
    left = np.array([[0, int(yv * 0.2)], [int(w * 0.3), int(yv * 0.8)],
                     [int(w * 0.3), int(yv + s * (xv - w * 0.3))], [0, h - 1]], np.int32)
    right = left.copy()
    right[:, 0] = w - 1 - right[:, 0]
    cv2.fillPoly(lab, [left], 2)
    cv2.fillPoly(lab, [right], 3)
    rng = np.random.default_rng(1)
    toml = ['image = "painting.jpg"', "[segmentation]", 'labels = "regions.png"', "[perspective]",
            f"vanishing_point = [{xv}, {yv}]", "[regions.floor]", "main = true", "label = 1",
            "[regions.wall_left]", 'on = "floor"', "label = 2",
            "[regions.wall_right]", 'on = "floor"', "label = 3"]
    figures = regions - 3
    ncols = max(1, int(np.ceil(np.sqrt(figures * 1.5))))
    nrows = max(1, int(np.ceil(figures / ncols)))
    sw, sh = 0.4 * w / ncols, (h - 2 - (yv + 0.05 * h)) / nrows
    for k in range(4, regions + 1):
        r, c = divmod(k - 4, ncols)
        cx = 0.3 * w + (c + 0.5) * sw
        cy = yv + 0.05 * h + (r + 0.5) * sh
        fw, fh = sw * rng.uniform(0.4, 0.9), sh * rng.uniform(0.5, 0.95)
        cv2.ellipse(lab, ((cx, cy), (fw, fh), 0), k, -1)
        toml += [f"[regions.figure_{k}]", 'type = "frontal"', 'on = "floor"', f"label = {k}"]
    root.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "regions.png"), lab)
    paint = rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8)
    cv2.imwrite(str(root / "painting.jpg"), cv2.resize(paint, (w, h)))
    (root / "job.toml").write_text("\n".join(toml) + "\n")
    return root


def run_case(megapixels: float, regions: int) -> dict:
    from stiacciato import pipeline
    from stiacciato.job import load
    from stiacciato.scene import stage

    with tempfile.TemporaryDirectory() as tmp:
        root = make_job(Path(tmp) / "job", megapixels, regions)
        t0 = time.perf_counter()
        job = load(root)
        t1 = time.perf_counter()
        hm, _, _ = stage.compute(job)
        t2 = time.perf_counter()
        pipeline.build(root, until="heightmap")
        t3 = time.perf_counter()
        present = len([p for p in hm.planes])
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"megapixels": megapixels, "regions": present, "size": list(job.labels.shape[::-1]),
            "load_s": t1 - t0, "heightmap_s": t2 - t1, "build_s": t3 - t2, "peak_mib": peak}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", nargs=2, type=float)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]))))
        return
    print(f"{'MP':>4} {'regions':>7} {'size':>11} {'load s':>7} {'heightmap s':>11} "
          f"{'whole build s':>13} {'peak MiB':>9}")
    for mp, n in CASES:
        out = subprocess.run([sys.executable, __file__, "--case", str(mp), str(n)],
                             capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(f"{mp:>4} {r['regions']:>7} {r['size'][0]:>5}x{r['size'][1]:<5} {r['load_s']:7.2f} "
              f"{r['heightmap_s']:11.2f} {r['build_s']:13.2f} {r['peak_mib']:9.0f}")


if __name__ == "__main__":
    main()
