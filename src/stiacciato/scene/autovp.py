"""The dominant vanishing point found in the picture itself (issue 7), for when nobody drew lines.

Method, in the order it runs:

1. Line segments on a grey copy no larger than `WORK_SIDE` pixels (a 24 MP scan has no more
   perspective evidence than a 2 MP copy, only more texture); short ones are dropped. OpenCV's
   LSD by default; the ximgproc fast line detector (FLD) and EDLines are there too, as
   independent second opinions (`LINE_DETECTORS`).
2. RANSAC over segment pairs (seeded, so the answer never changes between runs): each pair's
   intersection is a hypothesis, kept only if it lies in the frame widened by `margin` (a
   single-point-perspective picture has its V in or near the frame; the vertical and lateral
   vanishing points of the architecture lie far outside and are thus never mistaken for it).
3. Consistency of a segment with a hypothesis V is the distance of the segment's endpoints from
   the line joining its midpoint to V (Tardif's J-linkage measure): an angle test that is
   strict for long segments and lenient for short ones. A hypothesis scores the summed length
   of the segments consistent with it (truncated quadratic, MSAC).
4. The best one is refined by iteratively reweighted least squares over its inliers: the spec's
   least-squares V (right singular vector of the smallest singular value of the stacked,
   normalised homogeneous lines l = p1 x p2), with each line weighted so that its residual is
   the endpoint distance of step 3; then once more with residuals the angle itself, over the
   segments within 4, then 2, then 1 degree (`ANNEAL`: a single narrow window locks in the
   inliers its start happens to include), leaving out those that agree as well with another of
   the picture's vanishing points (near the horizon, or below V and vertical: they fix nothing).
   This last refit sees each segment's line refitted to its edge (`edge_fit`: sub-pixel maxima of
   the gradient magnitude across it, total least squares), sharper than the line finder's own.
5. Refusal, not a guess, when the inliers are not the picture of converging lines: too few
   distinct directions through V (a grid of parallel lines gives two), or a count of distinct
   lines that chance alone explains (an a-contrario test: how many hypotheses would gather as
   many lines from segments of random direction) whose long (4 % of the diagonal) inliers do
   not pass the same test on their own, counted among the picture's long segments
   (`_log10_tail`, exact: a dozen long inliers is no sum for a normal tail). LSD cuts a
   photograph's long edges into many short pieces whose number drowns the test (York Urban's
   P1020819 and P1040795, 0.4 and 6 px off, are answered only through their long ones); a bare
   count of five long inliers, the rule until then, let chance through on paintings, which have
   hundreds of long segments (FLD: the School of Athens, 919 px off at NFA 174).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.stats import norm

from ..errors import StiacciatoError
from .overview import MAX_SIDE

WORK_SIDE = 1600          # longest side the detector works at (pixels)
LINE_DETECTORS = ("lsd", "fld", "edlines")
ANNEAL = (2.0, 1.0, 0.5)    # the final refit's windows, in units of refine_deg (wide to narrow)
DRAW_SIDE = MAX_SIDE      # vp.png's longest side at most (pixels), as overview.png's
DISAGREE_PX = 10.0        # build warns when annotated and detected V differ by more (pixels)
SHOWN = "(a build draws the segments in out/vp.png)"   # true from `check` too, which writes none


@dataclass(frozen=True)
class AutoVP:
    """A detected vanishing point, in the input image's pixel coordinates.

    `segments` (N, 4) float x1, y1, x2, y2 are every segment considered, `inlier_mask` (N,) those
    that converge on `point`; `confidence` in [0, 1] is 1 - 10**-(meaningfulness / 10), so a V
    that chance explains scores ~0 and one backed by many distinct lines ~1; `nfa` is the
    expected number of equally good V from segments of random direction.
    """

    point: tuple[float, float]
    inliers: int
    segments: np.ndarray
    inlier_mask: np.ndarray
    confidence: float
    nfa: float
    directions: int               # distinct line directions through V among the inliers
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "point": [round(self.point[0], 2), round(self.point[1], 2)],
            "inliers": self.inliers,
            "segments": int(len(self.segments)),
            "directions": self.directions,
            "confidence": round(self.confidence, 4),
            "nfa": float(f"{self.nfa:.3g}"),
            "seconds": round(self.seconds, 3),
        }


# ---------------------------------------------------------------------------------------------
# segments


def _grey(image: np.ndarray) -> np.ndarray:
    """8-bit grey from grey/BGR/BGRA at 8 or 16 bit."""
    img = image
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def _raw_segments(grey: np.ndarray, lines: str) -> np.ndarray | None:
    """(N, 1, 4) float segments x1, y1, x2, y2 from one of `LINE_DETECTORS` (None if none)."""
    if lines == "lsd":
        return cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(grey)[0]
    if lines == "fld":          # length 10, distance 1.414, Canny 50/50 aperture 3, merge
        return cv2.ximgproc.createFastLineDetector(10, 1.414, 50, 50, 3, True).detect(grey)
    if lines == "edlines":
        ed = cv2.ximgproc.createEdgeDrawing()
        params = cv2.ximgproc_EdgeDrawing_Params()
        params.MinLineLength = 10
        params.NFAValidation = True
        ed.setParams(params)
        ed.detectEdges(grey)
        return ed.detectLines()
    raise ValueError(f"unknown line detector {lines!r} (one of {', '.join(LINE_DETECTORS)})")


def _work_grey(image: np.ndarray, work_side: int, upsample: bool) -> tuple[np.ndarray, float]:
    """The grey working copy and its scale (work / input)."""
    grey = _grey(image)
    h, w = grey.shape
    scale = work_side / max(h, w) if upsample else min(1.0, work_side / max(h, w))
    if scale != 1.0:
        grey = cv2.resize(grey, (round(w * scale), round(h * scale)),
                          interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC)
    return grey, scale


def _segments_of(grey: np.ndarray, min_length: float | None, lines: str) -> np.ndarray:
    """Segments (N, 4) of a working copy, the short ones dropped."""
    found = _raw_segments(grey, lines)
    if found is None or len(found) == 0:
        return np.zeros((0, 4))
    seg = np.asarray(found).reshape(-1, 4).astype(np.float64)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    if min_length is None:
        min_length = max(12.0, 0.015 * math.hypot(*grey.shape))
    return seg[length >= min_length]


def detect_segments(image: np.ndarray, *, work_side: int = WORK_SIDE,
                    min_length: float | None = None, upsample: bool = False,
                    lines: str = "lsd") -> tuple[np.ndarray, float]:
    """Segments (N, 4) in the working copy's pixels, and that copy's scale (work / input)."""
    grey, scale = _work_grey(image, work_side, upsample)
    return _segments_of(grey, min_length, lines), scale


def edge_fit(seg: np.ndarray, grey: np.ndarray, reach: float = 2.0, step: float = 1.0
             ) -> np.ndarray:
    """Each segment's line refitted to its edge: (N, 4) endpoints moved onto the line fitted.

    A line finder's segment is fitted to a region of pixels of like gradient direction (LSD, on a
    copy smoothed and reduced by its own `scale`), good to a fraction of a degree; the edge
    itself is sharper. Every `step` pixels along the segment, the gradient magnitude is sampled
    across it within `reach` and its maximum located to sub-pixel (parabola); the line is the
    magnitude-weighted total least squares fit to those points, and the endpoints are projected
    onto it. Segments with fewer than five usable samples keep their own line.
    """
    if len(seg) == 0:
        return seg.copy()
    g = grey.astype(np.float32)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    p1, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    t = d / np.maximum(length, 1e-12)[:, None]
    normal = np.column_stack([-t[:, 1], t[:, 0]])
    count = np.maximum(np.ceil((length - 2.0) / step).astype(np.int64), 0)   # samples 1 .. L-1
    idx = np.repeat(np.arange(len(seg)), count)
    along = 1.0 + step * (np.arange(idx.size) - np.repeat(np.cumsum(count) - count, count))
    offs = np.arange(-reach, reach + 1e-9, 0.5)
    base = p1[idx] + along[:, None] * t[idx]                    # (S, 2) samples on the segment
    pts = base[:, None, :] + offs[None, :, None] * normal[idx][:, None, :]   # (S, O, 2)
    m = map_coordinates(mag, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1,
                        mode="nearest").reshape(len(base), len(offs))
    k = np.argmax(m, axis=1)
    ok = (k > 0) & (k < len(offs) - 1)
    s, k, idx, base = np.flatnonzero(ok), k[ok], idx[ok], base[ok]
    a, b, c = m[s, k - 1], m[s, k], m[s, k + 1]
    den = a - 2.0 * b + c
    delta = np.clip(np.where(np.abs(den) > 1e-6, 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0),
                    -0.5, 0.5)
    q = base + ((offs[k] + 0.5 * delta))[:, None] * normal[idx]  # sub-pixel edge points
    n = len(seg)
    wsum = np.bincount(idx, weights=b, minlength=n)
    enough = np.bincount(idx, minlength=n) >= 5
    wsafe = np.where(wsum > 0, wsum, 1.0)
    cx = np.bincount(idx, weights=b * q[:, 0], minlength=n) / wsafe
    cy = np.bincount(idx, weights=b * q[:, 1], minlength=n) / wsafe
    dx, dy = q[:, 0] - cx[idx], q[:, 1] - cy[idx]
    sxx = np.bincount(idx, weights=b * dx * dx, minlength=n)
    syy = np.bincount(idx, weights=b * dy * dy, minlength=n)
    sxy = np.bincount(idx, weights=b * dx * dy, minlength=n)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)              # the fitted line's direction
    u = np.column_stack([np.cos(theta), np.sin(theta)])
    centre = np.column_stack([cx, cy])
    e1 = centre + np.sum((seg[:, :2] - centre) * u, axis=1)[:, None] * u
    e2 = centre + np.sum((seg[:, 2:] - centre) * u, axis=1)[:, None] * u
    return np.where((enough & (wsum > 0))[:, None], np.hstack([e1, e2]), seg)


# ---------------------------------------------------------------------------------------------
# consistency, in conditioned coordinates: x' = (x - centre) / f, V homogeneous (may be at infinity)


def _hom_lines(seg: np.ndarray) -> np.ndarray:
    """Homogeneous lines p1 x p2, normalised so that l . (x, y, 1) is a signed distance."""
    p1 = np.column_stack([seg[:, 0], seg[:, 1], np.ones(len(seg))])
    p2 = np.column_stack([seg[:, 2], seg[:, 3], np.ones(len(seg))])
    lines = np.cross(p1, p2)
    return lines / np.hypot(lines[:, 0], lines[:, 1])[:, None]


def _endpoint_distance(seg: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(H, N) distance of each segment's endpoint from the line through its midpoint and V.

    `v` (H, 3) homogeneous, so a V at infinity is a direction. This is |sin angle| x half
    length: the angle between the segment and its ray to V, in (conditioned) units at its end.
    """
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])                       # (N, 2)
    half = 0.5 * (seg[:, 2:] - seg[:, :2])                      # (N, 2)
    rx = v[:, None, 0] - v[:, None, 2] * mid[None, :, 0]        # (H, N) ray direction to V
    ry = v[:, None, 1] - v[:, None, 2] * mid[None, :, 1]
    norm = np.hypot(rx, ry)
    cross = np.abs(rx * half[None, :, 1] - ry * half[None, :, 0])
    return cross / np.maximum(norm, 1e-12)


def _refit(seg: np.ndarray, weight: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """The spec's least-squares V (SVD of stacked normalised lines), weighted near v0.

    Row i is scaled by sqrt(weight_i) x half length_i / |ray_i| (the ray from the segment's
    midpoint to v0), so that its residual is the endpoint distance of `_endpoint_distance`: long
    segments and segments near V count as much as their angle deserves. Works at infinity too.
    """
    lines = _hom_lines(seg)
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    ray = np.hypot(v0[0] - v0[2] * mid[:, 0], v0[1] - v0[2] * mid[:, 1])
    rows = lines * (np.sqrt(weight) * 0.5 * length / np.maximum(ray, 1e-12))[:, None]
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    h = vt[-1]
    return h if np.dot(h, v0) >= 0 else -h


def _directions(seg: np.ndarray, v: np.ndarray, bin_deg: float) -> int:
    """How many distinct lines through V the segments lie on (orientation bins, modulo 180)."""
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    ang = np.degrees(np.arctan2(mid[:, 1] - v[1], mid[:, 0] - v[0])) % 180.0
    return int(np.unique(np.floor(ang / bin_deg)).size)


def _spread_score(seg: np.ndarray, cand: np.ndarray, support: np.ndarray,
                  bins: int = 180) -> np.ndarray:
    """(H,) support counted per direction through V, each direction's share concave (sqrt).

    Summed length alone prefers a point on the horizon far to one side, where every short
    horizontal segment agrees within tolerance; a vanishing point is many distinct lines, so
    collinear pieces and near-parallel families count for less than lines fanning out.
    """
    h = len(cand)
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    w = np.where(np.abs(cand[:, 2]) < 1e-12, 1e-12, cand[:, 2])
    px, py = cand[:, 0] / w, cand[:, 1] / w
    ang = np.arctan2(mid[None, :, 1] - py[:, None], mid[None, :, 0] - px[:, None]) % np.pi
    b = np.minimum((ang * (bins / np.pi)).astype(np.int64), bins - 1)
    flat = (np.arange(h)[:, None] * bins + b).ravel()
    per_bin = np.bincount(flat, weights=support.ravel(), minlength=h * bins).reshape(h, bins)
    return np.sqrt(per_bin).sum(axis=1)


def _agree_chance(tol: np.ndarray, length: np.ndarray) -> np.ndarray:
    """p_i ~ 2 asin(tol / (L/2)) / pi: the chance that segment i (length L), of random
    direction, agrees with a given V: high for short segments, tiny for long ones."""
    return 2.0 / np.pi * np.arcsin(np.clip(tol / (0.5 * length), 0.0, 1.0))


def _log10_chance(mask: np.ndarray, tol: np.ndarray, length: np.ndarray) -> float:
    """log10 of the chance that segments of random direction agree with one V as well.

    Segment i agrees with probability p_i (`_agree_chance`). The statistic is the inliers'
    summed surprise sum(-log p_i); under the null it has mean sum(p_i w_i) and variance
    sum(p_i (1-p_i) w_i^2), and its upper tail is taken as normal (many segments, none dominant).
    """
    p = np.clip(_agree_chance(tol, length), 1e-9, 1 - 1e-9)
    w = -np.log(p)
    mean = float(np.sum(p * w))
    sd = float(np.sqrt(np.sum(p * (1 - p) * w * w)))
    z = (float(w[mask].sum()) - mean) / max(sd, 1e-12)
    return float(norm.logsf(z) / math.log(10.0))


def _log10_tail(mask: np.ndarray, tol: np.ndarray, length: np.ndarray) -> float:
    """log10 of the chance that segments of random direction give as many inliers as `mask`.

    Segment i agrees with a given V with probability p_i (`_agree_chance`); the number that
    agree is Poisson-binomial, whose upper tail P(count >= k) is computed exactly by
    convolution, one segment at a time, the states k and over merged into one.
    """
    k = int(mask.sum())
    if k == 0:
        return 0.0
    p = _agree_chance(tol, length)
    dist = np.zeros(k + 1)                  # P(count = 0 .. k-1), then P(count >= k)
    dist[0] = 1.0
    for q in p:
        top = dist[k] + dist[k - 1] * q
        dist[1:k] = dist[1:k] * (1.0 - q) + dist[:k - 1] * q
        dist[0] *= 1.0 - q
        dist[k] = top
    return math.log10(max(float(dist[k]), 1e-300))


# ---------------------------------------------------------------------------------------------
# the detector


def _compete(seg: np.ndarray, vps: np.ndarray, tol: np.ndarray, rounds: int = 8
             ) -> tuple[np.ndarray, np.ndarray]:
    """Every segment goes to the V it fits best (within tol), every V is refitted to its own."""
    vps = vps.copy()
    for _ in range(rounds):
        d = _endpoint_distance(seg, vps)                        # (K, N)
        owner = np.where(d.min(axis=0) < tol, np.argmin(d, axis=0), -1)
        for k in range(len(vps)):
            m = owner == k
            if m.sum() >= 2:
                vps[k] = _refit(seg[m], 1.0 - (d[k, m] / tol[m]) ** 2, vps[k])
    d = _endpoint_distance(seg, vps)
    return vps, np.where(d.min(axis=0) < tol, np.argmin(d, axis=0), -1)


def _inside(v: np.ndarray, window: np.ndarray) -> np.ndarray:
    """Which homogeneous points (H, 3) lie in the window |x| <= wx, |y| <= wy (conditioned)."""
    w = np.where(np.abs(v[:, 2]) < 1e-12, np.nan, v[:, 2])
    with np.errstate(invalid="ignore"):
        return (np.abs(v[:, 0] / w) <= window[0]) & (np.abs(v[:, 1] / w) <= window[1])


def _vanishing_points(seg: np.ndarray, tol: np.ndarray, hypotheses: int, k_max: int,
                      window: np.ndarray, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The depth point and the others (homogeneous, (K, 3), depth first) and each segment's owner.

    First the architecture's points anywhere (vertical, lateral, at infinity or not): greedy
    MSAC over the same hypotheses, each pick taking the segments it explains away from the next,
    then competition. Those far outside the frame keep their segments (a one-point perspective's
    horizontals and verticals, which would otherwise agree with a spurious V on the horizon);
    the depth point is then the in-frame hypothesis whose support fans out most
    (`_spread_score`) over what is left, and all compete once more.
    """
    n = len(seg)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    lines = _hom_lines(seg)
    prob = length / length.sum()
    i = rng.choice(n, size=hypotheses, p=prob)
    j = rng.choice(n, size=hypotheses, p=prob)
    keep = i != j
    cand = np.cross(lines[i[keep]], lines[j[keep]])
    size = np.linalg.norm(cand, axis=1)
    cand = cand[size > 1e-12] / size[size > 1e-12, None]    # identical lines meet nowhere
    support = np.clip(1.0 - (_endpoint_distance(seg, cand) / tol) ** 2, 0.0, None)
    support *= length[None, :]                                  # (H, N)
    inside = _inside(cand, window)
    if not inside.any():
        return np.zeros((0, 3)), np.full(n, -1)

    free = np.ones(n, dtype=bool)
    picks = []
    for _ in range(k_max):
        score = support @ free
        b = int(np.argmax(score))
        if score[b] <= 0:
            break
        picks.append(cand[b])
        free &= support[b] <= 0
    far, owner = _compete(seg, np.array(picks), tol)
    out = ~_inside(far, window)
    free = ~np.isin(owner, np.flatnonzero(out))

    idx = np.flatnonzero(inside)
    score = _spread_score(seg, cand[idx], support[idx] * free[None, :])
    depth = cand[int(idx[np.argmax(score)])]
    return _compete(seg, np.vstack([depth[None], far[out]]), tol)


def _angles(seg: np.ndarray, vps: np.ndarray) -> np.ndarray:
    """(K, N) angle in degrees between each segment and its ray to each V (scale-free)."""
    half = 0.5 * np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    return np.degrees(np.arcsin(np.clip(_endpoint_distance(seg, vps) / half, 0.0, 1.0)))


def _angular_refit(seg: np.ndarray, vps: np.ndarray, max_deg: float, ambiguous: float,
                   rounds: int = 5) -> np.ndarray:
    """Every V refitted to the segments within `max_deg` of it, by angle rather than endpoint
    distance (each line weighted so that its residual is sin angle: short segments count as much
    as long ones, a long one no longer drags V off by its length alone). A segment within
    `ambiguous` x `max_deg` of a second V says nothing about which it belongs to (a horizontal
    near the horizon agrees with every V on it; a vertical below V with V and the vertical point
    alike) and is left out of every fit."""
    vps = vps.copy()
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    for _ in range(rounds):
        a = _angles(seg, vps)
        owner = np.where(a.min(axis=0) < max_deg, np.argmin(a, axis=0), -1)
        if len(vps) > 1:
            owner[np.sort(a, axis=0)[1] < ambiguous * max_deg] = -1
        for k in range(len(vps)):
            m = owner == k
            if m.sum() >= 2:
                vps[k] = _refit(seg[m], (1.0 - (a[k, m] / max_deg) ** 2) / length[m] ** 2, vps[k])
    return vps


def detect(
    image: np.ndarray,
    *,
    margin: float = 0.5,
    tolerance: float = 1.5,
    max_angle: float = 90.0,
    hypotheses: int = 3000,
    vanishing_points: int = 3,
    seed: int = 0,
    work_side: int = WORK_SIDE,
    upsample: bool = False,
    min_directions: int = 5,
    max_nfa: float = 1.0,
    refine_deg: float = 2.0,
    ambiguous: float = 2.0,
    long_share: float = 0.04,
    min_long: int = 5,
    lines: str = "lsd",
    file: str | Path | None = None,
) -> AutoVP:
    """The dominant vanishing point in or near the frame, or a StiacciatoError saying why not.

    `margin` widens the frame on each side by that share of its size; `tolerance` is the endpoint
    distance (working pixels) within which a segment converges on V; `vanishing_points` is how
    many points compete for the segments (depth, vertical, lateral and one spare). `refine_deg`
    and `ambiguous` are the final angular refit's (`_angular_refit`; 0 skips it). The candidate
    stands if it has `min_directions` distinct lines and either passes the a-contrario test
    (`max_nfa`) or gathers `min_long` segments at least `long_share` of the diagonal long (a
    photograph's many short segments can drown the test; blurred noise has no long ones) which
    pass the test on their own (module docstring, step 5).
    `lines` picks the segment detector (`LINE_DETECTORS`); `file` names the picture in a refusal.
    """
    t0 = time.perf_counter()
    h_in, w_in = image.shape[:2]
    grey, scale = _work_grey(image, work_side, upsample)
    seg_px = _segments_of(grey, None, lines)
    n = len(seg_px)
    if n < 4:
        raise StiacciatoError(f"no vanishing point: only {n} straight segments in the picture "
                              "(draw perspective lines or give vanishing_point)", file=file)
    h, w = h_in * scale, w_in * scale
    f = 0.5 * max(h, w)
    centre = np.array([0.5 * (w - 1), 0.5 * (h - 1)])
    seg = (seg_px - np.tile(centre, 2)) / f
    half = 0.5 * np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    tol = np.minimum(tolerance / f, half * math.sin(math.radians(max_angle)))
    rng = np.random.default_rng(seed)
    lim = np.array([(0.5 + margin) * w / f, (0.5 + margin) * h / f])
    vps, owner = _vanishing_points(seg, tol, hypotheses, vanishing_points, lim, rng)

    if len(vps) == 0 or not _inside(vps[:1], lim)[0]:
        raise StiacciatoError("no vanishing point in or near the frame: the picture's lines are "
                              "parallel or converge far outside it (draw perspective lines or give "
                              "vanishing_point)", file=file)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    best = 0
    mask = owner == best
    if refine_deg > 0:
        fine = (edge_fit(seg_px, grey) - np.tile(centre, 2)) / f
        ref = vps
        for window in ANNEAL:
            ref = _angular_refit(fine, ref, window * refine_deg, ambiguous)
        ref = ref[best]
        if _inside(ref[None], lim)[0]:
            vps[best] = ref
    v = vps[best][:2] / vps[best][2]
    inl = int(mask.sum())
    is_long = length * f >= long_share * math.hypot(h, w)
    long_inl = int(np.sum(mask & is_long))

    point = (v * f + centre) / scale                            # in the input's pixels

    # is this converging lines, or chance? distinct directions, then the a-contrario test
    dirs = _directions(seg[mask], v, 1.0) if inl else 0
    log_nfa = math.log10(hypotheses) + _log10_chance(mask, tol, length)
    nfa = 10.0 ** max(log_nfa, -300.0)
    escape, alone = long_inl >= min_long, ""
    if nfa > max_nfa and escape:
        long_nfa = hypotheses * 10.0 ** _log10_tail(mask[is_long], tol[is_long], length[is_long])
        escape = long_nfa <= max_nfa
        alone = (f", its {long_inl} long ones too, among the {int(is_long.sum())} long segments "
                 f"(NFA {long_nfa:.2g})")
    seconds = time.perf_counter() - t0
    if dirs < min_directions or (nfa > max_nfa and not escape):
        why = (f"only {dirs} distinct lines meet there (parallel families give two or three)"
               if dirs < min_directions else
               f"segments of random direction would gather as many (NFA {nfa:.2g}){alone}")
        raise StiacciatoError(
            f"no vanishing point found with confidence: the best candidate ({point[0]:.1f}, "
            f"{point[1]:.1f}) "
            f"gathers {inl} segments on {dirs} distinct lines ({long_inl} long), and {why}; the "
            "picture's converging lines, if any, are too faint or too few for the detector - "
            "draw perspective lines or give vanishing_point", file=file)
    confidence = 1.0 - 10.0 ** (log_nfa / 10.0) if log_nfa < 0 else 0.0
    return AutoVP(
        point=(float(point[0]), float(point[1])),
        inliers=inl,
        segments=seg_px / scale,
        inlier_mask=mask,
        confidence=float(confidence),
        nfa=float(nfa),
        directions=dirs,
        seconds=seconds,
    )
# ---------------------------------------------------------------------------------------------
# the picture


def draw(image: np.ndarray, result: AutoVP, *, other: tuple[float, float] | None = None
         ) -> np.ndarray:
    """vp.png: the picture dimmed, outliers grey, inliers red with their rays to V, V a cross.

    The canvas grows to include V when it lies outside the frame; `other` (e.g. the annotated V)
    is drawn as a blue ring for comparison. A picture over DRAW_SIDE is drawn scaled down, as
    overview.png is (a 24 MP vp.png was 14.5 MB); the label gives V in the picture's pixels.
    """
    grey = _grey(image)
    k = min(1.0, DRAW_SIDE / max(grey.shape))
    if k < 1.0:
        grey = cv2.resize(grey, (max(1, round(grey.shape[1] * k)), max(1, round(grey.shape[0] * k))),
                          interpolation=cv2.INTER_AREA)
    label = f"V = ({result.point[0]:.1f}, {result.point[1]:.1f})  {result.inliers} inliers"
    point = (result.point[0] * k, result.point[1] * k)
    other = (other[0] * k, other[1] * k) if other is not None else None
    h, w = grey.shape
    if other is not None and not (-w <= other[0] <= 2 * w and -h <= other[1] <= 2 * h):
        other = None                # too far out to draw without a canvas of absurd size
    pts = [point] + ([other] if other is not None else [])
    xs = [0.0, w - 1.0] + [p[0] for p in pts]
    ys = [0.0, h - 1.0] + [p[1] for p in pts]
    left, top = int(math.ceil(max(0.0, -min(xs)))) + 20 * (min(xs) < 0), \
        int(math.ceil(max(0.0, -min(ys)))) + 20 * (min(ys) < 0)
    right = int(math.ceil(max(0.0, max(xs) - (w - 1)))) + 20 * (max(xs) > w - 1)
    bottom = int(math.ceil(max(0.0, max(ys) - (h - 1)))) + 20 * (max(ys) > h - 1)
    base = cv2.cvtColor((grey.astype(np.float32) * 0.5 + 100).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    canvas = cv2.copyMakeBorder(base, top, bottom, left, right, cv2.BORDER_CONSTANT,
                                value=(255, 255, 255))
    thick = max(1, round(max(h, w) / 800))
    off = np.array([left, top, left, top], dtype=np.float64)
    seg = result.segments * k + off
    shift = 4
    f = float(1 << shift)
    vx, vy = point[0] + left, point[1] + top
    for s in seg[~result.inlier_mask]:
        cv2.line(canvas, (round(s[0] * f), round(s[1] * f)), (round(s[2] * f), round(s[3] * f)),
                 (150, 150, 150), 1, cv2.LINE_AA, shift)
    for s in seg[result.inlier_mask]:
        mx, my = 0.5 * (s[0] + s[2]), 0.5 * (s[1] + s[3])
        cv2.line(canvas, (round(mx * f), round(my * f)), (round(vx * f), round(vy * f)),
                 (120, 170, 255), 1, cv2.LINE_AA, shift)
    for s in seg[result.inlier_mask]:
        cv2.line(canvas, (round(s[0] * f), round(s[1] * f)), (round(s[2] * f), round(s[3] * f)),
                 (0, 0, 230), thick + 1, cv2.LINE_AA, shift)
    r = 6 * thick
    c = (round(vx), round(vy))
    cv2.line(canvas, (c[0] - 2 * r, c[1]), (c[0] + 2 * r, c[1]), (0, 160, 0), thick + 1, cv2.LINE_AA)
    cv2.line(canvas, (c[0], c[1] - 2 * r), (c[0], c[1] + 2 * r), (0, 160, 0), thick + 1, cv2.LINE_AA)
    cv2.circle(canvas, c, r, (0, 160, 0), thick + 1, cv2.LINE_AA)
    if other is not None:
        o = (round(other[0] + left), round(other[1] + top))
        cv2.circle(canvas, o, r + 3 * thick, (230, 80, 0), thick + 1, cv2.LINE_AA)
    cv2.putText(canvas, label, (10, 10 + 22 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * thick,
                (0, 0, 0), thick + 1, cv2.LINE_AA)
    return canvas


# ---------------------------------------------------------------------------------------------
# the build's use of it


def for_job(
    image: np.ndarray,
    lines: Sequence[Any],
    point: tuple[float, float] | None,
    auto: bool,
    *,
    disagree_px: float = DISAGREE_PX,
    file: str | Path | None = None,
) -> tuple[tuple[float, float] | None, dict[str, Any], np.ndarray | None]:
    """The scene stage's hook: (V to use or None, report keys, vp.png picture or None).

    `point` is the V the job gives (its `vanishing_point`, or the least-squares V of its lines).
    With `auto` or nothing given, the detected V is the one to use and the report warns that it
    was guessed from the picture; a refusal then is the build's error. Otherwise the detector
    only checks the annotation: it warns when the two differ by more than `disagree_px`, and a
    refusal is a note in the report (`detector`), neither an error nor a warning: the annotation
    stands, and a picture without detectable lines is no reason to doubt it.
    """
    use = auto or point is None
    try:
        found = detect(image, file=file)
    except StiacciatoError as err:
        if use and point is None:
            raise
        return None, {"detected": None, "detector": err.message, "warnings": []}, None
    section: dict[str, Any] = {"detected": found.as_dict()}
    warnings: list[str] = []
    x, y = found.point
    if use:
        section["source"] = "detected"
        why = "auto = true" if auto else "the job gives no lines and no vanishing_point"
        warnings.append(f"vanishing point ({x:.1f}, {y:.1f}) detected automatically ({why}): "
                        f"{found.inliers} converging segments, confidence {found.confidence:.2f} "
                        f"{SHOWN}")
    if point is not None:
        gap = float(math.hypot(x - point[0], y - point[1]))
        section["disagreement_px"] = round(gap, 2)
        if gap > disagree_px:
            what = "the annotated" if lines else "the given"
            warnings.append(f"{what} vanishing point ({point[0]:.1f}, {point[1]:.1f}) and the "
                            f"detected one ({x:.1f}, {y:.1f}) differ by {gap:.1f} px "
                            f"(more than {disagree_px:g}) {SHOWN}")
    section["warnings"] = warnings
    picture = draw(image, found, other=point if point is not None else None)
    return (found.point if use else None), section, picture
