"""The solid: closed by construction, checked twice, exact size, within the error bound."""

from __future__ import annotations

import os
import signal
import zipfile
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from stiacciato import profiles, signals
from stiacciato.errors import StiacciatoError
from stiacciato.mesh import check, export, solid, stage as mesh_stage, surface
from stiacciato.mesh import settings as mesh_settings
from stiacciato.relief import stage as relief_stage

import synth_scene


def _ctx(tmp_path: Path, relief: dict, solid_table: dict | None = None, profile="prusa-mk4"):
    tables = {"relief": relief}
    if solid_table is not None:
        tables["solid"] = solid_table
    cfg = SimpleNamespace(path=tmp_path / "job.toml", tables=tables, title="test relief")
    return SimpleNamespace(config=cfg, profile=profiles.load(profile), options={},
                           stage_dir=tmp_path, out_dir=tmp_path, progress=lambda m, f=None: None)


def assert_watertight(verts: np.ndarray, faces: np.ndarray) -> None:
    """Both checks of issue 3: manifold3d (no error, genus 0) and every edge in two faces."""
    import manifold3d

    m = manifold3d.Manifold(manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(verts, np.float64),
        tri_verts=np.ascontiguousarray(faces, np.uint64)))
    assert m.status() == manifold3d.Error.NoError
    assert m.genus() == 0
    assert m.volume() > 0
    und = np.sort(np.concatenate((faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]])), axis=1)
    _, counts = np.unique(und, axis=0, return_counts=True)
    assert np.all(counts == 2)


@pytest.mark.parametrize("operator", ["linear", "stiacciato", "gradient"])
def test_solid_is_watertight_exact_and_within_the_bound(tmp_path: Path, operator: str):
    hm = synth_scene.piazza()
    ctx = _ctx(tmp_path, {"width_mm": 200.0, "depth_mm": 8.0, "base_mm": 2.0,
                          "operator": operator}, {"max_error_mm": 0.03})
    relief, _ = relief_stage.run(ctx, hm)
    sol, section = mesh_stage.run(ctx, relief)
    rep = section["solid"]
    assert rep["checks"]["ok"] and not rep["checks"]["repaired"]
    # the STL as written, welded back: watertight by both checks
    verts, faces = export.read_stl(sol.stl)
    assert_watertight(verts, faces)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    assert lo == pytest.approx([0.0, 0.0, 0.0], abs=0.01)
    assert hi[0] == pytest.approx(200.0, abs=0.01)            # the requested width
    assert hi[1] == pytest.approx(relief.height_mm, abs=0.01)
    assert hi[2] == pytest.approx(10.0, abs=0.01)             # base + depth
    # the top surface within the error bound, measured independently at every sample
    top_px = np.column_stack((sol.vertices[:, 0] / relief.mm_per_px,
                              relief.z.shape[0] - 1 - sol.vertices[:, 1] / relief.mm_per_px,
                              sol.vertices[:, 2]))
    top = sol.faces[:rep["top_triangles"]]
    assert surface.max_deviation(relief.z, top_px, top) <= 0.03 + 1e-5
    assert rep["deviation_mm"] <= 0.03 + 1e-5
    assert rep["volume_mm3"] > 200.0 * relief.height_mm * 2.0   # more than the base alone


def test_3mf_is_in_millimetres_and_holds_the_same_mesh(tmp_path: Path):
    hm = synth_scene.steps(0.2)
    ctx = _ctx(tmp_path, {"width_mm": 60.0, "depth_mm": 4.0})
    relief, _ = relief_stage.run(ctx, hm)
    sol, _ = mesh_stage.run(ctx, relief)
    with zipfile.ZipFile(sol.threemf) as zf:
        assert {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model"} <= set(zf.namelist())
        root = ET.fromstring(zf.read("3D/3dmodel.model"))
    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    assert root.get("unit") == "millimeter"
    vs = root.findall(".//m:vertex", ns)
    ts = root.findall(".//m:triangle", ns)
    assert len(vs) == sol.vertices.shape[0] and len(ts) == sol.faces.shape[0]
    v = np.array([[float(e.get(k)) for k in "xyz"] for e in vs])
    f = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")] for e in ts])
    assert np.allclose(v, sol.vertices, atol=1e-6)
    assert_watertight(v, f)


def test_3mf_is_the_same_bytes_whenever_it_is_written(tmp_path: Path, monkeypatch):
    """The same mesh gives the same 3MF: its zip entries carried the writing time, so two
    builds of one job differed in relief.3mf alone (and a checksum could not tell a rebuild)."""
    import time as time_mod

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    export.write_3mf(tmp_path / "a.3mf", v, f)
    later = time_mod.time() + 3 * 86400          # days later: another zip timestamp
    monkeypatch.setattr(time_mod, "time", lambda: later)
    monkeypatch.setattr(time_mod, "localtime", lambda t=None: time_mod.gmtime(later))
    export.write_3mf(tmp_path / "b.3mf", v, f)
    assert (tmp_path / "a.3mf").read_bytes() == (tmp_path / "b.3mf").read_bytes()


def test_grid_surface_is_exact_and_delatin_is_smaller():
    rng = np.random.default_rng(0)
    z = np.cumsum(rng.standard_normal((60, 80)), axis=1)
    z = (z - z.min() + 1.0).astype(np.float32)               # above the back
    gv, gt = surface.grid(z)
    assert surface.max_deviation(z, gv, gt) == pytest.approx(0.0, abs=1e-9)
    dv, dt = surface.delatin(z, 0.1)
    assert surface.max_deviation(z, dv, dt) <= 0.1 + 1e-6
    assert dt.shape[0] < gt.shape[0]
    verts, faces, info = solid.close(solid.to_mm(gv, 60, 0.5), gt)
    assert check.check(verts, faces)["ok"]


def test_delatin_in_its_child_gives_what_pydelatin_gives_in_this_process():
    """The child process pydelatin runs in (so that Ctrl-C need not wait for it) hands back its
    surface unchanged, its error as it was raised, and its death as a refusal."""
    from pydelatin import Delatin

    z = np.cumsum(np.random.default_rng(1).standard_normal((70, 90)), axis=0) + 50.0
    v, t = surface.delatin(z, 0.05)
    tin = Delatin(z.astype(np.float32), max_error=0.05)
    assert np.array_equal(v[:, 0], np.rint(tin.vertices[:, 0]))
    assert np.array_equal(v[:, 1], 69 - np.rint(tin.vertices[:, 1]))
    assert np.array_equal(t, tin.triangles)
    with pytest.raises(ValueError) as here:
        int("seven")
    with pytest.raises(ValueError) as there:
        signals.in_child("int", int, "seven")
    assert str(there.value) == str(here.value)
    with pytest.raises(StiacciatoError) as died:       # the kernel's answer to running out
        signals.in_child("pydelatin", lambda: os.kill(os.getpid(), signal.SIGKILL))
    assert str(died.value) == "pydelatin was killed by SIGKILL before it finished (out of memory?)"


def test_a_broken_mesh_is_caught_and_repaired_or_refused():
    hm = synth_scene.steps(0.3)
    z = 2.0 + hm.g.astype(np.float64) * 4.0
    v, t = surface.delatin(z, 0.05)
    verts, faces, _ = solid.close(solid.to_mm(v, z.shape[0], 0.5), t)
    holed = faces[1:]                                         # one triangle missing
    assert check.check(verts, faces)["manifold3d"]["status"] == "NoError"
    res = check.check(verts, holed)                          # manifold3d 4 raises on it
    assert not res["ok"] and res["edge_count"]["edges_not_in_two_faces"] == 3
    assert res["manifold3d"] == {"status": "NotManifold", "genus": None, "volume_mm3": 0.0,
                                 "ok": False}
    try:
        rv, rf, rep = check.validate(verts, holed)
    except StiacciatoError as err:                           # loud, with the figures
        assert "not watertight" in str(err)
    else:
        assert rep["repaired"] and check.check(rv, rf)["ok"]


def test_solid_table_is_checked(tmp_path: Path):
    with pytest.raises(StiacciatoError, match="unknown key 'error'"):
        mesh_settings.parse({"error": 0.1}, {}, file="job.toml")
    with pytest.raises(StiacciatoError, match="max_error_mm must be a positive"):
        mesh_settings.parse({"max_error_mm": -1}, {})
    assert mesh_settings.parse({"max_error_mm": 0.1}, {"max_error_mm": 0.02}).max_error_mm == 0.02
    with pytest.raises(StiacciatoError, match=r"^--max-error-mm 50 is too coarse: the surface "
                       r"may stray at most 0.2 mm") as err:
        mesh_settings.parse({}, {"max_error_mm": 50.0}, file="job.toml")
    assert err.value.file is None                       # the option's mistake, not job.toml's
    with pytest.raises(StiacciatoError, match=r"^\[solid\] max_error_mm 0.5 is too coarse"):
        mesh_settings.parse({"max_error_mm": 0.5}, {})


def test_solid_loads_back_from_published_files(tmp_path: Path):
    import json

    hm = synth_scene.steps(0.2)
    ctx = _ctx(tmp_path, {"width_mm": 60.0, "depth_mm": 4.0})
    relief, rsec = relief_stage.run(ctx, hm)
    sol, ssec = mesh_stage.run(ctx, relief)
    (tmp_path / "report.json").write_text(json.dumps({**rsec, **ssec}))
    again = mesh_stage.load(ctx)
    assert again.faces.shape == sol.faces.shape
    assert np.allclose(np.sort(again.vertices, axis=0), np.sort(sol.vertices, axis=0), atol=1e-4)
    assert np.array_equal(again.relief.z, relief.z)
    assert again.report["triangles"] == sol.faces.shape[0]


def test_quadric_decimation_comparison_meets_the_same_bound():
    """The alternative mesher of the comparison (README) honours the bound it is given."""
    rng = np.random.default_rng(3)
    z = (np.cumsum(rng.standard_normal((40, 50)), axis=1) * 0.1 + 5.0).astype(np.float32)
    dv, dt = surface.delatin(z, 0.05)
    qv, qt = surface.qem(z, 0.05, start=dt.shape[0])
    assert surface.max_deviation(z, qv, qt) <= 0.05 + 1e-6
    assert qt.shape[0] >= dt.shape[0] * 0.8


def test_the_solid_is_closed_from_a_top_in_either_winding_and_its_back_is_flat_at_zero():
    """close() orients the top up itself (a triangulator may hand it either way) and builds the
    back, centre included, exactly on z = 0: the base's thickness is the relief's z there."""
    z = 2.0 + synth_scene.steps(0.3).g.astype(np.float64) * 4.0
    v, t = surface.delatin(z, 0.05)
    top = solid.to_mm(v, z.shape[0], 0.5)
    for tris in (t, t[:, ::-1]):
        verts, faces, info = solid.close(top, tris)
        assert check.edge_check(faces)["ok"] and info["top_triangles"] == len(t)
        assert info["flipped_top_triangles"] in (0, len(t))
        assert_watertight(verts, faces)
        assert np.array_equal(verts[: len(top)], top)             # the top as given
        assert np.all(verts[len(top):, 2] == 0.0)                # walls' feet and the back


def test_the_checks_refuse_a_face_turned_over_and_a_solid_with_a_hole_through_it():
    import manifold3d

    cube = manifold3d.Manifold.cube([4.0, 4.0, 1.0])
    ring = cube - manifold3d.Manifold.cube([2.0, 2.0, 3.0]).translate([1.0, 1.0, -1.0])
    for m, genus in ((cube, 0), (ring, 1)):
        mesh = m.to_mesh()
        verts = np.asarray(mesh.vert_properties, np.float64)[:, :3]
        faces = np.asarray(mesh.tri_verts, np.int64)
        res = check.check(verts, faces)
        assert res["edge_count"]["ok"] and res["manifold3d"]["genus"] == genus
        assert res["ok"] is (genus == 0)                         # a ring is no relief
    turned = faces.copy()
    turned[0] = turned[0, ::-1]
    edges = check.edge_check(turned)
    assert edges["edges_not_in_two_faces"] == 0 and edges["directed_edges_repeated"] == 3
    assert not edges["ok"]


def test_stl_facets_are_counter_clockwise_from_outside_with_outward_unit_normals(tmp_path):
    """Each record: the normal, then the corners in the solid's own winding (a slicer that
    trusts either finds the outside where it is), 50 bytes after an 80-byte header and count."""
    z = 2.0 + synth_scene.steps(0.3).g.astype(np.float64) * 4.0
    v, t = surface.delatin(z, 0.05)
    verts, faces, _ = solid.close(solid.to_mm(v, z.shape[0], 0.5), t)
    export.write_stl(tmp_path / "a.stl", verts, faces)
    raw = (tmp_path / "a.stl").read_bytes()
    n = int(np.frombuffer(raw[80:84], "<u4")[0])
    assert n == len(faces) and len(raw) == 84 + 50 * n
    rec = np.frombuffer(raw[84:], np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)),
                                            ("a", "<u2")]))
    assert np.array_equal(rec["v"], verts[faces].astype(np.float32))
    cross = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    assert np.allclose(rec["n"], cross / np.linalg.norm(cross, axis=1, keepdims=True), atol=1e-6)
    assert np.allclose(rec["n"][faces[:, 0] >= len(v)], [0.0, 0.0, -1.0])   # the back: down
