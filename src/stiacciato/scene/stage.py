"""The heightmap stage: job -> Heightmap, writing heightmap.png/.npy, labels.png, overview.png."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import StiacciatoError
from ..files import write_image, write_npy, write_png16
from ..job.model import Job, Point
from . import heightmap, overview, vanishing
from .model import Heightmap


def resolve_vanishing_point(job: Job) -> tuple[Point, dict[str, Any], np.ndarray | None]:
    """V from the annotated lines or point; from the detector where asked (or nothing given)."""
    cfg = job.config
    section: dict[str, Any] = {}
    picture = None
    given: Point | None = None
    if cfg.vanishing_point is not None:
        given = cfg.vanishing_point
        section["source"] = "given"
    elif job.lines:
        try:
            given = vanishing.vanishing_point(job.lines)
        except StiacciatoError as err:
            raise StiacciatoError(err.message, file=cfg.path) from None
        section["source"] = f"{len(job.lines)} lines"
        section["line_residuals_px"] = [round(float(r), 3)
                                        for r in vanishing.residuals(job.lines, given)]
    try:
        from . import autovp
    except ImportError:
        autovp = None  # type: ignore[assignment]
    if autovp is not None and hasattr(autovp, "for_job"):
        detected, extra, picture = autovp.for_job(job.image, job.lines, given, cfg.auto_vanishing)
        section.update(extra)
        if given is None and detected is not None:
            given = detected
    if given is None:
        raise StiacciatoError("no vanishing point: give [perspective] lines (two or more), "
                              "vanishing_point = [x, y], or auto = true", file=cfg.path)
    return given, section, picture


def compute(job: Job) -> tuple[Heightmap, dict[str, Any], np.ndarray | None]:
    vp, vp_section, vp_picture = resolve_vanishing_point(job)
    try:
        hm = heightmap.build(job, vp)
    except StiacciatoError as err:
        if err.file is None:
            err.file = str(job.config.path)
        raise
    return hm, vp_section, vp_picture


def run(ctx, job: Job) -> tuple[Heightmap, dict[str, Any]]:
    hm, vp_section, vp_picture = compute(job)
    out = ctx.stage_dir
    write_png16(out / "heightmap.png", hm.g)
    write_npy(out / "heightmap.npy", hm.g.astype(np.float32))
    write_image(out / "labels.png", hm.labels.astype(np.uint16))
    extra = []
    for entries in job.annotations.get("livewire", {}).values():
        for seeds, contour in entries:
            extra += [("contour", contour), ("seeds", seeds)]
    write_image(out / "overview.png", overview.draw(job.image, hm, extra))
    if vp_picture is not None:
        write_image(out / "vp.png", vp_picture)
    report = dict(hm.report)
    report["perspective"] = vp_section
    report["names"] = list(hm.names)
    return hm, report

