"""The closed solid (paper section 2.7: "side and backward walls are added to the mesh"): the top
surface, a wall under every boundary edge of it, and a flat back under the same boundary.

Closed by construction: the walls and the back are built from the top's own boundary vertices
(each copied once down to z = 0), so every top boundary edge is shared with exactly one wall
triangle, every wall's bottom edge with exactly one back triangle, and the back is a fan around
one centre vertex (no collinear slivers, which a fan from a corner along the straight sides
would give).
"""

from __future__ import annotations

import numpy as np


def to_mm(verts_px: np.ndarray, rows: int, mm_per_px: float) -> np.ndarray:
    """Sample frame (column, row, mm) -> the `Relief` frame: x = j p, y = (rows-1-i) p."""
    out = np.empty_like(np.asarray(verts_px, dtype=np.float64))
    out[:, 0] = verts_px[:, 0] * mm_per_px
    out[:, 1] = (rows - 1 - verts_px[:, 1]) * mm_per_px
    out[:, 2] = verts_px[:, 2]
    return out


def close(top_v: np.ndarray, top_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Top surface (mm, z > 0, a disc over a rectangle) -> closed solid (vertices, faces).

    Top faces are oriented up, walls out, the back down: every edge then appears once in each
    direction, which check.py verifies."""
    v = np.asarray(top_v, dtype=np.float64)
    t = np.asarray(top_t, dtype=np.int64).copy()
    e1 = v[t[:, 1], :2] - v[t[:, 0], :2]
    e2 = v[t[:, 2], :2] - v[t[:, 0], :2]
    down = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    t[down] = t[down][:, ::-1]
    # boundary = directed edges whose reverse is absent; counter-clockwise seen from above
    n = v.shape[0]
    d = np.concatenate((t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]))
    fwd = d[:, 0] * n + d[:, 1]
    rev = d[:, 1] * n + d[:, 0]
    boundary = d[~np.isin(fwd, rev)]
    bverts = np.unique(boundary)
    low = np.full(n, -1, dtype=np.int64)
    low[bverts] = n + np.arange(bverts.size)
    bottom = v[bverts].copy()
    bottom[:, 2] = 0.0
    centre_xy = 0.5 * (v[:, :2].min(axis=0) + v[:, :2].max(axis=0))
    centre = np.array([[centre_xy[0], centre_xy[1], 0.0]])
    c = n + bverts.size
    verts = np.concatenate((v, bottom, centre))
    uu, vv = boundary[:, 0], boundary[:, 1]
    ul, vl = low[uu], low[vv]
    walls = np.concatenate((np.column_stack((vv, uu, ul)), np.column_stack((vv, ul, vl))))
    back = np.column_stack((np.full(uu.size, c), vl, ul))
    faces = np.concatenate((t, walls, back))
    info = {"top_triangles": int(t.shape[0]), "wall_triangles": int(walls.shape[0]),
            "back_triangles": int(back.shape[0]), "boundary_vertices": int(bverts.size),
            "flipped_top_triangles": int(down.sum())}
    return verts, faces, info
