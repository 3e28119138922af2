"""Render the synthetic `piazza` job: painting.png, regions.json and job.toml.

A loggia on a piazza in exact single-point perspective, built from a small 3D scene (metres) and
a pinhole camera, so that the painting and its annotations share one geometry:

    camera at (0, EYE, 0) looking along +Z;  x = CX + F*X/Z,  y = CY + F*(EYE - Y)/Z

so the vanishing point of every line parallel to Z is V = (CX, CY) = (600, 340) exactly.

Run with the project's virtual environment (numpy and OpenCV only; deterministic):

    .venv/bin/python jobs/piazza/make_piazza.py

Painting order of the annotation (later shapes cover earlier ones): floor, walls, ceiling, back
wall, the doorway (a hole in the back wall, a separate region painted after it), the tondo, the
arcades, then figures, table and so on from back to front.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
W, H = 1200, 800
CX, CY = 600.0, 340.0          # the vanishing point V
F = 600.0                      # focal length in pixels
EYE = 1.6                      # eye height (m)
HALF = 4.0                     # walls at X = -4 and X = +4
ZB = 10.0                      # back wall at Z = 10
CEIL = 4.8                     # ceiling height
RNG = np.random.default_rng(1425)


def proj(X: float, Y: float, Z: float) -> tuple[float, float]:
    return (CX + F * X / Z, CY + F * (EYE - Y) / Z)


def rnd(pts) -> list[list[float]]:
    return [[round(float(x), 2), round(float(y), 2)] for x, y in pts]


def ipoly(pts) -> np.ndarray:
    """Vertices rounded to the nearest pixel, as the spec fills polygons."""
    return np.rint(np.asarray(pts, dtype=np.float64)).astype(np.int32).reshape(-1, 1, 2)


def fill(img: np.ndarray, pts, colour) -> None:
    cv2.fillPoly(img, [ipoly(pts)], colour, lineType=cv2.LINE_8)


def mask_of(pts) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    cv2.fillPoly(m, [ipoly(pts)], 255, lineType=cv2.LINE_8)
    return m > 0


def contour_of(mask: np.ndarray, eps: float = 0.8) -> list[tuple[float, float]]:
    """Outer outline of a drawn mask, as a polygon (for figures drawn from several parts)."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea)
    c = cv2.approxPolyDP(c, eps, True)
    return [(float(p[0][0]), float(p[0][1])) for p in c]


# --------------------------------------------------------------------------- the geometry
# Corners of the back wall (Z = ZB) and where the wall/floor and wall/ceiling edges leave the image.
BL, BR = proj(-HALF, 0, ZB), proj(HALF, 0, ZB)            # (360, 436), (840, 436)
TL, TR = proj(-HALF, CEIL, ZB), proj(HALF, CEIL, ZB)      # (360, 148), (840, 148)
# floor/wall edge X = -4, Y = 0 meets x = 0 at Z = 4: (0, 580); ceiling edge meets y = 0 at x = 175
Z_EDGE = F * HALF / CX                                     # 4.0
FL_L, FL_R = proj(-HALF, 0, Z_EDGE), proj(HALF, 0, Z_EDGE)  # (0, 580), (1200, 580)
Z_TOP = F * (CEIL - EYE) / CY                               # ceiling edge reaches y = 0 here
CE_L, CE_R = proj(-HALF, CEIL, Z_TOP), proj(HALF, CEIL, Z_TOP)  # (175, 0), (1025, 0)

FLOOR = [FL_L, BL, BR, FL_R, (W - 1, H - 1), (0, H - 1)]
WALL_L = [(0, 0), CE_L, TL, BL, FL_L]
WALL_R = [(W - 1, 0), CE_R, TR, BR, FL_R]
CEILING = [CE_L, TL, TR, CE_R]
BACK = [TL, TR, BR, BL]


def arch_on_wall(side: int, z0: float, z1: float, spring: float, steps: int = 14):
    """An arched opening in the wall X = side*HALF between depths z0 < z1 (floor to arch)."""
    X = side * HALF
    r = (z1 - z0) / 2
    zc = (z0 + z1) / 2
    pts = [proj(X, 0, z0)]
    for k in range(steps + 1):
        a = math.pi - math.pi * k / steps          # from the near side over the top to the far
        pts.append(proj(X, spring + r * math.sin(a), zc + r * math.cos(a)))
    pts.append(proj(X, 0, z1))
    return pts


ARCHES = [(4.5, 5.7), (6.5, 7.7), (8.5, 9.5)]
ARCH_SPRING = 2.3
ARC_L = [arch_on_wall(-1, a, b, ARCH_SPRING) for a, b in ARCHES]
ARC_R = [arch_on_wall(+1, a, b, ARCH_SPRING) for a, b in ARCHES]


def frontal(X0: float, Y0: float, Z: float, pts2d):
    """Points (u, v) in metres on the frontal plane Z, offset (X0, Y0)."""
    return [proj(X0 + u, Y0 + v, Z) for u, v in pts2d]


# the doorway in the back wall: 1.6 m wide, arch on top, 3.2 m high
DOOR = [proj(-0.8, 0, ZB)] + [proj(-0.8 * math.cos(math.pi * k / 16), 2.4 + 0.8 * math.sin(math.pi * k / 16), ZB)
                              for k in range(17)] + [proj(0.8, 0, ZB)]
TONDO_C, TONDO_R = proj(-2.6, 3.3, ZB), 0.55 * F / ZB
TONDO = [(TONDO_C[0] + TONDO_R * math.cos(2 * math.pi * k / 32),
          TONDO_C[1] + TONDO_R * math.sin(2 * math.pi * k / 32)) for k in range(32)]

# table: front face at Z = 5.6 (cloth to the floor), top 0.8 m high and 0.8 m deep
TZ0, TZ1, TX0, TX1, TH = 5.6, 6.4, 0.7, 2.3, 0.8
TABLE_FRONT = [proj(TX0, 0, TZ0), proj(TX1, 0, TZ0), proj(TX1, TH, TZ0), proj(TX0, TH, TZ0)]
TABLE_TOP = [proj(TX0, TH, TZ0), proj(TX1, TH, TZ0), proj(TX1, TH, TZ1), proj(TX0, TH, TZ1)]
# a jug standing on the table top (frontal, default contact = pixel below its foot)
JZ, JX = 6.0, 1.2
JUG_UV = [(-0.07, 0), (0.07, 0), (0.11, 0.08), (0.12, 0.16), (0.08, 0.24), (0.05, 0.27),
          (0.07, 0.31), (-0.07, 0.31), (-0.05, 0.27), (-0.08, 0.24), (-0.12, 0.16), (-0.11, 0.08)]
JUG = frontal(JX, TH, JZ, JUG_UV)

# lamp hanging from the ceiling on a chain, at X = 0, Z = 7
LZ = 7.0
LAMP_TOP = proj(0, CEIL, LZ)
LAMP_UV = [(-0.02, CEIL), (0.02, CEIL), (0.02, 3.55), (0.16, 3.45), (0.22, 3.3), (0.12, 3.15),
           (0.04, 3.05), (-0.04, 3.05), (-0.12, 3.15), (-0.22, 3.3), (-0.16, 3.45), (-0.02, 3.55)]
LAMP = frontal(0, 0, LZ, LAMP_UV)

# figures: (label, X, Z, height m, robe, mantle, skin, hair, halo)
FIGURES = [
    ("friar",    2.6, 9.0, 1.70, (110, 80, 55), (90, 62, 40), (225, 185, 150), (60, 40, 25), False),
    ("lady",    -1.2, 7.2, 1.62, (40, 90, 150), (170, 40, 40), (235, 200, 170), (170, 120, 50), False),
    ("merchant", 2.9, 5.2, 1.78, (150, 40, 45), (40, 95, 60), (220, 175, 140), (50, 35, 25), False),
    ("saint",   -1.9, 4.4, 1.80, (200, 190, 160), (185, 120, 40), (225, 185, 150), (120, 90, 60), True),
    ("boy",      0.4, 3.3, 1.35, (70, 130, 70), (200, 160, 60), (235, 195, 160), (90, 60, 30), False),
]


def figure_parts(X: float, Z: float, h: float):
    """Robe, mantle, head and halo polygons of a standing figure (metres -> pixels)."""
    s = h / 1.75
    robe = [(-0.28, 0), (0.28, 0), (0.24, 0.5), (0.21, 1.05), (0.23, 1.40), (0.13, 1.50),
            (-0.13, 1.50), (-0.23, 1.40), (-0.21, 1.05), (-0.24, 0.5)]
    mantle = [(-0.24, 1.44), (-0.05, 1.47), (0.10, 1.20), (0.22, 0.70), (0.26, 0.25),
              (0.10, 0.30), (-0.08, 0.75), (-0.22, 1.05)]
    robe = frontal(X, 0, Z, [(u * s, v * s) for u, v in robe])
    mantle = frontal(X, 0, Z, [(u * s, v * s) for u, v in mantle])
    hc = proj(X, 1.62 * s, Z)
    hr = 0.11 * s * F / Z
    neck = frontal(X, 0, Z, [(-0.05 * s, 1.45 * s), (0.05 * s, 1.45 * s), (0.05 * s, 1.56 * s),
                             (-0.05 * s, 1.56 * s)])
    return robe, mantle, neck, hc, hr


def bird_poly():
    cx, cy = 806.0, 214.0
    pts = [(-34, -14), (-18, -6), (-6, -2), (4, -10), (20, -30), (30, -34), (22, -16), (12, 0),
           (22, 2), (30, 0), (26, 6), (12, 8), (-2, 10), (-14, 14), (-22, 10), (-12, 4), (-24, -4)]
    return [(cx + u, cy + v) for u, v in pts]


BIRD = bird_poly()

# --------------------------------------------------------------------------- painting


def noise(scale: float = 6.0, sigma: float = 2.0) -> np.ndarray:
    n = RNG.normal(0, 1, (H, W)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma)
    return n / (n.std() + 1e-6) * scale


def paint() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    img = np.zeros((H, W, 3), np.float32)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    masks: dict[str, np.ndarray] = {}

    # ceiling: coffers on Y = CEIL, seen from below
    c = np.zeros_like(img)
    c[:] = (150, 120, 95)
    for i in range(8):
        for j in range(12):
            z0, z1 = 4.0 + j * 0.8, 4.0 + (j + 1) * 0.8
            if z0 >= ZB:
                continue
            z1 = min(z1, ZB)
            x0, x1 = -HALF + i, -HALF + i + 1
            m = 0.12
            quad = [proj(x0 + m, CEIL, z0 + m), proj(x1 - m, CEIL, z0 + m),
                    proj(x1 - m, CEIL, z1 - m), proj(x0 + m, CEIL, z1 - m)]
            fill(c, quad, (95, 70, 55))
            inner = [proj(x0 + 0.3, CEIL, z0 + 0.25), proj(x1 - 0.3, CEIL, z0 + 0.25),
                     proj(x1 - 0.3, CEIL, z1 - 0.25), proj(x0 + 0.3, CEIL, z1 - 0.25)]
            fill(c, inner, (40, 60, 120))
            rc = proj((x0 + x1) / 2, CEIL, (z0 + z1) / 2)
            rr = max(1, int(round(0.08 * F / ((z0 + z1) / 2))))
            cv2.circle(c, (int(round(rc[0])), int(round(rc[1]))), rr, (210, 170, 60), -1)
    m = mask_of(CEILING)
    masks["ceiling"] = m
    img[m] = c[m]

    # walls: warm plaster, stone courses receding to V, darker towards the back
    for side, poly in ((-1, WALL_L), (1, WALL_R)):
        w = np.zeros_like(img)
        w[:] = (205, 170, 120)
        dist = np.abs(xx - CX) / CX               # 1 at the image edge, 0 at V's column
        shade = 0.70 + 0.30 * dist + (0.04 if side < 0 else -0.04)
        w *= shade[..., None]
        X = side * HALF
        for y in (0.4, 3.3, 3.45, CEIL - 0.35):      # plinth, string courses, cornice
            p0, p1 = proj(X, y, Z_EDGE * 0.6), proj(X, y, ZB)
            cv2.line(w, (int(p0[0]), int(p0[1])), (int(round(p1[0])), int(round(p1[1]))),
                     (120, 95, 70), 2, cv2.LINE_AA)
        plinth = [proj(X, 0, 2.0), proj(X, 0, ZB), proj(X, 0.4, ZB), proj(X, 0.4, 2.0)]
        fill(w, plinth, (150, 135, 115))
        frieze = [proj(X, 3.45, 2.0), proj(X, 3.45, ZB), proj(X, CEIL - 0.35, ZB), proj(X, CEIL - 0.35, 2.0)]
        fill(w, frieze, (175, 95, 70))
        # pilasters between the arches
        for z in (4.0, 6.1, 8.1, 9.8):
            pil = [proj(X, 0, z), proj(X, 0, z + 0.3), proj(X, 3.3, z + 0.3), proj(X, 3.3, z)]
            fill(w, pil, (225, 215, 195))
        m = mask_of(poly)
        masks["wall_left" if side < 0 else "wall_right"] = m
        img[m] = w[m]

    # back wall with the doorway (its hole) and a tondo
    b = np.zeros_like(img)
    b[:] = (220, 195, 150)
    fill(b, [proj(-HALF, 3.45, ZB), proj(HALF, 3.45, ZB), proj(HALF, CEIL - 0.35, ZB),
             proj(-HALF, CEIL - 0.35, ZB)], (175, 95, 70))
    fill(b, [proj(-HALF, 0, ZB), proj(HALF, 0, ZB), proj(HALF, 0.4, ZB), proj(-HALF, 0.4, ZB)],
         (150, 135, 115))
    frame = [proj(-1.0, 0, ZB)] + [proj(-1.0 * math.cos(math.pi * k / 16),
                                        2.4 + 1.0 * math.sin(math.pi * k / 16), ZB)
                                   for k in range(17)] + [proj(1.0, 0, ZB)]
    fill(b, frame, (235, 228, 210))
    m = mask_of(BACK)
    masks["back_wall"] = m
    img[m] = b[m]

    d = np.zeros_like(img)
    sky = np.clip((yy - 244) / 100.0, 0, 1)[..., None]
    d[:] = 0
    d += (1 - sky) * np.array((110, 160, 215), np.float32) + sky * np.array((200, 220, 235), np.float32)
    hills = CY + 6 + 8 * np.sin(xx / 11.0) + 5 * np.sin(xx / 5.3 + 1)
    d[yy > hills] = (110, 140, 90)
    d[yy > CY + 24] = (175, 160, 120)          # the piazza beyond, paved
    m = mask_of(DOOR)
    masks["doorway"] = m
    img[m] = d[m]

    t = np.zeros_like(img)
    t[:] = (60, 95, 170)
    cv2.circle(t, (int(round(TONDO_C[0])), int(round(TONDO_C[1]))), int(TONDO_R * 0.55),
               (240, 240, 235), -1)
    cv2.circle(t, (int(round(TONDO_C[0])), int(round(TONDO_C[1]))), int(TONDO_R),
               (235, 225, 190), 3)
    m = mask_of(TONDO)
    masks["tondo"] = m
    img[m] = t[m]

    # floor: terracotta and stone tiles, 1 m, receding to V
    f = np.zeros_like(img)
    f[:] = (190, 180, 160)
    for i in range(-4, 4):
        for j in range(0, 10):
            z0, z1 = 1.0 + j, 2.0 + j
            col = (180, 80, 55) if (i + j) % 2 == 0 else (225, 215, 190)
            fill(f, [proj(i, 0, z0), proj(i + 1, 0, z0), proj(i + 1, 0, z1), proj(i, 0, z1)], col)
    depth = np.clip((yy - CY) / (H - CY), 0, 1)
    f *= (0.72 + 0.28 * depth)[..., None]
    m = mask_of(FLOOR)
    masks["floor"] = m
    img[m] = f[m]

    # arcades: openings in the side walls, dark inside, lighter towards the opening's far edge
    for name, arcs in (("arcade_left", ARC_L), ("arcade_right", ARC_R)):
        a = np.zeros_like(img)
        a[:] = (60, 45, 40)
        g = np.clip(np.abs(xx - CX) / CX, 0, 1)
        a *= (0.8 + 0.5 * (1 - g))[..., None]
        m = np.zeros((H, W), bool)
        for arc in arcs:
            m |= mask_of(arc)
        masks[name] = m
        img[m] = a[m]

    # figures, table, jug, lamp, bird: back to front
    items: list[tuple[float, str]] = [(z, lab) for lab, _, z, *_ in FIGURES]
    items += [(TZ0, "table"), (LZ, "lamp")]
    for z, lab in sorted(items, key=lambda t: -t[0]):
        if lab == "table":
            tf = np.zeros_like(img)
            tf[:] = (150, 35, 40)
            for k in range(9):
                x = TABLE_FRONT[0][0] + (TABLE_FRONT[1][0] - TABLE_FRONT[0][0]) * (k + 0.5) / 9
                cv2.line(tf, (int(x), 0), (int(x), H), (120, 25, 30), 2)
            m = mask_of(TABLE_FRONT)
            masks["table_front"] = m
            img[m] = tf[m]
            tt = np.zeros_like(img)
            tt[:] = (238, 232, 215)
            tt *= (0.85 + 0.15 * np.clip((yy - 405) / 25.0, 0, 1))[..., None]
            m = mask_of(TABLE_TOP)
            masks["table_top"] = m
            img[m] = tt[m]
            jg = np.zeros_like(img)
            jg[:] = (200, 190, 170)
            jc = proj(JX, 0, JZ)[0]
            jg *= (0.75 + 0.35 * np.clip(1 - np.abs(xx - jc + 3) / 10.0, 0, 1))[..., None]
            m = mask_of(JUG)
            masks["jug"] = m
            img[m] = jg[m]
        elif lab == "lamp":
            lp = np.zeros_like(img)
            lp[:] = (90, 80, 60)
            lp[yy > proj(0, 3.5, LZ)[1]] = (200, 160, 60)
            m = mask_of(LAMP)
            masks["lamp"] = m
            img[m] = lp[m]
        else:
            _, X, Z, h, robe_c, mantle_c, skin, hair, halo = next(fg for fg in FIGURES if fg[0] == lab)
            robe, mantle, neck, hc, hr = figure_parts(X, Z, h)
            fg = np.zeros_like(img)
            m = np.zeros((H, W), np.uint8)
            if halo:
                cv2.circle(fg, (int(round(hc[0])), int(round(hc[1] - hr * 0.2))), int(round(hr * 1.55)),
                           (225, 185, 60), -1)
                cv2.circle(m, (int(round(hc[0])), int(round(hc[1] - hr * 0.2))), int(round(hr * 1.55)), 1, -1)
            fill(fg, robe, robe_c)
            cx0 = proj(X, 0, Z)[0]
            folds = np.clip(np.cos((xx - cx0) / max(2.0, 0.05 * F / Z)), -1, 1)
            fg *= (0.88 + 0.1 * folds)[..., None]
            fill(fg, mantle, mantle_c)
            fill(fg, neck, skin)
            cv2.circle(fg, (int(round(hc[0])), int(round(hc[1]))), int(round(hr)), skin, -1)
            cv2.ellipse(fg, (int(round(hc[0])), int(round(hc[1] - hr * 0.25))),
                        (int(round(hr * 1.02)), int(round(hr * 0.8))), 0, 180, 360, hair, -1)
            for poly in (robe, mantle, neck):
                cv2.fillPoly(m, [ipoly(poly)], 1)
            cv2.circle(m, (int(round(hc[0])), int(round(hc[1]))), int(round(hr)), 1, -1)
            poly = contour_of(m > 0)
            FIGURE_POLYS[lab] = poly
            mm = mask_of(poly)
            masks[lab] = mm
            img[mm] = fg[mm]

    bd = np.zeros_like(img)
    bd[:] = (245, 245, 240)
    bd[yy > 214] = (215, 215, 210)
    m = mask_of(BIRD)
    masks["bird"] = m
    img[m] = bd[m]

    img += noise(5.0, 1.2)[..., None]           # fresco grain
    img = np.clip(img, 0, 255).astype(np.uint8)
    return img, masks


FIGURE_POLYS: dict[str, list[tuple[float, float]]] = {}

# --------------------------------------------------------------------------- annotations


def shape(label: str, pts, kind: str = "polygon") -> dict:
    return {"label": label, "points": rnd(pts), "group_id": None, "description": "",
            "shape_type": kind, "flags": {}}


def annotations() -> dict:
    shapes = [shape("floor", FLOOR), shape("wall_left", WALL_L), shape("wall_right", WALL_R),
              shape("ceiling", CEILING), shape("back_wall", BACK), shape("doorway", DOOR),
              shape("tondo", TONDO)]
    shapes += [shape("arcade_left", a) for a in ARC_L]
    shapes += [shape("arcade_right", a) for a in ARC_R]
    items: list[tuple[float, str]] = [(z, lab) for lab, _, z, *_ in FIGURES]
    items += [(TZ0, "table"), (LZ, "lamp")]
    for z, lab in sorted(items, key=lambda t: -t[0]):
        if lab == "table":
            shapes += [shape("table_front", TABLE_FRONT), shape("table_top", TABLE_TOP),
                       shape("jug", JUG)]
        elif lab == "lamp":
            shapes.append(shape("lamp", LAMP))
        else:
            shapes.append(shape(lab, FIGURE_POLYS[lab]))
    shapes.append(shape("bird", BIRD))
    # the ceiling/left-wall edge, as a LabelMe perspective line
    shapes.append(shape("vanishing", [CE_L, TL], "line"))
    return {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": "painting.png",
            "imageData": None, "imageHeight": H, "imageWidth": W}


def fmt(p) -> str:
    return f"[{p[0]:g}, {p[1]:g}]"


def job_toml() -> str:
    fx = lambda v: round(v, 2)
    # contacts, computed from the geometry
    arc_l_contact = (fx(proj(-HALF, 1.0, 6.3)[0]), fx(proj(-HALF, 1.0, 6.3)[1]))   # on a pilaster
    arc_r_contact = (fx(proj(HALF, 1.0, 6.3)[0]), fx(proj(HALF, 1.0, 6.3)[1]))
    top_contact = (fx(proj((TX0 + TX1) / 2, TH, TZ0)[0]), fx(proj((TX0 + TX1) / 2, TH, TZ0)[1]) + 1.0)
    lamp_contact = (fx(LAMP_TOP[0]), fx(LAMP_TOP[1]))
    tondo_src = (fx(proj(-2.6, 1.8, ZB)[0]), fx(proj(-2.6, 1.8, ZB)[1]))
    return f'''# Generated by make_piazza.py (do not edit by hand: edit the script and run it again).
title  = "Piazza: a loggia in single-point perspective"
artist = "stiacciato (synthetic test painting)"
image  = "painting.png"

[segmentation]
labelme = "regions.json"

[perspective]
# the floor/wall edges (X = -4 and X = +4 at Y = 0) and the floor-tile edge X = -1; they meet at V = (600, 340).
# The ceiling/left-wall edge is a LabelMe "line" shape labelled "vanishing" in regions.json.
lines = [
  [{fmt(FL_L)}, {fmt(BL)}],
  [{fmt(FL_R)}, {fmt(BR)}],
  [[315, 796], [540, 436]],
]

[regions.floor]                 # auto: horizontal-lower (crosses the column x = 600)
main = true

[regions.wall_left]             # auto: vertical-left; touches the floor (bounding trapezoid)
on = "floor"

[regions.wall_right]            # auto: vertical-right; touches the floor (bounding trapezoid)
on = "floor"

[regions.ceiling]               # auto: horizontal-upper; meets the left wall at the back corner
on = "wall_left"
contact = {fmt(TL)}

[regions.back_wall]
type = "frontal"
on = "floor"

[regions.doorway]               # the hole in the back wall: the view of the distant hills
type = "frontal"
height = 0.04

[regions.tondo]                 # a roundel on the back wall, as high as the wall around it
type = "frontal"
height_at = {fmt(tondo_src)}

[regions.arcade_left]           # the arches of the left wall, lying in its plane
type = "vertical-left"
on = "wall_left"
contact = {fmt(arc_l_contact)}

[regions.arcade_right]
type = "vertical-right"
on = "wall_right"
contact = {fmt(arc_r_contact)}

[regions.friar]
type = "frontal"
on = "floor"

[regions.lady]
type = "frontal"
on = "floor"

[regions.lamp]                  # hangs from the ceiling on its chain
type = "frontal"
on = "ceiling"
contact = {fmt(lamp_contact)}

[regions.table_front]           # the cloth hanging to the floor
type = "frontal"
on = "floor"

[regions.table_top]             # does not cross x = 600: its type is declared
type = "horizontal-lower"
on = "table_front"
contact = {fmt(top_contact)}

[regions.jug]                   # stands on the table top (default contact: the pixel below its foot)
type = "frontal"
on = "table_top"

[regions.merchant]
type = "frontal"
on = "floor"

[regions.saint]
type = "frontal"
on = "floor"

[regions.boy]
type = "frontal"
on = "floor"

[regions.bird]                  # flying: no contact, its grey is given
type = "frontal"
height = 0.35

[relief]                        # fits the default printer (Prusa MK4, 250 x 210 mm)
width_mm = 180
depth_mm = 8.0
base_mm = 3.0
operator = "stiacciato"
stiacciato = {{ foreground = 0.5, compression = 3.0 }}
'''


def main() -> None:
    img, _ = paint()
    cv2.imwrite(str(HERE / "painting.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    (HERE / "regions.json").write_text(json.dumps(annotations(), indent=1) + "\n", encoding="utf-8")
    (HERE / "job.toml").write_text(job_toml(), encoding="utf-8")
    print(f"V = ({CX:g}, {CY:g}); wrote painting.png ({W}x{H}), regions.json, job.toml")


if __name__ == "__main__":
    main()
