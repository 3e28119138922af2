"""Livewire polygons (issue 7): seeds every 40-80 px snap to the true boundary (IoU >= 0.97)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.job import livewire
from stiacciato.job.labelme import Shape


def mask_of(poly: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.floor(poly + 0.5).astype(np.int32).reshape(-1, 1, 2)], 1)
    return m.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def seeds_along(truth: np.ndarray, spacing: float, rng: np.random.Generator, jitter: float = 2.0
                ) -> np.ndarray:
    """Seeds on the true boundary every `spacing` px of arc (a rough start), clicked to ±jitter px."""
    cs, _ = cv2.findContours(truth.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=len).reshape(-1, 2).astype(float)
    arc = np.r_[0, np.cumsum(np.hypot(*np.diff(c, axis=0).T))]
    at = np.arange(rng.uniform(0, spacing), arc[-1], spacing)
    idx = np.searchsorted(arc, at).clip(0, len(c) - 1)
    return c[idx] + rng.uniform(-jitter, jitter, (len(idx), 2))


def paint(truth: np.ndarray, fg, bg, rng, noise=6.0, texture=False) -> np.ndarray:
    h, w = truth.shape
    img = np.empty((h, w, 3), np.float32)
    img[:] = bg
    if texture:   # canvas weave and brush strokes: edges everywhere, weaker than the figure's
        yy, xx = np.mgrid[0:h, 0:w]
        weave = 18 * np.sin(xx / 3.1) * np.sin(yy / 2.7)
        strokes = cv2.GaussianBlur(rng.normal(0, 60, (h, w)).astype(np.float32), (0, 0), 4)
        img += (weave + strokes)[..., None]
    img[truth] = fg
    img += rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def disc(h=400, w=500):
    t = np.zeros((h, w), np.uint8)
    cv2.circle(t, (240, 210), 130, 1, -1)
    return t.astype(bool)


def concave(h=420, w=520):
    t = np.zeros((h, w), np.uint8)
    pts = np.array([[60, 60], [300, 60], [300, 150], [180, 150], [180, 250], [420, 250],
                    [460, 360], [250, 330], [60, 380], [110, 220]])
    cv2.fillPoly(t, [pts.reshape(-1, 1, 2)], 1)
    return t.astype(bool)


def figure(h=480, w=420):
    """A standing figure: head, draped body, an arm, on a textured ground."""
    t = np.zeros((h, w), np.uint8)
    cv2.circle(t, (210, 80), 38, 1, -1)
    cv2.ellipse(t, (210, 270), (85, 160), 0, 0, 360, 1, -1)
    cv2.ellipse(t, (300, 210), (80, 22), 35, 0, 360, 1, -1)
    cv2.rectangle(t, (190, 110), (230, 130), 1, -1)
    return t.astype(bool)


@pytest.mark.parametrize("name,make,fg,bg,texture", [
    ("disc", disc, (200, 180, 150), (60, 90, 120), False),
    ("concave", concave, (40, 40, 40), (210, 200, 190), False),
    ("figure", figure, (70, 40, 160), (150, 150, 140), True),
])
@pytest.mark.parametrize("spacing", [40, 80])
def test_seeds_snap_to_the_shape(name, make, fg, bg, texture, spacing):
    rng = np.random.default_rng(7)
    truth = make()
    img = paint(truth, fg, bg, rng, texture=texture)
    seeds = seeds_along(truth, spacing, rng)
    contour = livewire.snap(img, seeds)
    got = iou(mask_of(contour, truth.shape), truth)
    assert got >= 0.97, f"{name}: IoU {got:.3f} with {len(seeds)} seeds"
    assert contour.dtype == np.float64 and contour.shape[1] == 2


def test_deterministic_and_grey_16_bit():
    rng = np.random.default_rng(1)
    truth = concave()
    img = paint(truth, (40, 40, 40), (210, 200, 190), rng)
    seeds = seeds_along(truth, 60, rng)
    a, b = livewire.snap(img, seeds), livewire.snap(img, seeds)
    assert np.array_equal(a, b)
    grey16 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.uint16) * 257
    assert iou(mask_of(livewire.snap(grey16, seeds), truth.shape), truth) >= 0.97


def test_hundreds_of_seeds_on_a_large_picture():
    """A 24 MP painting, a region with 300 seeds: features once per region, paths per window
    (`bench/livewire_large.py` times it)."""
    h, w = 4000, 6000
    img = np.full((h, w), 90, np.uint8)
    truth = np.zeros((h, w), np.uint8)
    cv2.ellipse(truth, (3000, 2000), (2600, 1700), 0, 0, 360, 1, -1)
    img[truth > 0] = 170
    rng = np.random.default_rng(2)
    seeds = seeds_along(truth.astype(bool), 45, rng)
    assert len(seeds) >= 300
    contour = livewire.snap(img, seeds)
    assert iou(mask_of(contour, truth.shape), truth.astype(bool)) >= 0.99


def test_snap_shapes_and_snapped_labelme(tmp_path: Path):
    rng = np.random.default_rng(3)
    truth = disc()
    img = paint(truth, (200, 180, 150), (60, 90, 120), rng)
    seeds = seeds_along(truth, 60, rng)
    shapes = (Shape("ground", "rectangle", np.array([[0.0, 0.0], [499.0, 399.0]])),
              Shape("moon", "polygon", seeds, {"livewire": True}))
    out, snapped = livewire.snap_shapes(img, shapes)
    assert out[0] is shapes[0] and len(out[1].points) > len(seeds)
    assert list(snapped) == ["moon"] and np.array_equal(snapped["moon"][0][0], seeds)
    raw = {"version": "5.4.1", "imagePath": "painting.png", "imageData": "xx", "flags": {},
           "imageWidth": 500, "imageHeight": 400,
           "shapes": [{"label": "ground", "shape_type": "rectangle", "flags": {},
                       "points": [[0, 0], [499, 399]]},
                      {"label": "moon", "shape_type": "polygon", "flags": {"livewire": True},
                       "points": seeds.tolist()}]}
    lm = tmp_path / "regions.json"
    lm.write_text(json.dumps(raw))
    path = livewire.write_snapped(tmp_path / "out", lm, tmp_path / "painting.png", snapped)
    doc = json.loads(path.read_text())
    assert doc["imagePath"] == "../painting.png" and doc["imageData"] is None
    moon = doc["shapes"][1]
    assert moon["flags"]["livewire"] is False and len(moon["points"]) == len(out[1].points)
    assert doc["shapes"][0] == raw["shapes"][0]


def test_refusals():
    img = np.zeros((50, 50), np.uint8)
    with pytest.raises(StiacciatoError, match="at least 3 seeds"):
        livewire.snap(img, [[1, 1], [20, 20]])
    shapes = (Shape("x", "circle", np.array([[10.0, 10.0], [20.0, 10.0]]), {"livewire": True}),)
    with pytest.raises(StiacciatoError, match="region 'x'"):
        livewire.snap_shapes(img, shapes)


def test_seeds_outside_the_picture_are_refused_not_a_cv2_error():
    # seeds drawn on a larger picture (a LabelMe file without imageWidth/imageHeight) left the
    # region's crop empty, and cv2.GaussianBlur's assertion came out as a traceback
    img = np.zeros((50, 60), np.uint8)
    seeds = np.array([[100.0, 10.0], [140.0, 10.0], [120.0, 40.0]])
    shapes = (Shape("lion", "polygon", seeds, {"livewire": True}),)
    with pytest.raises(StiacciatoError, match=r"region 'lion'.*outside the picture \(60x50\)"):
        livewire.snap_shapes(img, shapes, file="regions.json")


def test_build_end_to_end_with_livewire_and_auto_v(tmp_path: Path):
    """A job with a livewire figure and `auto = true`: snapped contour, V detected, files out."""
    from stiacciato import pipeline

    from test_autovp import V, perspective

    img = cv2.cvtColor(perspective(), cv2.COLOR_GRAY2BGR)
    cv2.circle(img, (200, 380), 50, (40, 40, 200), -1)
    cv2.imwrite(str(tmp_path / "painting.png"), img)
    ang = np.arange(0, 2 * np.pi, 1.0)
    seeds = np.c_[200 + 50 * np.cos(ang), 380 + 50 * np.sin(ang)].round(1).tolist()
    lm = {"version": "5.4.1", "flags": {}, "imagePath": "painting.png", "imageData": None,
          "imageWidth": 640, "imageHeight": 480,
          "shapes": [{"label": "floor", "shape_type": "polygon", "flags": {},
                      "points": [[0, 260], [639, 260], [639, 479], [0, 479]]},
                     {"label": "figure", "shape_type": "polygon", "flags": {"livewire": True},
                      "points": seeds}]}
    (tmp_path / "regions.json").write_text(json.dumps(lm))
    (tmp_path / "job.toml").write_text(
        'image = "painting.png"\n[segmentation]\nlabelme = "regions.json"\n'
        '[perspective]\nauto = true\n[regions.floor]\nmain = true\n'
        '[regions.figure]\ntype = "frontal"\non = "floor"\n')
    result = pipeline.build(tmp_path, until="heightmap")
    out = result.out_dir
    persp = result.report["perspective"]
    assert persp["source"] == "detected" and persp["warnings"]
    vx, vy = result.report["vanishing_point"]
    assert np.hypot(vx - V[0], vy - V[1]) < 1
    assert (out / "vp.png").is_file() and (out / "overview.png").is_file()
    doc = json.loads((out / "regions.snapped.json").read_text())
    assert (out / doc["imagePath"]).resolve() == (tmp_path / "painting.png").resolve()
    figure = np.asarray(doc["shapes"][1]["points"])
    truth = np.zeros((480, 640), np.uint8)
    cv2.circle(truth, (200, 380), 50, 1, -1)
    assert iou(mask_of(figure, truth.shape), truth.astype(bool)) >= 0.97
    # saved by Notepad with a byte-order mark: read as the loader reads it (was a traceback)
    (tmp_path / "regions.json").write_bytes(b"\xef\xbb\xbf" + json.dumps(lm).encode())
    again = pipeline.build(tmp_path, until="heightmap", force=True)
    redo = json.loads((again.out_dir / "regions.snapped.json").read_text())
    assert redo["shapes"][1]["points"] == doc["shapes"][1]["points"]


def test_a_figure_cut_by_the_frame_keeps_the_frame_as_its_edge():
    """Seeds on the picture's edge (LabelMe gives x = width there) join straight along it: no
    painted edge runs along the frame, so a livewire between them cut through the figure's folds
    (Masolino's blue_figure lost 88 % of its area)."""
    h, w = 400, 360
    truth = np.zeros((h, w), np.uint8)
    cv2.ellipse(truth, (w, 200), (150, 170), 0, 0, 360, 1, -1)
    truth = truth.astype(bool)
    rng = np.random.default_rng(3)
    img = paint(truth, (70, 40, 160), (150, 150, 140), rng)
    for x in range(w - 130, w, 22):            # drapery folds: strong edges inside the figure
        img[truth & (np.abs(np.arange(w) - x) < 3)[None, :]] = (20, 10, 60)
    arc = [(w - 150 * np.sin(t), 200 - 170 * np.cos(t)) for t in np.linspace(0.02, np.pi - 0.02, 9)]
    seeds = np.array([(w, 30.0)] + arc + [(w, 370.0), (w, 200.0)])
    got = iou(mask_of(livewire.snap(img, seeds), truth.shape), truth)
    assert got >= 0.97, f"IoU {got:.3f}"
    # a pixel in from the last column (x = w - 2) is on the frame too: it was left unsnapped
    # there but not joined straight, and the livewire cut through the folds (IoU 0.86)
    for x in (w - 1.6, w - 2.0):
        near = np.array([(x, 30.0)] + arc + [(x, 370.0), (x, 200.0)])
        got = iou(mask_of(livewire.snap(img, near), truth.shape), truth)
        assert got >= 0.97, f"x = {x}: IoU {got:.3f}"


def test_a_seed_clicked_off_the_edge_leaves_no_spur():
    """A seed 12 px out in the flat background: the path ran out to it and back, and fillPoly
    painted that hairline into the region (a 10 px spike, up to 1 px wide; on Steenwijck's St
    Jerome three such hairs stuck out of the saint and his desk)."""
    rng = np.random.default_rng(1)
    truth = disc()
    img = paint(truth, (200, 180, 150), (60, 90, 120), rng)
    ang = np.radians(np.arange(0, 360, 45))
    seeds = np.c_[240 + 130 * np.cos(ang), 210 + 130 * np.sin(ang)]
    seeds[2] = [240, 210 + 130 + 12]                       # below the rim at (240, 340)
    poly = livewire.snap(img, seeds)
    got = np.zeros(truth.shape, np.uint8)
    cv2.fillPoly(got, [np.rint(poly).astype(np.int32).reshape(-1, 1, 2)], 1)
    got = got.astype(bool)
    outside = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_L2, 3)
    assert outside[got].max() < 4.0                        # the spur's forked foot, 3 px (was 10)
    assert iou(got, truth) > 0.99
    # and a hair exactly retraced is cut as well, the path's seam included
    hair = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3], [3, 2], [3, 1],
                     [3, 0], [4, 0], [5, 0], [5, 5], [0, 5]])
    assert livewire._drop_spurs(hair).tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0],
                                                   [5, 0], [5, 5], [0, 5]]


def test_a_seed_far_outside_the_picture_is_warned_of_and_still_put_on_the_edge(tmp_path: Path):
    """A seed typed 300 px past the right edge was moved onto it without a word; one a few
    pixels out (a figure cut by the frame) is said nothing of."""
    from stiacciato import pipeline
    from stiacciato.job import load

    from conftest import write_job

    seeds = [[200, 200], [260, 150], [900, 220], [260, 260]]
    near = [[200, 200], [260, 150], [610, 220], [260, 260]]            # 11 px out: the frame
    floor = {"label": "floor", "shape_type": "polygon", "flags": {},
             "points": [[0, 101], [599, 101], [599, 399], [0, 399]]}
    toml = ('image = "painting.png"\n[segmentation]\nlabelme = "regions.json"\n[perspective]\n'
            'vanishing_point = [300, 100]\n[regions.floor]\nmain = true\n'
            '[regions.lion]\ntype = "frontal"\nheight = 0.5\n')
    shapes = [floor, {"label": "lion", "shape_type": "polygon", "flags": {"livewire": True},
                      "points": seeds}]
    root = write_job(tmp_path / "far", toml, shapes)
    said = ("regions.json: shape 1 ('lion'): livewire seed 2 at (900, 220) lies 301 px outside "
            "the 600x400 picture and was moved onto its edge: drawn on another image, or a "
            "mistyped coordinate?")
    assert load(root).warnings == (said,)
    built = pipeline.build(root, until="heightmap")
    assert said in pipeline.report_warnings(built.report)
    # the contour is the one the seed put on the edge gives, as before
    edge = [[200, 200], [260, 150], [599, 220], [260, 260]]
    same = write_job(tmp_path / "edge", toml, [floor, {**shapes[1], "points": edge}])
    assert load(same).warnings == ()
    assert np.array_equal(np.load(built.out_dir / "heightmap.npy"),
                          np.load(pipeline.build(same, until="heightmap").out_dir
                                  / "heightmap.npy"))
    assert load(write_job(tmp_path / "near", toml,
                          [floor, {**shapes[1], "points": near}])).warnings == ()
