"""Automatic vanishing point (issue 7): found on a rendered perspective, refused without one."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from stiacciato.cli import main
from stiacciato.errors import StiacciatoError
from stiacciato.files import write_image
from stiacciato.scene import autovp

SHARED = Path(__file__).resolve().parents[2] / "shared"
V = (331.3, 207.8)


def perspective(v=V, size=(640, 480), seed=3) -> np.ndarray:
    """One-point perspective as a painter's floor and walls: wedges of alternating tone meeting at
    V (their borders are the orthogonals), a plain back wall around V, floor courses and door
    jambs (horizontals and verticals, whose own vanishing points are at infinity), and grain."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 150, np.uint8)
    vx, vy = v
    f = 16                                                  # fillPoly with 4 fractional bits
    angles = np.radians(np.arange(7.0, 360.0, 360.0 / 26) + rng.uniform(-3, 3, 26))
    far = 2000.0
    for k in range(len(angles)):
        a0, a1 = angles[k], angles[(k + 1) % len(angles)]
        poly = np.array([[vx, vy], [vx + far * np.cos(a0), vy + far * np.sin(a0)],
                         [vx + far * np.cos(a1), vy + far * np.sin(a1)]])
        cv2.fillPoly(img, [np.round(poly * f).astype(np.int32)], 90 if k % 2 else 200,
                     cv2.LINE_AA, 4)
    x0, x1, y0, y1 = vx - 70, vx + 90, vy - 60, vy + 50     # the back wall hides V itself
    cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), 120, -1)
    for y in (y1 + 60, y1 + 130):                           # floor courses
        cv2.rectangle(img, (0, int(y)), (w, int(y) + 6), 60, -1)
    for x in (x0 - 120, x1 + 140):                          # door jambs
        cv2.rectangle(img, (int(x), int(y0 - 40)), (int(x) + 8, int(y1 + 30)), 70, -1)
    img = img.astype(np.float32) + rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("lines", autovp.LINE_DETECTORS)
def test_synthetic_perspective_within_one_pixel(lines):
    found = autovp.detect(perspective(), lines=lines)
    assert np.hypot(found.point[0] - V[0], found.point[1] - V[1]) <= 1.0
    assert found.inliers >= 20 and found.confidence > 0.9
    assert found.inlier_mask.shape == (len(found.segments),)


def test_deterministic_and_scale_independent():
    img = perspective(seed=5)
    a, b = autovp.detect(img), autovp.detect(img)
    assert a.point == b.point and a.inliers == b.inliers
    big = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC)
    c = autovp.detect(big, work_side=800)
    assert np.hypot(c.point[0] / 3 - V[0], c.point[1] / 3 - V[1]) <= 1.5


@pytest.mark.parametrize("lines", autovp.LINE_DETECTORS)
@pytest.mark.parametrize("kind", ["grid", "noise", "blank", "blur"])
def test_no_converging_lines_is_refused(kind, lines):
    rng = np.random.default_rng(1)
    if kind == "grid":
        img = np.full((480, 640), 200, np.uint8)
        for y in range(20, 480, 30):
            cv2.line(img, (10, y), (630, y), 0, 2)
        for x in range(20, 640, 40):
            cv2.line(img, (x, 10), (x, 470), 0, 2)
    elif kind == "noise":
        img = (rng.random((480, 640)) * 255).astype(np.uint8)
    elif kind == "blur":
        img = cv2.GaussianBlur((rng.random((480, 640)) * 255).astype(np.uint8), (0, 0), 3)
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)
    else:
        img = np.full((480, 640, 3), 128, np.uint8)
    with pytest.raises(StiacciatoError, match="no vanishing point"):
        autovp.detect(img, lines=lines)


def planks(seed=1, count=30, size=(640, 480)) -> np.ndarray:
    """Chance with long lines: 30 planks (rotated rectangles 40-200 px long, 25-60 px wide, of
    random tone, direction and place) on blurred noise; no two of their edges aim anywhere."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.float32), (0, 0), 2.0)
    img = cv2.normalize(img, None, 60, 190, cv2.NORM_MINMAX)
    for _ in range(count):
        c, a, length = rng.uniform([0, 0], [w, h]), rng.uniform(0, 180), rng.uniform(40, 200)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(length), rng.uniform(25, 60)),
                             float(a)))
        cv2.fillPoly(img, [np.round(box * 16).astype(np.int32)], float(rng.uniform(0, 255)),
                     cv2.LINE_AA, 4)
    return img.astype(np.uint8)


@pytest.mark.parametrize("lines", autovp.LINE_DETECTORS)
def test_long_segments_that_chance_explains_are_refused(lines):
    """FLD and EDLines find long segments wherever there are long edges; five of them meeting a
    V by chance are no evidence (they answered the School of Athens 919 px off at NFA 174, and
    these planks at NFA 350 / 80 with 6 / 8 long inliers, LSD at NFA 17): the long ones must
    pass the test too."""
    img = planks()
    best = autovp.detect(img, lines=lines, max_nfa=float("inf"))    # the candidate, unrefused
    assert best.nfa > 1.0
    with pytest.raises(StiacciatoError, match=r"its \d+ long ones too, among the \d+ long"):
        autovp.detect(img, lines=lines)


@pytest.mark.parametrize("lines", autovp.LINE_DETECTORS)
def test_school_of_athens_is_refused(lines):
    """The review's case: FLD and EDLines answered Raphael's fresco at confidence 0, 919 / 1137
    px from the hand-drawn V (984, 777), through five long inliers that chance explains."""
    path = SHARED / "paintings" / "raphael-school-of-athens.jpg"
    if not path.is_file():
        pytest.skip(f"{path} not present (the paintings live outside the repository)")
    with pytest.raises(StiacciatoError, match="no vanishing point found with confidence"):
        autovp.detect(cv2.imread(str(path)), lines=lines)


def test_long_tail_is_the_exact_poisson_binomial_tail():
    """Equal chances make it the binomial tail; a dozen of 200 is far from a normal tail."""
    length, tol = np.full(200, 40.0), np.full(200, 1.5)
    p = 2.0 / np.pi * np.arcsin(1.5 / 20.0)
    for k in (0, 1, 12, 40):
        mask = np.arange(200) < k
        want = 1.0 if k == 0 else float(np.sum([math.comb(200, j) * p ** j * (1 - p) ** (200 - j)
                                                for j in range(k, 201)]))
        assert 10.0 ** autovp._log10_tail(mask, tol, length) == pytest.approx(want, rel=1e-9)


def test_unknown_line_detector_is_a_programming_error():
    with pytest.raises(ValueError, match="unknown line detector"):
        autovp.detect(perspective(), lines="hough")


def test_draw_covers_v_outside_the_frame():
    img = perspective()
    found = autovp.detect(img)
    pic = autovp.draw(img, found, other=(700.0, -40.0))
    assert pic.ndim == 3 and pic.shape[1] > 640 and pic.shape[0] > 480


def test_for_job_modes():
    img = perspective()
    v, section, pic = autovp.for_job(img, (), None, False)            # nothing given: detected
    assert v is not None and section["source"] == "detected" and section["warnings"]
    assert pic is not None
    v, section, _ = autovp.for_job(img, ((1, 2), (3, 4)), (V[0] + 0.5, V[1]), False)
    assert v is None and section["disagreement_px"] < 2 and not section["warnings"]
    v, section, _ = autovp.for_job(img, ((1, 2), (3, 4)), (V[0] + 40, V[1]), False)
    assert v is None and "differ by" in section["warnings"][0]
    # `check` prints these too and writes nothing: point at the build's picture, not "check it"
    assert section["warnings"][0].endswith("(a build draws the segments in out/vp.png)")
    v, section, _ = autovp.for_job(img, (), (V[0] + 40, V[1]), True)   # auto wins over a point
    assert v is not None and abs(v[0] - V[0]) < 1
    blank = np.full((100, 100), 9, np.uint8)
    with pytest.raises(StiacciatoError):
        autovp.for_job(blank, (), None, True)
    v, section, pic = autovp.for_job(blank, (), (5.0, 5.0), False)    # annotation stands
    assert v is None and pic is None and not section["warnings"]
    assert "no vanishing point" in section["detector"]


def test_york_sample_image():
    data = SHARED / "vp-benchmark"
    if not (data / "ground-truth.json").is_file():
        pytest.skip(f"{data} not present (the York Urban sample lives outside the repository)")
    truth = json.loads((data / "ground-truth.json").read_text())["images"]["P1040839"]
    found = autovp.detect(cv2.imread(str(data / "P1040839.jpg")))
    gt = np.asarray(truth["in_frame_vps"])
    assert np.min(np.hypot(*(gt - found.point).T)) < 10


@pytest.mark.parametrize("name", ["P1020819", "P1040795"])
def test_york_photographs_are_answered(name):
    """Photographs whose many short segments drown the a-contrario test: their long converging
    segments, which pass the test on their own, carry the answer (refused before that rule)."""
    data = SHARED / "vp-benchmark"
    if not (data / "ground-truth.json").is_file():
        pytest.skip(f"{data} not present (the York Urban sample lives outside the repository)")
    truth = json.loads((data / "ground-truth.json").read_text())["images"][name]
    found = autovp.detect(cv2.imread(str(data / f"{name}.jpg")))
    gt = np.asarray(truth["in_frame_vps"])
    assert np.min(np.hypot(*(gt - found.point).T)) < 7


@pytest.mark.parametrize("name, was_px", [("P1080015", 21.4), ("P1080056", 15.2)])
def test_york_photographs_whose_long_segments_chance_explains_are_refused(name, was_px):
    """Five long inliers used to answer these too, `was_px` from the truth: their long ones do
    not pass the test alone (NFA 66 and 733 among the long segments), so they are a guess."""
    data = SHARED / "vp-benchmark"
    if not (data / "ground-truth.json").is_file():
        pytest.skip(f"{data} not present (the York Urban sample lives outside the repository)")
    with pytest.raises(StiacciatoError, match=r"its \d+ long ones too, among the \d+ long"):
        autovp.detect(cv2.imread(str(data / f"{name}.jpg")))


def test_stiacciato_vp_refusal_names_the_picture(tmp_path):
    blank = tmp_path / "blank.png"
    write_image(blank, np.full((120, 160), 128, np.uint8))
    r = CliRunner().invoke(main, ["vp", str(blank)])
    assert r.exit_code == 2 and r.output.startswith(f"stiacciato: error: {blank}: no vanishing")


def test_draw_scales_a_large_picture_down_as_the_overview():
    """vp.png of a 24 MP painting was drawn at full size (14.5 MB); it is drawn at 3000 px at
    most, V's cross where V is on that scale, its label in the picture's own pixels."""
    small = perspective()
    big = cv2.resize(small, None, fx=7.5, fy=7.5, interpolation=cv2.INTER_LINEAR)   # 4800 x 3600
    found = autovp.detect(big)
    pic = autovp.draw(big, found)
    assert max(pic.shape[:2]) == autovp.DRAW_SIDE and pic.shape[1] == 3000
    k = 3000 / big.shape[1]
    x, y = round(found.point[0] * k), round(found.point[1] * k)
    r = 6 * round(3000 / 800)                  # the cross's arm: 2r each way of V
    arm = pic[y, x - 2 * r: x + 2 * r + 1]
    assert np.sum(np.all(arm == (0, 160, 0), axis=-1)) > 2 * r   # green along the cross's arm
