"""PNG label maps -> int32 label map: single channel = label indices, RGB = one colour a label."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import StiacciatoError
from ..files import read_image
from .model import RegionSpec


LABELS_MISSING = "label map not found: the one job.toml's `segmentation.labels` key names"


def read(path: Path, specs: dict[str, RegionSpec], size: tuple[int, int]
         ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Return (labels 1..k, names) with names taken from the region tables that claim a value."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
    except OSError:
        head = b""                      # read_image names what is wrong with the path
    if head.startswith(b"\xff\xd8\xff") or (head[:4] == b"RIFF" and head[8:12] == b"WEBP"):
        raise StiacciatoError("a label map must be lossless (PNG): JPEG or WebP compression "
                              "blurs every boundary into stray values that are no region's",
                              file=path)
    raw = read_image(path, missing=LABELS_MISSING)
    width, height = size
    if raw.shape[:2] != (height, width):
        raise StiacciatoError(f"label map is {raw.shape[1]}x{raw.shape[0]} but the image is "
                              f"{width}x{height}", file=path)
    palette = _png_palette(path)
    if palette is not None and any(spec.index is not None for spec in specs.values()):
        return _indexed(_palette_indices(raw, palette, path), specs, path)
    if raw.ndim == 2:
        if raw.dtype not in (np.uint8, np.uint16):
            raise StiacciatoError(f"an indexed label map holds 8 or 16 bit whole numbers, not "
                                  f"{raw.dtype}", file=path)
        return _indexed(raw, specs, path)
    if raw.ndim == 3 and raw.shape[2] in (3, 4) and raw.dtype == np.uint8:
        return _coloured(raw[:, :, 2::-1][:, :, :3], specs, path)  # BGR(A) -> RGB
    raise StiacciatoError("a label map is single-channel (8/16 bit indices) or 8-bit RGB", file=path)


def _indexed(raw: np.ndarray, specs: dict[str, RegionSpec], path: Path):
    by_value: dict[int, str] = {}
    for spec in specs.values():
        if spec.color is not None:
            raise StiacciatoError("an indexed label map names regions with 'label = N', not 'color'",
                                  file=path, region=spec.label)
        if spec.index is None:
            raise StiacciatoError("needs 'label = N' (its value in the label map)", file=path,
                                  region=spec.label)
        if spec.index in by_value:
            raise StiacciatoError(f"label {spec.index} is claimed by '{by_value[spec.index]}' too",
                                  file=path, region=spec.label)
        by_value[spec.index] = spec.label
    return _relabel(raw, by_value, lambda v: f"label-{v}", path)


def _coloured(rgb: np.ndarray, specs: dict[str, RegionSpec], path: Path):
    packed = (rgb[:, :, 0].astype(np.int64) << 16) | (rgb[:, :, 1].astype(np.int64) << 8) | rgb[:, :, 2]
    by_value: dict[int, str] = {}
    for spec in specs.values():
        if spec.index is not None:
            raise StiacciatoError("an RGB label map names regions with 'color = \"#rrggbb\"'",
                                  file=path, region=spec.label)
        if spec.color is None:
            raise StiacciatoError("needs 'color = \"#rrggbb\"' (its colour in the label map)",
                                  file=path, region=spec.label)
        r, g, b = spec.color
        value = (r << 16) | (g << 8) | b
        if value in by_value:
            raise StiacciatoError(f"colour is claimed by '{by_value[value]}' too", file=path,
                                  region=spec.label)
        by_value[value] = spec.label
    return _relabel(packed, by_value, lambda v: f"#{v:06x}", path)


def _relabel(raw: np.ndarray, by_value: dict[int, str], default_name, path: Path):
    """Values 1..k in increasing order of the map's own values (a look-up table, no sort)."""
    flat = raw.ravel()
    present = np.bincount(flat, minlength=1) > 0
    present[0] = False
    values = np.flatnonzero(present)
    for value, label in by_value.items():
        if value >= len(present) or not present[value]:
            raise StiacciatoError("its value is not in the label map", file=path, region=label)
    lut = np.zeros(len(present), dtype=np.int32)
    lut[values] = np.arange(1, len(values) + 1, dtype=np.int32)
    labels = lut[raw]
    names = tuple(by_value.get(int(v), default_name(int(v))) for v in values)
    return labels, names


def _png_palette(path: Path) -> np.ndarray | None:
    """The PLTE colours (n, 3) RGB of a palette PNG (colour type 3), else None.

    A palette PNG stores one 8-bit index a pixel: LabelMe's own export (labelme_export_json's
    label.png) and PASCAL VOC masks are such files, index = class. OpenCV hands back the
    palette's colours instead, so the index is recovered from them (see _palette_indices).
    """
    try:   # only the chunks before the pixels (PLTE precedes IDAT): the image is read once
        with open(path, "rb") as fh:
            if fh.read(8) != b"\x89PNG\r\n\x1a\n":
                return None
            colour_type = None
            while len(head := fh.read(8)) == 8:
                length, kind = int.from_bytes(head[:4], "big"), head[4:]
                if kind in (b"IDAT", b"IEND"):
                    break
                body = fh.read(length)
                fh.seek(4, 1)                                    # the chunk's CRC
                if kind == b"IHDR" and len(body) >= 10:
                    colour_type = body[9]
                elif kind == b"PLTE" and colour_type == 3:
                    return np.frombuffer(body[: len(body) // 3 * 3], dtype=np.uint8).reshape(-1, 3)
    except OSError:
        pass
    return None


def _palette_indices(raw: np.ndarray, palette: np.ndarray, path: Path) -> np.ndarray:
    """The palette index of each pixel, from the colour OpenCV decoded it to (BGR).

    Two entries of one colour cannot be told apart once decoded: refused if the map uses it.
    """
    bgr = raw if raw.ndim == 3 else np.dstack([raw] * 3)
    packed = ((bgr[:, :, 2].astype(np.int32) << 16) | (bgr[:, :, 1].astype(np.int32) << 8)
              | bgr[:, :, 0])
    keys = (palette[:, 0].astype(np.int32) << 16) | (palette[:, 1].astype(np.int32) << 8) \
        | palette[:, 2]
    present = np.unique(packed)
    lut: dict[int, int] = {}
    for index, key in enumerate(keys.tolist()):
        lut.setdefault(key, index)
    for key in present.tolist():
        same = np.flatnonzero(keys == key)
        if len(same) > 1:
            raise StiacciatoError(f"palette entries {int(same[0])} and {int(same[1])} have the same "
                                  f"colour #{key:06x}: their pixels cannot be told apart (give "
                                  "each label its own colour, or save the map as 8-bit grey)",
                                  file=path)
        if key not in lut:
            raise StiacciatoError(f"colour #{key:06x} is in no palette entry", file=path)
    order = np.searchsorted(present, packed)
    values = np.asarray([lut[k] for k in present.tolist()], dtype=np.uint8)
    return values[order]
