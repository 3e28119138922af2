"""out/preview.png: the relief as a hand meets it — shaded under a raking light, so that every
step throws a visible edge — with its side profiles (issue 3, pictures).

Layout: the shaded top view; right of it the side profile (the relief seen from its right edge:
for each row the highest point over all columns, which shows how the stiacciato spends the depth
from the foreground to the horizon); under it the section through the middle row. Both are
drawn with the z exaggeration written beside them. 16-bit grey, as heightmap.png is (the
overview and cnc-sim.png are 8-bit: they are looked at, not measured).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..files import write_image

MAX_SIDE_PX = 1400
LIGHT_ELEVATION_DEG = 20.0    # raking: low over the surface so 0.4 mm steps cast a line
LIGHT_AZIMUTH_DEG = 135.0     # from the upper left, the painters' convention
PROFILE_PX = 120


def shade(z: np.ndarray, mm_per_px: float) -> np.ndarray:
    """Lambertian shading in [0, 1] of z (mm) on a grid of pitch mm_per_px, light raking."""
    z = np.asarray(z, dtype=np.float64)
    dzdx = np.gradient(z, mm_per_px, axis=1)
    dzdy = -np.gradient(z, mm_per_px, axis=0)         # rows grow downwards, y grows upwards
    el, az = math.radians(LIGHT_ELEVATION_DEG), math.radians(LIGHT_AZIMUTH_DEG)
    light = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    norm = np.sqrt(dzdx**2 + dzdy**2 + 1.0)
    lam = (-dzdx * light[0] - dzdy * light[1] + light[2]) / norm
    return np.clip(0.12 + 0.88 * np.clip(lam, 0.0, None) / light[2] * 0.5, 0.0, 1.0)


def render(z: np.ndarray, mm_per_px: float) -> np.ndarray:
    """The preview picture, float64 in [0, 1] (rows, columns)."""
    z = np.asarray(z, dtype=np.float32)
    rows, cols = z.shape
    f = min(1.0, MAX_SIDE_PX / max(rows, cols))
    if f < 1.0:
        z = cv2.resize(z, (max(2, round(cols * f)), max(2, round(rows * f))),
                       interpolation=cv2.INTER_AREA)
    pitch = mm_per_px * (cols - 1) / (z.shape[1] - 1)
    top = shade(z, pitch)
    zmax = float(z.max()) if z.size else 1.0
    exag = max(1.0, PROFILE_PX / max(zmax / pitch, 1e-9))
    # both strips as tall as the highest point, so the corner between them holds the caption
    # (sized by the mid row alone, a low middle, such as a painting's walls at the horizon,
    # cut the caption off at the picture's bottom edge)
    n = int(math.ceil(zmax / pitch * exag)) + 4
    front = _profile(z[z.shape[0] // 2], pitch, exag, n)        # section at mid-height
    side = _profile(z.max(axis=1), pitch, exag, n).T[:, ::-1]  # seen from the right
    h, w = top.shape
    ph = front.shape[0]
    gap = 8
    canvas = np.ones((h + gap + ph, w + gap + side.shape[1]))
    canvas[:h, :w] = top
    canvas[h + gap:, :w] = front
    canvas[:h, w + gap:] = side[:h]
    lines = ["side profile,", "mid section", f"z x{exag:.1f}" if exag > 1.0 else "true scale"]
    ink = np.zeros(canvas.shape, np.uint8)    # putText draws on 8-bit only: use it as a mask
    for k, text in enumerate(lines):          # in the free corner under the right profile
        cv2.putText(ink, text, (w + gap + 4, h + gap + 16 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, 255, 1, cv2.LINE_AA)
    canvas = np.minimum(canvas, 1.0 - 0.7 * ink / 255.0)
    return canvas


def _profile(height_mm: np.ndarray, pitch: float, exag: float, n: int) -> np.ndarray:
    """A silhouette strip n rows tall: dark below the profile curve, white above."""
    px = np.asarray(height_mm, dtype=np.float64) / pitch * exag
    rows = np.arange(n)[::-1][:, None]                # 0 at the bottom row
    return np.where(rows < px[None, :], 0.35, 1.0)


def write(path: str | Path, z: np.ndarray, mm_per_px: float) -> None:
    img = render(z, mm_per_px)
    write_image(path, np.rint(img * 65535.0).astype(np.uint16))
