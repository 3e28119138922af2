"""Is the solid printable? Two independent checks, a repair, and a loud failure.

1. Edge counting (our own, exact, integer): every undirected edge in exactly two faces and every
   directed edge exactly once (consistent orientation), no degenerate face.
2. manifold3d: a `Manifold` built from the mesh must report `NoError` (an oriented 2-manifold)
   and genus 0 (a relief is a topological ball), with a positive volume.

If either fails, pymeshlab's cleaning filters repair the mesh (duplicate vertices/faces, null
faces, non-manifold edges and vertices, small holes, coherent orientation) and both checks run
again; if they still fail the build stops with the check results in the message.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import StiacciatoError


def edge_check(faces: np.ndarray) -> dict[str, Any]:
    f = np.asarray(faces, dtype=np.int64)
    d = np.concatenate((f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]))
    degenerate = int(((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])).sum())
    n = int(f.max()) + 1 if f.size else 0
    und = np.sort(d, axis=1)
    _, counts = np.unique(und[:, 0] * n + und[:, 1], return_counts=True)
    _, dcounts = np.unique(d[:, 0] * n + d[:, 1], return_counts=True)
    bad_edges = int((counts != 2).sum())
    bad_dir = int((dcounts != 1).sum())
    return {"edges": int(counts.size), "edges_not_in_two_faces": bad_edges,
            "directed_edges_repeated": bad_dir, "degenerate_faces": degenerate,
            "ok": bad_edges == 0 and bad_dir == 0 and degenerate == 0}


def manifold_check(verts: np.ndarray, faces: np.ndarray) -> dict[str, Any]:
    import manifold3d

    mesh = manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(verts, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64))
    try:
        m = manifold3d.Manifold(mesh)
        status = m.status()
    except getattr(manifold3d, "ManifoldError", ()) as err:
        # manifold3d 4 raises on a mesh that is not a manifold; older releases set the status
        status = err.code
    ok_status = status == manifold3d.Error.NoError
    genus = int(m.genus()) if ok_status else None
    volume = float(m.volume()) if ok_status else 0.0
    # the enum's name: str() of it is "Error.NoError" in older manifold3d, "No error" in 4
    return {"status": status.name, "genus": genus,
            "volume_mm3": round(volume, 3),
            "ok": bool(ok_status and genus == 0 and volume > 0)}


def check(verts: np.ndarray, faces: np.ndarray) -> dict[str, Any]:
    edges = edge_check(faces)
    man = manifold_check(verts, faces)
    return {"edge_count": edges, "manifold3d": man, "ok": edges["ok"] and man["ok"]}


def repair(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pymeshlab's cleaning filters, in the order MeshLab's own docs suggest."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(verts, np.float64),
                               face_matrix=np.asarray(faces, np.int32)))
    for name, kw in (("meshing_remove_duplicate_vertices", {}),
                     ("meshing_remove_duplicate_faces", {}),
                     ("meshing_remove_null_faces", {}),
                     ("meshing_repair_non_manifold_edges", {}),
                     ("meshing_repair_non_manifold_vertices", {}),
                     ("meshing_remove_unreferenced_vertices", {}),
                     ("meshing_close_holes", {"maxholesize": 1000}),
                     ("meshing_re_orient_faces_coherently", {})):
        try:
            ms.apply_filter(name, **kw)
        except pymeshlab.PyMeshLabException:
            continue
    m = ms.current_mesh()
    return (np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64))


def validate(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                            dict[str, Any]]:
    """Check; repair once if needed; fail loudly if the solid still is not watertight."""
    first = check(verts, faces)
    if first["ok"]:
        return verts, faces, {**first, "repaired": False}
    verts, faces = repair(verts, faces)
    second = check(verts, faces)
    if not second["ok"]:
        e, m = second["edge_count"], second["manifold3d"]
        raise StiacciatoError(
            f"the solid is not watertight even after repair: {e['edges_not_in_two_faces']} edges "
            f"not in exactly two faces, {e['directed_edges_repeated']} badly oriented, "
            f"{e['degenerate_faces']} degenerate faces; manifold3d status {m['status']}, "
            f"genus {m['genus']}")
    return verts, faces, {**second, "repaired": True, "before_repair": first}
