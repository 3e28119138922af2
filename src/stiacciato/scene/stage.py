"""The heightmap stage: job -> Heightmap, writing heightmap.png/.npy, labels.png, overview.png."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import StiacciatoError
from ..files import read_image, read_report, write_image, write_npy, write_png16
from ..job.model import Job, Point
from . import autovp, heightmap, overview, vanishing
from ..fingerprint import file_digest
from .model import Heightmap, Plane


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
        # the lines are job.toml's and then regions.json's "vanishing" shapes: name the file
        # they came from, job.toml if both hold some
        source = cfg.path if cfg.lines or cfg.labelme is None else cfg.labelme
        given = vanishing.vanishing_point(job.lines, file=source)
        section["source"] = f"{len(job.lines)} lines"
        section["line_residuals_px"] = [round(float(r), 3)
                                        for r in vanishing.residuals(job.lines, given)]
    detected, extra, picture = autovp.for_job(job.image, job.lines, given, cfg.auto_vanishing,
                                              file=cfg.image)
    section.update(extra)
    if detected is not None:  # for_job returns a V only where it is the one to use
        given = detected
    if given is None:
        raise StiacciatoError("no vanishing point: give [perspective] lines (two or more), "
                              "vanishing_point = [x, y], or auto = true", file=cfg.path)
    return given, section, picture


def compute(job: Job) -> tuple[Heightmap, dict[str, Any], np.ndarray | None]:
    vp, vp_section, vp_picture = resolve_vanishing_point(job)
    hm = heightmap.build(job, vp)   # its refusals name job.toml themselves
    return hm, vp_section, vp_picture


def fingerprint(ctx: Any) -> dict[str, Any]:
    """The painting, the segmentation and every job.toml key but the later stages' tables."""
    cfg = ctx.config
    seg = cfg.labelme or cfg.labels
    return {"image": file_digest(cfg.image), "segmentation": file_digest(seg) if seg else None,
            "title": cfg.title, "artist": cfg.artist, "lines": cfg.lines,
            "vanishing_point": cfg.vanishing_point, "auto": cfg.auto_vanishing,
            "regions": cfg.regions}


def run(ctx: Any, previous: None = None) -> tuple[Heightmap, dict[str, Any]]:
    job = ctx.job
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
    if job.annotations.get("livewire") and job.config.labelme is not None:
        from ..job import livewire  # issue 7: the snapped polygons, openable in LabelMe

        livewire.write_snapped(out, job.config.labelme, job.config.image,
                               job.annotations["livewire"], final_dir=ctx.out_dir)
    if vp_picture is not None:
        write_image(out / "vp.png", vp_picture)
    report = dict(hm.report)
    report["perspective"] = vp_section
    report["names"] = list(hm.names)
    return hm, report



def load(ctx: Any) -> Heightmap:
    """The heightmap a previous build published: arrays from files, planes from the report."""
    out = ctx.out_dir
    rep = read_report(out)
    try:
        g = np.load(out / "heightmap.npy")
        labels = read_image(out / "labels.png").astype(np.int32)
        names = rep["names"]
        planes = tuple(
            Plane(label=n, index=i + 1, type=r["type"], classified=r["classified"],
                  master=r["master"], contact=_tuple(r["contact"]), reference=_tuple(r["reference"]),
                  g_ref=r["g_ref"], depth=r["depth"], pixels=r["pixels"], main=r.get("main", False))
            for i, n in enumerate(names) for r in [rep["regions"][n]])
        vp = tuple(rep["vanishing_point"])
    except (OSError, KeyError, ValueError) as err:
        raise StiacciatoError(f"the published heightmap is incomplete ({err}): build with --force",
                              file=out) from None
    report = {k: rep[k] for k in ("vanishing_point", "regions", "background_pixels", "image_size",
                                  "warnings") if k in rep}
    return Heightmap(g=g, labels=labels, planes=planes, vanishing_point=vp, report=report)


def _tuple(v):
    return None if v is None else (float(v[0]), float(v[1]))
