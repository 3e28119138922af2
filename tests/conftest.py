"""Shared test helpers: write small job folders, find ../shared."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def shared_or_skip(*parts: str) -> Path:
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared folder lives beside the repository)")
    return path


def write_job(root: Path, toml: str, shapes: list[dict[str, Any]] | None = None,
              size: tuple[int, int] = (600, 400), image: np.ndarray | None = None,
              labelme_extra: dict[str, Any] | None = None) -> Path:
    """A job folder: painting.png (grey texture), regions.json from `shapes`, job.toml."""
    root.mkdir(parents=True, exist_ok=True)
    w, h = size
    if image is None:
        rng = np.random.default_rng(0)
        image = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(root / "painting.png"), image)
    if shapes is not None:
        doc = {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": "painting.png",
               "imageData": None, "imageWidth": w, "imageHeight": h}
        doc.update(labelme_extra or {})
        (root / "regions.json").write_text(json.dumps(doc))
    (root / "job.toml").write_text(toml)
    return root


def poly(label: str, pts, shape_type: str = "polygon", **extra) -> dict[str, Any]:
    return {"label": label, "points": [list(map(float, p)) for p in pts], "shape_type": shape_type,
            "flags": {}, "group_id": None, **extra}
