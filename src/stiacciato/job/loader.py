"""A job folder -> `Job`: reads job.toml, the painting and the segmentation, cross-checks them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import StiacciatoError
from ..files import dangling_link, read_image
from . import config as config_mod
from . import labelmap, labelme
from .model import Job, JobConfig, RegionSpec
from .names import did_you_mean, listed


NO_REGIONS = ("has no regions yet: draw them in LabelMe (polygons, rectangles or circles, "
              "each labelled)")


# a bare "file not found" left the reader guessing which file it was meant to be
IMAGE_MISSING = "image not found: the painting that job.toml's `image` key names"


def resolve_root(job_dir: str | Path) -> Path:
    """The job folder named by a folder or its job.toml, absolute."""
    root = Path(job_dir)
    if root.is_file() and root.name == "job.toml":
        root = root.parent
    if not root.is_dir():
        raise StiacciatoError(dangling_link(root) or "job folder not found", file=root)
    return root.resolve()


def load(job_dir: str | Path) -> Job:
    root = resolve_root(job_dir)
    cfg = config_mod.read(root / "job.toml")
    image = read_image(cfg.image, missing=IMAGE_MISSING)
    if image.dtype not in (np.uint8, np.uint16):
        raise StiacciatoError(f"image must be 8 or 16 bit, not {image.dtype}", file=cfg.image)
    height, width = image.shape[:2]
    files = [cfg.path, cfg.image]
    lines = list(cfg.lines)
    annotations: dict = {}
    warnings: list[str] = []

    if cfg.labelme is not None:
        ann = labelme.read(cfg.labelme)
        files.append(cfg.labelme)
        if ann.image_size is not None and ann.image_size != (width, height):
            raise StiacciatoError(f"imageWidth x imageHeight is {ann.image_size[0]}x{ann.image_size[1]}"
                                  f" but the image is {width}x{height}", file=cfg.labelme)
        shapes = ann.shapes
        if any(s.flags.get("livewire") for s in shapes):
            from . import livewire  # issue 7: seeds -> contours snapped to the painting's edges

            warnings += livewire.far_seeds(shapes, (width, height), cfg.labelme)
            shapes, annotations["livewire"] = livewire.snap_shapes(image, shapes, file=cfg.labelme)
        warnings += labelme.outside_warnings(shapes, (width, height), cfg.labelme)
        labels, names = labelme.rasterise(shapes, (width, height))
        if ann.lines and cfg.vanishing_point is not None:   # as lines and a point in job.toml
            raise StiacciatoError(f"holds {len(ann.lines)} 'vanishing' line(s) and job.toml gives "
                                  "vanishing_point: give one (which would win?)",
                                  file=cfg.labelme)
        lines.extend(ann.lines)
        annotations["shapes"] = shapes
        for spec in cfg.regions.values():
            if spec.index is not None or spec.color is not None:
                raise StiacciatoError("'label'/'color' name label-map values; this job uses LabelMe "
                                      "polygons", file=cfg.path, region=spec.label)
        missing = sorted(set(cfg.regions) - set(names))
        if missing and not names:
            raise StiacciatoError(NO_REGIONS, file=cfg.labelme)
        if missing:
            raise _no_shape(cfg, missing[0], names)
    else:
        assert cfg.labels is not None
        labels, names = labelmap.read(cfg.labels, cfg.regions, (width, height))
        files.append(cfg.labels)

    regions = tuple(cfg.regions.get(n) or RegionSpec(label=n, declared=False) for n in names)
    return Job(root=root, config=cfg, image=image, labels=labels, names=names, regions=regions,
               lines=tuple(lines), files=tuple(files), annotations=annotations,
               warnings=tuple(warnings))


def _no_shape(cfg: JobConfig, label: str, names: tuple[str, ...]) -> StiacciatoError:
    """A table with no shape: most often the LabelMe label is spelt differently (a trailing
    space LabelMe does not show, a typo), so list the labels still without a table."""
    assert cfg.labelme is not None
    spare = [n for n in names if n not in cfg.regions]
    where = cfg.labelme.name
    if spare:
        hint = f"; its labels without a table: {listed(spare)}{did_you_mean(label, spare)}"
    else:
        hint = f"; every label in {where} has a table"
    return StiacciatoError(f"has a table in job.toml but no shape in {where}{hint}",
                           file=cfg.path, region=label)
