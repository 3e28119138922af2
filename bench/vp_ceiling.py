"""How close the picture's own line segments let any line-consensus detector get (issue 7).

    .venv/bin/python bench/vp_ceiling.py [--data ../shared/vp-benchmark] [--radius 40]

For each York Urban image, the consensus score `autovp` maximises (segments within 2 degrees of
their ray to V, each counting its length, minus those that agree better with one of the other
ground-truth vanishing points) is evaluated on a 1 px grid within `radius` of the ground-truth
in-frame V, and the best grid point's distance to it is reported. That is the error of a detector
that searched perfectly, started at the answer, and knew the other two vanishing points: a floor
for the detector's own error, set by where the LSD segments converge and not by the search. The
ground truth itself is the database's orthogonal triplet, fitted to hand-drawn lines through the
calibrated camera, and need not coincide with the segments' consensus.
Then the same on Perugino's *Delivery of the Keys* around the teacher's V, with the other
vanishing points taken at infinity (vertical and horizontal, one-point perspective).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from stiacciato.files import read_image  # noqa: E402
from stiacciato.scene import autovp  # noqa: E402

SHARED = ROOT.parent / "shared"
PERUGINO = SHARED / "paintings" / "perugino-delivery-of-the-keys.jpg"
PERUGINO_V = (399.7, 164.1)


def consensus_floor(image: np.ndarray, v: np.ndarray, others: np.ndarray, radius: int,
                    max_deg: float = 2.0) -> tuple[float, np.ndarray]:
    """Distance from v of the best-scoring grid point within radius, and that point."""
    seg, scale = autovp.detect_segments(image)
    seg = seg / scale
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    gx, gy = np.meshgrid(np.arange(-radius, radius + 1.0), np.arange(-radius, radius + 1.0))
    off = np.column_stack([gx.ravel(), gy.ravel()])
    grid = np.column_stack([v + off, np.ones(len(off))])
    a = autovp._angles(seg, grid)                               # (G, N) degrees
    score = np.clip(1.0 - (a / max_deg) ** 2, 0.0, None) * length[None, :]
    if len(others):
        score *= a < autovp._angles(seg, others).min(axis=0)[None, :]
    b = int(np.argmax(score.sum(axis=1)))
    return float(np.hypot(*off[b])), v + off[b]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED / "vp-benchmark")
    ap.add_argument("--radius", type=int, default=40)
    args = ap.parse_args()
    truth = json.loads((args.data / "ground-truth.json").read_text())["images"]
    errs = []
    for name in sorted(truth):
        image = read_image(args.data / f"{name}.jpg")
        v = np.asarray(truth[name]["in_frame_vps"][0], dtype=float)
        others = np.array([[x, y, 1.0] for x, y in truth[name]["all_vps"]
                           if np.hypot(x - v[0], y - v[1]) > 1.0]).reshape(-1, 3)
        e, p = consensus_floor(image, v, others, args.radius)
        errs.append(e)
        print(f"{name:10s}  consensus optimum ({p[0]:6.1f}, {p[1]:6.1f}), {e:5.1f} px from the truth")
    errs = np.array(errs)
    print(f"\nfloor over {len(errs)} images: median {np.median(errs):.2f} px, 90th percentile "
          f"{np.percentile(errs, 90, method='higher'):.2f} px, within 10 px "
          f"{100 * np.mean(errs <= 10):.0f} %")
    if PERUGINO.is_file():
        e, p = consensus_floor(read_image(PERUGINO), np.array(PERUGINO_V),
                               np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), 60)
        print(f"Perugino: consensus optimum within 60 px of the teacher's V is ({p[0]:.1f}, "
              f"{p[1]:.1f}), {e:.1f} px from it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
