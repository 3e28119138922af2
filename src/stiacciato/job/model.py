"""A job folder as plain data: the configuration, the painting, the label map, the lines."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

PLANE_TYPES = ("auto", "frontal", "vertical", "horizontal", "vertical-left", "vertical-right",
               "horizontal-lower", "horizontal-upper")

Point = tuple[float, float]
Segment = tuple[Point, Point]


@dataclass(frozen=True)
class RegionSpec:
    """One `[regions.LABEL]` table of job.toml (spec: region tables)."""

    label: str
    main: bool = False
    type: str = "auto"
    on: str | None = None
    contact: Point | None = None
    height: float | None = None
    height_at: Point | None = None
    index: int | None = None                    # `label = N` in an indexed label map
    color: tuple[int, int, int] | None = None   # `color = "#rrggbb"` in an RGB label map
    declared: bool = True                       # False: the label has no table (all defaults)


@dataclass(frozen=True)
class JobConfig:
    path: Path                                  # the job.toml
    image: Path
    title: str | None = None
    artist: str | None = None
    profile: str | None = None
    labelme: Path | None = None
    labels: Path | None = None
    lines: tuple[Segment, ...] = ()
    vanishing_point: Point | None = None
    auto_vanishing: bool = False
    regions: dict[str, RegionSpec] = field(default_factory=dict)
    tables: dict[str, dict[str, Any]] = field(default_factory=dict)  # [relief], [solid], ...: raw,
    # validated strictly by the stage that owns them


@dataclass(frozen=True)
class Job:
    """What a build starts from. `labels[i, j]` is 1..k (`names[k-1]`), 0 where unlabelled."""

    root: Path
    config: JobConfig
    image: np.ndarray                           # as read: grey or BGR, 8 or 16 bit
    labels: np.ndarray                          # int32 (rows, columns)
    names: tuple[str, ...]
    regions: tuple[RegionSpec, ...]             # one per name, in label order
    lines: tuple[Segment, ...]                  # TOML lines, then LabelMe "vanishing" lines
    files: tuple[Path, ...]                     # every file the job read (for fingerprints)
    annotations: dict[str, Any] = field(default_factory=dict, compare=False)  # e.g. livewire
    warnings: tuple[str, ...] = field(default=(), compare=False)   # the loader's, for the report
