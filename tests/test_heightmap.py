"""The heightmap on synthetic scenes whose answer the spec's formulas give exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from stiacciato import pipeline
from stiacciato.job import load
from stiacciato.scene import stage
from conftest import poly, write_job
from test_review_refusals import BASE     # V = (300, 100), main = true on 'floor'

XV, YV = 300.0, 100.0
# two floor edges and a wall edge, all through V = (300, 100)
LINES = "[[[0, 250], [200, 150]], [[599, 249.5], [400, 150]], [[0, 10], [200, 70]]]"

SHAPES = [
    poly("floor", [[0, 101], [599, 101], [599, 399], [0, 399]]),
    poly("wall_left", [[0, 10], [200, 70], [200, 150], [0, 250]]),
    poly("wall_right", [[400, 70], [599, 10], [599, 249.5], [400, 150]]),
    poly("ceiling", [[200, 0], [400, 0], [350, 50], [250, 50]]),
    poly("lamp", [[290, 52], [310, 70]], "rectangle"),
    poly("figure", [[280, 200], [320, 300]], "rectangle"),
    poly("table_front", [[420, 260], [500, 320]], "rectangle"),
    poly("table_top", [[430, 240], [490, 240], [500, 259], [420, 259]]),
    poly("bird", [[100, 300], [130, 320]], "rectangle"),
    poly("angel", [[40, 330], [65, 330]], "circle"),
]

TOML = f"""
title = "test scene"
image = "painting.png"
[segmentation]
labelme = "regions.json"
[perspective]
lines = {LINES}
[regions.floor]
main = true
[regions.wall_left]
on = "floor"
[regions.wall_right]
on = "floor"
[regions.ceiling]
height = 0.6
[regions.lamp]
type = "frontal"
on = "ceiling"
contact = [300, 40]
[regions.figure]
type = "frontal"
on = "floor"
[regions.table_front]
type = "frontal"
on = "floor"
[regions.table_top]
type = "horizontal"
on = "table_front"
contact = [460, 260]
[regions.bird]
type = "frontal"
height_at = [300, 250]
[regions.angel]
type = "frontal"
height = 0.35
"""


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = write_job(tmp_path_factory.mktemp("scene") / "job", TOML, SHAPES)
    job = load(root)
    hm, _, _ = stage.compute(job)
    return job, hm


def interior(job, label: str, margin: int = 2) -> np.ndarray:
    k = job.names.index(label) + 1
    return ndimage.binary_erosion(job.labels == k, iterations=margin)


def check(hm, mask, expected) -> None:
    ys, xs = np.nonzero(mask)
    assert len(ys) > 50
    want = expected(xs.astype(np.float64), ys.astype(np.float64))
    np.testing.assert_allclose(hm.g[ys, xs], np.clip(want, 0, 1), atol=1e-6, rtol=0)


def test_vanishing_point_least_squares(scene):
    _, hm = scene
    assert hm.vanishing_point == pytest.approx((XV, YV), abs=1e-9)


def test_floor_ramp(scene):
    job, hm = scene
    check(hm, interior(job, "floor"), lambda x, y: (y - YV) / (399 - YV))
    assert hm.g[399, 10] == pytest.approx(1.0)


def test_frontal_figure_inherits_floor_grey_below_its_foot(scene):
    job, hm = scene
    g = (301 - YV) / (399 - YV)          # the pixel below the lowest row 300, at mean x 300
    check(hm, job.labels == job.names.index("figure") + 1, lambda x, y: np.full_like(x, g))
    p = {q.label: q for q in hm.planes}["figure"]
    assert p.contact == (300.0, 301.0) and p.depth == 1 and p.type == "frontal"


def _trapezoid_s(job, label, side):
    ys, xs = np.nonzero(job.labels == job.names.index(label) + 1)
    if side == "left":
        return np.max((ys - YV) / (XV - xs)), xs.min()
    return np.max((ys - YV) / (xs - XV)), xs.max()


@pytest.mark.parametrize("label,side", [("wall_left", "left"), ("wall_right", "right")])
def test_walls_from_the_bounding_trapezoid(scene, label, side):
    job, hm = scene
    s, x_edge = _trapezoid_s(job, label, side)
    cy = YV + s * abs(XV - x_edge)
    g_ref = (cy - YV) / (399 - YV)
    plane = {q.label: q for q in hm.planes}[label]
    assert plane.type == f"vertical-{side}" and plane.classified == "auto"
    assert plane.contact == pytest.approx((x_edge, cy))
    assert plane.g_ref == pytest.approx(g_ref, abs=1e-12)
    check(hm, interior(job, label), lambda x, y: g_ref * np.abs(x - XV) / abs(x_edge - XV))
    # the wall meets the floor along its bottom edge: both ramps agree on the tangent ray
    xb = np.array([50.0, 150.0]) if side == "left" else np.array([450.0, 550.0])
    yb = YV + s * np.abs(xb - XV)
    wall = g_ref * np.abs(xb - XV) / abs(x_edge - XV)
    floor = (yb - YV) / (399 - YV)
    np.testing.assert_allclose(wall, floor, atol=1e-12)


def test_ceiling_with_given_height(scene):
    job, hm = scene
    p = {q.label: q for q in hm.planes}["ceiling"]
    assert p.type == "horizontal-upper" and p.classified == "auto" and p.depth == 0
    assert p.reference[1] == 0.0
    check(hm, interior(job, "ceiling"), lambda x, y: 0.6 * np.abs(y - YV) / 100.0)


def test_lamp_hangs_from_the_ceiling(scene):
    job, hm = scene
    g = 0.6 * (YV - 40) / 100.0
    check(hm, job.labels == job.names.index("lamp") + 1, lambda x, y: np.full_like(x, g))
    assert {q.label: q for q in hm.planes}["lamp"].depth == 1


def test_table_top_by_explicit_contact(scene):
    job, hm = scene
    g_front = (321 - YV) / (399 - YV)
    check(hm, job.labels == job.names.index("table_front") + 1, lambda x, y: np.full_like(x, g_front))
    p = {q.label: q for q in hm.planes}["table_top"]
    assert p.type == "horizontal-lower" and p.classified == "declared" and p.depth == 2
    check(hm, interior(job, "table_top"), lambda x, y: g_front * np.abs(y - YV) / (260 - YV))


def test_height_at_reads_the_heightmap(scene):
    job, hm = scene
    g = (301 - YV) / (399 - YV)     # (300, 250) lies on the figure
    check(hm, job.labels == job.names.index("bird") + 1, lambda x, y: np.full_like(x, g))
    assert {q.label: q for q in hm.planes}["bird"].depth == 0


def test_height_at_on_background_reads_grey_0_and_is_warned(tmp_path):
    """The spec: g is read from the heightmap at that pixel, and uncovered pixels are 0. So the
    region lies at the background's level: built, as an outside implementation would, and
    named in the warnings (pointing at background is almost always a slip)."""
    root = write_job(tmp_path / "job", TOML.replace("height_at = [300, 250]",
                                                    "height_at = [100, 5]"), SHAPES)
    job = load(root)
    assert job.labels[5, 100] == 0
    hm, _, _ = stage.compute(job)
    k = job.names.index("bird") + 1
    assert {q.label: q for q in hm.planes}["bird"].g_ref == 0.0
    assert np.all(hm.g[job.labels == k] == 0.0)
    assert hm.report["regions"]["bird"]["g_ref"] == 0.0
    assert any(w.startswith("region 'bird' has reference grey 0 at ")
               and "its height_at [100, 5] reads grey 0 there (background" in w
               for w in hm.report["warnings"]), hm.report["warnings"]


def test_circle_and_painting_order(scene):
    job, hm = scene
    k = job.names.index("angel") + 1
    assert job.labels[330, 40] == k and job.labels[330, 40 + 26] != k
    check(hm, job.labels == k, lambda x, y: np.full_like(x, 0.35))
    # the figure painted after the floor covers it
    assert job.labels[250, 300] == job.names.index("figure") + 1


def test_background_and_clipping(scene):
    job, hm = scene
    assert hm.report["background_pixels"] == int((job.labels == 0).sum())
    assert (hm.g[job.labels == 0] == 0).all()
    assert all(r["clipped_pixels"] == 0 for r in hm.report["regions"].values())
    assert hm.g.dtype == np.float32 and hm.g.min() >= 0 and hm.g.max() <= 1


def test_build_writes_spec_outputs(tmp_path):
    root = write_job(tmp_path / "job", TOML, SHAPES)
    result = pipeline.build(root, until="heightmap")
    out = root / "out"
    for name in ("heightmap.png", "heightmap.npy", "report.json", "overview.png", "labels.png"):
        assert (out / name).is_file(), name
    import cv2
    png = cv2.imread(str(out / "heightmap.png"), cv2.IMREAD_UNCHANGED)
    g = np.load(out / "heightmap.npy")
    assert png.dtype == np.uint16 and g.dtype == np.float32 and g.shape == (400, 600)
    np.testing.assert_array_equal(png, np.rint(g.astype(np.float64) * 65535).astype(np.uint16))
    rep = json.loads((out / "report.json").read_text())
    assert rep["vanishing_point"] == pytest.approx([XV, YV])
    reg = rep["regions"]["table_top"]
    for key in ("type", "classified", "master", "contact", "reference", "g_ref", "depth", "pixels",
                "clipped_pixels"):
        assert key in reg
    assert reg["master"] == "table_front" and reg["contact"] == [460.0, 260.0]
    assert "heightmap" in rep["timings_s"] and result.report == rep
    assert not list(out.glob(".build-*"))


def test_label_map_indexed_and_rgb(tmp_path):
    import cv2
    lab = np.zeros((200, 300), np.uint16)
    lab[100:, :] = 7
    lab[120:180, 140:160] = 300
    toml = """image = "painting.png"
[segmentation]
labels = "regions.png"
[perspective]
vanishing_point = [150, 50]
[regions.ground]
main = true
label = 7
[regions.man]
type = "frontal"
on = "ground"
label = 300
"""
    root = write_job(tmp_path / "idx", toml, None, size=(300, 200))
    cv2.imwrite(str(root / "regions.png"), lab)
    hm, _, _ = stage.compute(load(root))
    assert hm.g[150, 10] == pytest.approx((150 - 50) / (199 - 50), abs=1e-6)
    assert hm.g[150, 150] == pytest.approx((180 - 50) / (199 - 50), abs=1e-6)

    rgb = np.zeros((200, 300, 3), np.uint8)
    rgb[100:] = (10, 200, 30)
    rgb[120:180, 140:160] = (255, 0, 0)
    toml_rgb = toml.replace("label = 7", 'color = "#0ac81e"').replace("label = 300", 'color = "#ff0000"')
    root = write_job(tmp_path / "rgb", toml_rgb, None, size=(300, 200))
    cv2.imwrite(str(root / "regions.png"), rgb[:, :, ::-1])
    hm2, _, _ = stage.compute(load(root))
    np.testing.assert_array_equal(hm.g, hm2.g)


def test_labelme_vanishing_lines_count(tmp_path):
    shapes = [poly("floor", [[0, 101], [599, 101], [599, 399], [0, 399]]),
              poly("vanishing", [[0, 250], [200, 150]], "line"),
              poly("vanishing", [[599, 249.5], [400, 150]], "line")]
    toml = 'image = "painting.png"\n[segmentation]\nlabelme = "regions.json"\n[regions.floor]\nmain = true\n'
    job = load(write_job(tmp_path / "j", toml, shapes))
    assert len(job.lines) == 2
    hm, section, _ = stage.compute(job)
    assert hm.vanishing_point == pytest.approx((XV, YV))


def test_ties_round_to_even_for_the_horizon_row_and_the_vertices(tmp_path):
    """The spec's round(): y_V = 100.5 puts the horizon in row 100, so a wall whose top row is
    100 is on it and one starting at row 101 is not; a vertex at x = 10.5 fills from column 10
    and one at 31.5 to column 32 (half up would give 11..32 and row 101)."""
    shapes = [poly("floor", [[0, 150], [599, 150], [599, 399], [0, 399]]),
              poly("wall", [[10.5, 100], [31.5, 100], [31.5, 140], [10.5, 140]]),
              poly("block", [[500, 101], [520, 101], [520, 140], [500, 140]])]
    toml = """image = "painting.png"
[segmentation]
labelme = "regions.json"
[perspective]
vanishing_point = [300.0, 100.5]
[regions.floor]
main = true
[regions.wall]
on = "floor"
[regions.block]
type = "frontal"
on = "floor"
"""
    job = load(write_job(tmp_path / "job", toml, shapes))
    k = job.names.index("wall") + 1
    cols = np.flatnonzero((job.labels == k).any(axis=0))
    assert (cols.min(), cols.max()) == (10, 32)
    planes = {q.label: q for q in stage.compute(job)[0].planes}
    assert planes["wall"].type == "vertical-left" and planes["wall"].classified == "auto"
    assert planes["floor"].classified == "auto"              # main = true without a type
    job2 = load(write_job(tmp_path / "job2", toml.replace("block]\ntype = \"frontal\"\non = \"floor\"",
                                                          "block]\non = \"floor\""), shapes))
    with pytest.raises(Exception, match="block.*meets neither the horizon"):
        stage.compute(job2)                                 # row 101 is not the horizon's
    # y_V = 100.6 rounds to row 101 (truncating would give 100): now the block is on it
    job3 = load(write_job(tmp_path / "job3", toml.replace("100.5]", "100.6]").replace(
        "block]\ntype = \"frontal\"\non = \"floor\"", "block]\non = \"floor\""), shapes))
    assert {q.label: q for q in stage.compute(job3)[0].planes}["block"].type == "vertical-right"


def test_check_says_where_v_came_from(tmp_path):
    """`check` read `V = (300.00, 100.00) from given` for job.toml's vanishing_point (and
    `from detected` for the detector's): the report's word, not where V came from."""
    from click.testing import CliRunner
    from stiacciato.cli import main

    shapes = [poly("floor", [[0, 101], [599, 101], [599, 399], [0, 399]])]
    for toml, says in ((BASE, "V = (300.00, 100.00) from vanishing_point in job.toml"),
                       (TOML.split("[regions.wall_left]")[0], "V = (300.00, 100.00) from 3 lines")):
        root = write_job(tmp_path / str(len(says)), toml, shapes)
        r = CliRunner().invoke(main, ["check", str(root)])
        assert r.exit_code == 0, r.output
        assert r.output.splitlines()[0] == f"{root}: 600x400, 1 regions, {says}"


def test_a_main_plane_with_a_type_is_reported_declared(tmp_path):
    toml = TOML.replace("[regions.floor]\nmain = true", "[regions.floor]\nmain = true\n"
                        "type = \"horizontal-lower\"")
    hm = stage.compute(load(write_job(tmp_path / "job", toml, SHAPES)))[0]
    assert {q.label: q for q in hm.planes}["floor"].classified == "declared"


def test_a_region_whose_reference_grey_is_not_above_zero_is_warned_of(tmp_path):
    """A figure on the floor whose contact is above the horizon: the spec's main-plane
    function gives it a negative grey and clipping flattens it to the background, legally and
    silently; the report, build and check say so, naming it."""
    toml = TOML.replace('[regions.figure]\ntype = "frontal"\non = "floor"',
                        '[regions.figure]\ntype = "frontal"\non = "floor"\ncontact = [300, 80]')
    root = write_job(tmp_path / "job", toml, SHAPES)
    result = pipeline.build(root, until="heightmap")
    w, bird = result.report["warnings"]         # the bird reads its grey off the figure
    assert bird.startswith("region 'bird' has reference grey 0 at")
    g_ref = (80 - YV) / (399 - YV)
    assert w.startswith(f"region 'figure' has reference grey {g_ref:.4g} at (300.0, 80.0): all "
                        "its 4141 pixels lie at the background's level (4141 clipped to 0)")
    from click.testing import CliRunner
    from stiacciato.cli import main
    for cmd in ("build", "check"):
        r = CliRunner().invoke(main, [cmd, str(root)])
        assert r.exit_code == 0 and f"  warning: {w}" in r.output
    assert pipeline.build(write_job(tmp_path / "ok", TOML, SHAPES),
                          until="heightmap").report["warnings"] == []


# --- a second scene: the rules the first one does not reach --------------------------------
# V = (300, 100) given directly. Every expected value below is the spec's formula evaluated by
# hand; LabelMe rectangles fill their corner pixels inclusively (asserted where it matters).

SHAPES2 = [
    poly("floor", [[0, 95], [599, 95], [599, 399], [0, 399]]),      # 5 rows above the horizon
    poly("vase", [[290, 260], [310, 299]], "rectangle"),             # before its master, the rug
    poly("door", [[20, 60], [80, 140]], "rectangle"),
    poly("picture", [[30, 70], [70, 70], [30, 110]]),                # lowest row: column 30 only
    poly("panel", [[500, 60], [560, 140]], "rectangle"),
    poly("rug", [[280, 300], [320, 350]], "rectangle"),
    poly("chest", [[420, 200], [470, 240]], "rectangle"),
    poly("cat", [[100, 150], [130, 170]], "rectangle"),
    poly("bird", [[150, 200], [170, 215]], "rectangle"),
]

TOML2 = BASE + """[regions.vase]
type = "frontal"
on = "rug"
[regions.door]
type = "vertical"
height = 0.5
[regions.picture]
type = "frontal"
on = "door"
[regions.panel]
height = 0.5
[regions.rug]
height = 0.8
[regions.chest]
type = "frontal"
on = "floor"
contact = [450, 460]
[regions.cat]
type = "frontal"
height_at = [440, 220]
[regions.bird]
type = "frontal"
height_at = [200.4, 330.6]
"""


@pytest.fixture(scope="module")
def scene2(tmp_path_factory):
    """Built in bands of 64 rows (the default 512 exceeds this picture): each band must use its
    own rows' distance from the horizon."""
    from stiacciato.scene import heightmap
    root = write_job(tmp_path_factory.mktemp("scene2") / "job", TOML2, SHAPES2)
    job = load(root)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(heightmap, "ROWS_PER_BAND", 64)
        hm, _, _ = stage.compute(job)
    return job, hm, {q.label: q for q in hm.planes}


def _mask(job, label: str) -> np.ndarray:
    return job.labels == job.names.index(label) + 1


def test_floor_above_the_horizon_is_clipped_to_0_and_counted(scene2):
    """G_main = (y - 100) / (399 - 100) is negative on rows 95..99: clipped to 0. Those rows
    hold 600 columns less the door's and the panel's 61 each: 5 x 478 = 2390 clipped pixels.
    The ramp below holds in every 64-row band."""
    job, hm, _ = scene2
    floor = _mask(job, "floor")
    assert np.all(hm.g[:100][floor[:100]] == 0.0)
    assert hm.report["regions"]["floor"]["clipped_pixels"] == 2390
    check(hm, interior(job, "floor") & (np.arange(400) >= 100)[:, None],
          lambda x, y: (y - 100) / 299)


@pytest.mark.parametrize("label,edge,run", [("door", 20, 280), ("panel", 560, 260)])
def test_non_touching_vertical_planes_take_their_height_at_the_far_column(scene2, label, edge,
                                                                          run):
    """height = 0.5 at the column farthest from V (door: x_min = 20, 280 from x_V; panel:
    x_max = 560, 260 from x_V), so G = 0.5 |x - 300| / 280 or / 260, 0.5 on that column. The
    door is a bare "vertical": its centroid (x 50) lies left of x_V; the panel is classified."""
    job, hm, planes = scene2
    m = _mask(job, label)
    cols = np.flatnonzero(m.any(axis=0))
    assert abs(cols[0 if label == "door" else -1] - 300) == run
    p = planes[label]
    assert p.type == f"vertical-{'left' if label == 'door' else 'right'}" and p.depth == 0
    assert p.classified == ("declared" if label == "door" else "auto")
    assert p.reference == (float(edge), 100.0) and p.g_ref == 0.5
    check(hm, m, lambda x, y: 0.5 * np.abs(x - 300) / run)
    assert hm.g[100, edge] == pytest.approx(0.5, abs=1e-7)


def test_non_touching_horizontal_lower_plane_takes_its_height_at_the_lowest_row(scene2):
    """The rug (rows 300..350, crossing x_V): G = 0.8 (y - 100) / (350 - 100)."""
    job, hm, planes = scene2
    rows = np.flatnonzero(_mask(job, "rug").any(axis=1))
    assert (rows[0], rows[-1]) == (300, 350)
    p = planes["rug"]
    assert p.type == "horizontal-lower" and p.reference == (300.0, 350.0)
    check(hm, _mask(job, "rug"), lambda x, y: 0.8 * (y - 100) / 250)


def test_a_slave_listed_before_its_master_is_solved_after_it(scene2):
    """The vase comes before the rug in the file; its default contact is the pixel below its
    lowest row, (300, 300), where the rug's function is 0.8 x 200 / 250 = 0.64."""
    job, hm, planes = scene2
    assert job.names.index("vase") < job.names.index("rug")
    p = planes["vase"]
    assert p.contact == (300.0, 300.0) and p.depth == 1
    assert p.g_ref == pytest.approx(0.64, abs=1e-12)
    check(hm, _mask(job, "vase"), lambda x, y: np.full_like(x, 0.64))


def test_frontal_on_a_wall_reads_the_walls_function_below_its_lowest_pixel(scene2):
    """The picture hangs on the door (a vertical plane: G depends on x). Its lowest row, 110,
    holds column 30 only, so c = (30, 111) — the mean x of that row, not the region's centroid
    (about 43) — and g_r = 0.5 x (300 - 30) / 280."""
    job, hm, planes = scene2
    m = _mask(job, "picture")
    assert np.flatnonzero(m[110]).tolist() == [30] and not m[111:].any()
    p = planes["picture"]
    g = 0.5 * 270 / 280
    assert p.contact == (30.0, 111.0) and p.g_ref == pytest.approx(g, abs=1e-12)
    check(hm, m, lambda x, y: np.full_like(x, g))


def test_grey_above_1_is_clipped_and_height_at_reads_the_clipped_heightmap(scene2):
    """The chest's contact (450, 460) lies below the floor's lowest row: g_r = 360 / 299 > 1,
    so every one of its 51 x 41 pixels is clipped to 1 and counted. The cat's height_at
    (440, 220) lies on the chest: it reads the heightmap there, 1, not the function's 1.204."""
    job, hm, planes = scene2
    chest = _mask(job, "chest")
    assert planes["chest"].g_ref == pytest.approx(360 / 299)
    assert chest.sum() == 51 * 41 and np.all(hm.g[chest] == 1.0)
    assert hm.report["regions"]["chest"]["clipped_pixels"] == 51 * 41
    assert planes["cat"].g_ref == 1.0
    assert np.all(hm.g[_mask(job, "cat")] == 1.0)


def test_height_at_is_read_at_the_pixel_the_point_rounds_to(scene2):
    """[200.4, 330.6] is pixel (x 200, y 331), on the floor: g = (331 - 100) / 299, not the
    floor's function at the unrounded point, (330.6 - 100) / 299."""
    job, hm, planes = scene2
    assert job.labels[331, 200] == job.names.index("floor") + 1
    g = 231 / 299
    assert planes["bird"].g_ref == pytest.approx(g, abs=1e-12)
    check(hm, _mask(job, "bird"), lambda x, y: np.full_like(x, g))


def test_three_lines_give_the_spec_least_squares_point_of_the_normalised_lines():
    """x = 0, x = 2 and y = 0 do not meet. Normalised (a^2 + b^2 = 1) they stack to rows
    (-1, 0, 0), (-1, 0, 2), (0, 1, 0) (signs aside); A^T A = [[2, 0, -2], [0, 1, 0],
    [-2, 0, 4]]. Its smallest eigenvalue is 3 - sqrt 5 (< 1, the y block), with eigenvector
    w = x (sqrt 5 - 1) / 2, so V = (2 / (sqrt 5 - 1), 0) = ((1 + sqrt 5) / 2, 0): the golden
    ratio. The second line's points are 5 apart, so without the normalisation it would weigh
    25 times as much; the first two lines alone meet nowhere (parallel)."""
    from stiacciato.scene.vanishing import residuals, vanishing_point
    segs = [((0.0, 0.0), (0.0, 1.0)), ((2.0, 0.0), (2.0, 5.0)), ((0.0, 0.0), (7.0, 0.0))]
    v = vanishing_point(segs)
    phi = (1 + 5 ** 0.5) / 2
    assert v == pytest.approx((phi, 0.0), abs=1e-12)
    # distances in pixels from V to each line, unsigned
    np.testing.assert_allclose(residuals(segs, v), [phi, 2 - phi, 0.0], atol=1e-12)
