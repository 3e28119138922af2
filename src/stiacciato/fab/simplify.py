"""Douglas–Peucker on scan lines: which tip samples a toolpath keeps within its tolerance.

The toolpath planner (toolpath.py) decides what the tool must pass through; this decides which
of those samples the G-code needs, so that every dropped one lies within `tol` of its chord.
"""

from __future__ import annotations

import numpy as np


def simplify(z: np.ndarray, tol: float, keep: np.ndarray | None = None) -> np.ndarray:
    """Douglas–Peucker on many scan lines (rows of `z`, evenly spaced x): which samples to keep.

    Keeps both ends of every line and any sample `keep` forces; every dropped sample lies
    within `tol` (in z) of the chord between its kept neighbours.
    """
    z = np.asarray(z, dtype=np.float32)
    lines, n = z.shape
    force = np.zeros((lines, n), dtype=bool) if keep is None else keep.astype(bool, copy=True)
    if n:
        force[:, 0] = force[:, -1] = True
    x = np.broadcast_to(np.arange(n, dtype=np.float32), (lines, n))
    return simplify_flat(x.ravel(), z.ravel(), force.ravel(), tol).reshape(lines, n)


def simplify_flat(x: np.ndarray, z: np.ndarray, keep: np.ndarray, tol: float) -> np.ndarray:
    """Douglas–Peucker over a flat sequence of polylines z(x), split at the forced `keep`s.

    Every line's first and last sample must be forced. Several samples may share one x (a
    vertical move): a sample between two kept ones at the same x is within tolerance when it
    lies on that vertical segment. All segments split in parallel: each round splits every
    segment still out of tolerance at its worst sample, so the rounds equal the recursion depth
    of the classic algorithm, each a handful of numpy passes over the samples still open.
    """
    x = np.asarray(x, dtype=np.float32)
    z = np.asarray(z, dtype=np.float32)
    out = np.asarray(keep, dtype=bool).copy()
    m = len(z)
    if m == 0:
        return out
    out[0] = out[-1] = True
    idx = np.arange(m, dtype=np.int64)
    # Samples on the straight line through their neighbours (flat and planar stretches, most of
    # a bas-relief) can never be the worst of a segment's error, which is linear along such a
    # run: split only among the others. Collinear = same x spacing and slope within 1e-5 mm.
    cand = np.ones(m, dtype=bool)
    if m > 2:
        dz1, dz2 = z[1:-1] - z[:-2], z[2:] - z[1:-1]
        dx1, dx2 = x[1:-1] - x[:-2], x[2:] - x[1:-1]
        cand[1:-1] = ~((dx1 == dx2) & (dx1 > 0) & (np.abs(dz2 - dz1) <= 1e-5))
    cand |= out
    sub = np.flatnonzero(cand)
    if sub.size < m:
        kept = simplify_flat(x[sub], z[sub], out[sub], tol) if sub.size > 2 else out[sub]
        out[sub[kept]] = True
        # "collinear" allows 1e-5 mm a sample, which adds up along a gentle bend (a gradient
        # relief turns by 1e-6 a sample: one chord over 450 samples sat 0.1 mm below it), so
        # the chords are checked against every sample below, splitting where one strays
    # work only on the stretches between kept samples that are still out of tolerance
    lo = np.flatnonzero(out)
    seg_lo, seg_hi = lo[:-1], lo[1:]
    open_ = seg_hi - seg_lo > 1
    seg_lo, seg_hi = seg_lo[open_], seg_hi[open_]
    while seg_lo.size:
        lens = seg_hi - seg_lo - 1                       # interior samples per segment
        total = int(lens.sum())
        sid = np.repeat(np.arange(seg_lo.size), lens)
        pos = idx[:total] - np.repeat(np.cumsum(lens) - lens, lens) + seg_lo[sid] + 1
        a, b = seg_lo[sid], seg_hi[sid]
        xa, xb, za, zb = x[a], x[b], z[a], z[b]
        zi, xi = z[pos], x[pos]
        dx = xb - xa
        flat = dx == 0
        frac = np.where(flat, 0.0, (xi - xa) / np.where(flat, 1.0, dx))
        err = np.abs(zi - (za + (zb - za) * frac))
        if flat.any():
            vert = np.maximum(np.minimum(za, zb) - zi, zi - np.maximum(za, zb)).clip(min=0)
            err = np.where(flat, vert, err)
        starts = np.cumsum(lens) - lens
        segmax = np.maximum.reduceat(err, starts)
        bad = segmax > tol
        if not bad.any():
            break
        hit = np.flatnonzero((err == segmax[sid]) & bad[sid])
        _, first = np.unique(sid[hit], return_index=True)
        split = pos[hit[first]]
        out[split] = True
        bs = np.flatnonzero(bad)
        new_lo = np.concatenate([seg_lo[bs], split])
        new_hi = np.concatenate([split, seg_hi[bs]])
        keep_open = new_hi - new_lo > 1
        order = np.argsort(new_lo[keep_open], kind="stable")
        seg_lo, seg_hi = new_lo[keep_open][order], new_hi[keep_open][order]
    return out
