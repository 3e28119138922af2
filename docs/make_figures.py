"""Rebuild the README's pictures from the example jobs (run from the repository root):

    .venv/bin/python docs/make_figures.py

Pictures are reduced to at most 1200 px wide: documentation figures, not copies of the
paintings (which stay in ../shared/paintings/).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2

from stiacciato import pipeline

DOCS = Path(__file__).resolve().parent
JOBS = DOCS.parent / "jobs"


def save(src: Path, name: str, width: int = 1200) -> None:
    img = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
    if img.dtype != "uint8":
        img = (img / 257).astype("uint8")
    if img.shape[1] > width:
        img = cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1])),
                         interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(DOCS / name), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"docs/{name}")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for job in ("piazza", "masolino"):
            out = Path(tmp) / job
            pipeline.build(JOBS / job, out=out)
            save(out / "overview.png", f"overview-{job}.jpg")
            save(out / "heightmap.png", f"heightmap-{job}.jpg")
            save(out / "preview.png", f"relief-{job}.jpg")
        out = Path(tmp) / "piazza-cnc"
        pipeline.build(JOBS / "piazza", out=out, until="gcode", profile="grbl-router")
        save(out / "cnc-sim.png", "cnc-sim-piazza.jpg")


if __name__ == "__main__":
    main()
