"""How close the pictures' own straight lines let any line-based detector get (issue 7).

    .venv/bin/python bench/vp_ceiling.py [--data ../shared/vp-benchmark] [--radius 40]
                                         [--zoom DIR]

Four measurements per York Urban image, each against the database's in-frame vanishing point:

1. Consensus optimum: the score `autovp` maximises (segments within 2 degrees of their ray to V,
   each counting its length, minus those that agree better with one of the other ground-truth
   vanishing points) on a 1 px grid within `radius` of the truth. A detector that searched
   perfectly, started at the answer and knew the other two points would land there.
2. Three detectors: the whole detector run on LSD, FLD and EDLines segments (three different
   line finders). Where all three agree within a few pixels and the truth lies well beyond, the
   picture's lines meet somewhere other than the truth says.
3. Manhattan fit through the database's own camera (f 674.92 px, principal point
   (307.55, 251.45), recovered from the ground truth's three orthogonal points): the rotation that
   best explains the segments within 2 degrees of the three points, started 0.5 degrees from the
   true rotation. That is how the truth was made (orthogonal triplet, calibrated camera), with
   LSD's segments in place of the database's hand-picked ones.

4. The detector's own points orthogonalised: its depth point and the two of its other points
   (vertical, lateral) within 3 degrees of orthogonal to it and to each other, taken through the
   database's camera to the nearest orthonormal frame (polar decomposition), as the truth's
   triplet was; with one such point, the nearest orthonormal pair; with none, the point itself.
   Also the best, per image, of the point and its two orthogonalised versions: a bound that needs
   the truth to choose.

`--zoom DIR` writes, per image, a crop around the truth (blue ring) and the detector's V (green
ring) with the detector's inlier segments at least 50 px long drawn as whole lines, eight times
enlarged: where the lines cross can be seen. Then the same consensus optimum on Perugino's
*Delivery of the Keys* around the teacher's V (the other vanishing points at infinity).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from stiacciato.errors import StiacciatoError  # noqa: E402
from stiacciato.files import read_image, write_image  # noqa: E402
from stiacciato.scene import autovp  # noqa: E402

SHARED = ROOT.parent / "shared"
PERUGINO = SHARED / "paintings" / "perugino-delivery-of-the-keys.jpg"
PERUGINO_V = (399.7, 164.1)


def segments(image: np.ndarray) -> np.ndarray:
    """The detector's LSD segments (N, 4) in the image's own pixels."""
    seg, scale = autovp.detect_segments(image)
    return seg / scale


def consensus_floor(seg: np.ndarray, v: np.ndarray, others: np.ndarray, radius: int,
                    max_deg: float = 2.0) -> tuple[float, np.ndarray]:
    """Distance from v of the best-scoring grid point within radius, and that point."""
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


def camera(all_vps: np.ndarray) -> np.ndarray:
    """K from three finite orthogonal vanishing points: principal point at their orthocentre,
    f^2 = -(v1 - c) . (v2 - c)."""
    v = all_vps
    a = np.array([v[1] - v[2], v[0] - v[2]])
    c = np.linalg.solve(a, np.array([v[0] @ (v[1] - v[2]), v[1] @ (v[0] - v[2])]))
    f = float(np.sqrt(-(v[0] - c) @ (v[1] - c)))
    return np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])


def manhattan_fit(seg: np.ndarray, k: np.ndarray, all_vps: np.ndarray, seed: int,
                  start_deg: float = 0.5, max_deg: float = 2.0) -> np.ndarray:
    """The three vanishing points (3, 2) of the rotation fitted to the segments, started
    `start_deg` from the truth; residual sin(angle) per segment, weighted down near the gate."""
    ki = np.linalg.inv(k)
    d = [ki @ np.r_[p, 1.0] for p in all_vps[:2]]
    d = [x / np.linalg.norm(x) for x in d]
    rot = np.column_stack([d[0], d[1], np.cross(d[0], d[1])])
    jitter = np.random.default_rng(seed).normal(0.0, np.radians(start_deg), 3)
    rot = Rotation.from_rotvec(jitter).as_matrix() @ rot
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    half = 0.5 * (seg[:, 2:] - seg[:, :2])
    for _ in range(6):
        a = autovp._angles(seg, (k @ rot).T)
        own, m = np.argmin(a, axis=0), a.min(axis=0) < max_deg
        weight = np.sqrt(1.0 - (a.min(axis=0)[m] / max_deg) ** 2)
        mm, hh, oo = mid[m], half[m], own[m]

        def residual(rv: np.ndarray, mm=mm, hh=hh, oo=oo, weight=weight, rot=rot) -> np.ndarray:
            vv = (k @ Rotation.from_rotvec(rv).as_matrix() @ rot).T[oo]
            rx, ry = vv[:, 0] - vv[:, 2] * mm[:, 0], vv[:, 1] - vv[:, 2] * mm[:, 1]
            cross = rx * hh[:, 1] - ry * hh[:, 0]
            return weight * cross / np.maximum(np.hypot(rx, ry), 1e-12) / np.hypot(*hh.T)

        rot = Rotation.from_rotvec(least_squares(residual, np.zeros(3)).x).as_matrix() @ rot
    vps = (k @ rot).T
    return vps[:, :2] / vps[:, 2:]


def orthogonalised(image: np.ndarray, k: np.ndarray, max_off_deg: float = 3.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The detector's depth point: as found, through the nearest orthonormal frame of its three
    points (or pair), and through the pair only (measurement 4). Reads the detector's points
    from its last refit (York's 640 px pictures are worked at their own size: f = w / 2)."""
    seen: list[np.ndarray] = []
    refit = autovp._angular_refit

    def spy(*args, **kwargs):
        out = refit(*args, **kwargs)
        seen.append(out.copy())
        return out

    autovp._angular_refit = spy
    try:
        found = autovp.detect(image, max_nfa=float("inf"))   # the points, refused or not
    finally:
        autovp._angular_refit = refit
    h, w = image.shape[:2]
    f, c = 0.5 * max(h, w), np.array([0.5 * (w - 1), 0.5 * (h - 1)])
    vps = seen[-1]
    pix = np.column_stack([vps[:, 0] * f + c[0] * vps[:, 2], vps[:, 1] * f + c[1] * vps[:, 2],
                           vps[:, 2]])
    d = (np.linalg.inv(k) @ pix.T).T
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    def off(a: np.ndarray, b: np.ndarray) -> float:
        return abs(90.0 - float(np.degrees(np.arccos(np.clip(abs(a @ b), 0.0, 1.0)))))

    def polar(cols: list[np.ndarray]) -> np.ndarray:
        u, _, vt = np.linalg.svd(np.column_stack(cols), full_matrices=False)
        r = (u @ vt)[:, 0]
        return (k @ r)[:2] / (k @ r)[2]

    ok = [i for i in range(1, len(d)) if off(d[0], d[i]) < max_off_deg]
    tri = [(i, j) for i in ok for j in ok if i < j and off(d[i], d[j]) < max_off_deg]
    raw = np.asarray(found.point)
    pair = polar([d[0], d[ok[0]]]) if ok else raw
    frame = polar([d[0], d[tri[0][0]], d[tri[0][1]]]) if tri else pair
    return raw, frame, pair


def zoom(image: np.ndarray, truth: np.ndarray, found: autovp.AutoVP, half: int = 30,
         times: int = 8, min_length: float = 50.0) -> np.ndarray:
    """The crop around truth and V with the long inliers as whole lines (see the docstring)."""
    seg = found.segments[found.inlier_mask]
    seg = seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) >= min_length]
    grey = autovp._grey(image)
    c = 0.5 * (truth + np.asarray(found.point))
    x0 = int(np.clip(c[0] - half, 0, grey.shape[1] - 2 * half))
    y0 = int(np.clip(c[1] - half, 0, grey.shape[0] - 2 * half))
    crop = cv2.cvtColor(grey[y0:y0 + 2 * half, x0:x0 + 2 * half], cv2.COLOR_GRAY2BGR)
    crop = cv2.resize(crop, None, fx=times, fy=times, interpolation=cv2.INTER_NEAREST)

    def at(p: np.ndarray) -> tuple[int, int]:
        return int(round((p[0] - x0) * times)), int(round((p[1] - y0) * times))

    for s in seg:
        p1, p2 = s[:2], s[2:]
        u = (p2 - p1) / np.linalg.norm(p2 - p1)
        cv2.line(crop, at(p1 - 3000 * u), at(p1 + 3000 * u), (0, 0, 255), 1, cv2.LINE_AA)
    cv2.circle(crop, at(truth), 10, (255, 0, 0), 2, cv2.LINE_AA)
    cv2.circle(crop, at(np.asarray(found.point)), 10, (0, 190, 0), 2, cv2.LINE_AA)
    return crop


def summary(errs: list[float]) -> str:
    e = np.asarray(errs)
    return (f"median {np.median(e):.2f} px, 90th percentile "
            f"{np.percentile(e, 90, method='higher'):.2f} px, within 10 px "
            f"{100 * np.mean(e <= 10):.0f} %")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED / "vp-benchmark")
    ap.add_argument("--radius", type=int, default=40)
    ap.add_argument("--zoom", type=Path, default=None, help="write the zoomed crops here")
    args = ap.parse_args()
    truth = json.loads((args.data / "ground-truth.json").read_text())["images"]
    floor, manhattan, agree_far, ortho, ortho_best = [], [], [], [], []
    best = {name: [] for name in autovp.LINE_DETECTORS}
    print(f"{'image':10s} {'consensus':>9s} " + " ".join(f"{n:>7s}" for n in best)
          + f" {'spread':>6s} {'Manhattan':>9s} {'ortho':>6s}   (px from the truth)")
    for name in sorted(truth):
        image = read_image(args.data / f"{name}.jpg")
        gts = np.asarray(truth[name]["in_frame_vps"], dtype=float)
        all_vps = np.asarray(truth[name]["all_vps"], dtype=float)
        v = gts[0]
        others = np.array([[x, y, 1.0] for x, y in all_vps
                           if np.hypot(x - v[0], y - v[1]) > 1.0]).reshape(-1, 3)
        seg = segments(image)
        e_floor, _ = consensus_floor(seg, v, others, args.radius)
        floor.append(e_floor)

        points, errs = [], []
        for lines in best:
            try:
                found = autovp.detect(image, lines=lines)
            except StiacciatoError:
                errs.append(float("inf"))
                continue
            points.append(np.asarray(found.point))
            errs.append(float(np.min(np.hypot(*(gts - found.point).T))))
            best[lines].append(errs[-1])
            if lines == "lsd" and args.zoom is not None:
                g = gts[np.argmin(np.hypot(*(gts - found.point).T))]
                write_image(args.zoom / f"{name}.zoom.png", zoom(image, g, found))
        pts = np.array(points)
        spread = float(max(np.hypot(*(p - q)) for p in pts for q in pts)) if len(pts) else np.inf
        if len(pts) == len(best) and spread <= 3.0 and min(errs) > 10.0:
            agree_far.append(name)

        e_m = np.inf
        if len(all_vps) == 3:
            k = camera(all_vps)
            e_m = float(np.median([np.min(np.hypot(*(manhattan_fit(seg, k, all_vps, s)
                                                      - v).T)) for s in range(3)]))
        manhattan.append(e_m)
        e_o = np.inf
        if len(all_vps) == 3:
            e3 = [float(np.min(np.hypot(*(gts - p).T))) for p in orthogonalised(image, k)]
            e_o = e3[1]
            ortho.append(e_o)
            ortho_best.append(min(e3))
        print(f"{name:10s} {e_floor:9.1f} " + " ".join(f"{e:7.1f}" for e in errs)
              + f" {spread:6.1f} {e_m:9.1f} {e_o:6.1f}")

    print(f"\nover {len(floor)} images:")
    print(f"  consensus optimum near the truth: {summary(floor)}")
    for lines, errs in best.items():
        print(f"  detector on {lines:7s} segments:    {summary(errs)} ({len(errs)} answered)")
    print(f"  Manhattan fit, the database's camera, from 0.5 degrees off: "
          f"{summary([e for e in manhattan if np.isfinite(e)])}")
    print(f"  the detector's points orthogonalised through the database's camera: "
          f"{summary(ortho)}; the best per image of raw, frame and pair (the truth chooses): "
          f"{summary(ortho_best)}")
    print(f"  {len(agree_far)} images where the three detectors agree within 3 px and all lie "
          f"more than 10 px from the truth: {', '.join(agree_far)}")
    if PERUGINO.is_file():
        e, p = consensus_floor(segments(read_image(PERUGINO)), np.array(PERUGINO_V),
                               np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), 60)
        print(f"Perugino: consensus optimum within 60 px of the teacher's V is ({p[0]:.1f}, "
              f"{p[1]:.1f}), {e:.1f} px from it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
