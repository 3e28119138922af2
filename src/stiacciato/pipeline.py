"""The stages in order: job -> heightmap -> relief -> solid -> gcode (-> send).

Each stage is a function `(ctx, previous result) -> (result, report section)` that writes its
files into `ctx.stage_dir`. Outputs are staged in a hidden folder inside the output folder and
published (renamed into place, report.json last) only when every requested stage succeeded, so a
failed or killed build leaves the earlier outputs as they were.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import __version__
from . import profiles as profiles_mod
from .errors import StiacciatoError
from .files import write_json
from .job.model import Job

Progress = Callable[[str, float | None], None]  # (message, fraction done or None)


@dataclass
class StageContext:
    """What every stage may read: the job, the output folders, the profile and options."""

    job: Job
    out_dir: Path                 # where outputs end up
    stage_dir: Path               # where this build writes them first
    profile_name: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    progress: Progress = lambda message, fraction=None: None
    _profile: profiles_mod.Profile | None = None

    @property
    def profile(self) -> profiles_mod.Profile:
        """The machine profile: --profile, else the job's `profile`, else the default."""
        if self._profile is None:
            name = self.profile_name or self.job.config.profile or profiles_mod.DEFAULT_PROFILE
            self._profile = profiles_mod.load(name, base=self.job.root)
        return self._profile


Stage = Callable[[StageContext, Any], tuple[Any, dict[str, Any]]]


def _stages() -> list[tuple[str, Stage]]:
    from .scene import stage as scene_stage

    return [
        ("heightmap", scene_stage.run),
    ]


def stage_names() -> list[str]:
    return [name for name, _ in _stages()]


@dataclass(frozen=True)
class BuildResult:
    out_dir: Path
    report: dict[str, Any]
    results: dict[str, Any]       # stage name -> that stage's result object


def build(
    job_dir: str | Path,
    *,
    out: str | Path | None = None,
    until: str | None = None,
    profile: str | None = None,
    options: dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> BuildResult:
    """Build a job up to and including stage `until` (default: the last stage)."""
    from .job import load as load_job

    stages = _stages()
    names = [n for n, _ in stages]
    until = until or names[-1]
    if until not in names:
        raise StiacciatoError(f"unknown stage '{until}' (stages: {', '.join(names)})")
    t0 = time.perf_counter()
    job = load_job(job_dir)
    timings: dict[str, float] = {"load": time.perf_counter() - t0}
    out_dir = Path(out) if out is not None else job.root / "out"
    out_dir.mkdir(parents=True, exist_ok=True)
    _clean_stale_staging(out_dir)
    stage_dir = Path(tempfile.mkdtemp(prefix=".build-", dir=out_dir))
    ctx = StageContext(job=job, out_dir=out_dir, stage_dir=stage_dir, profile_name=profile,
                       options=dict(options or {}),
                       progress=progress or (lambda message, fraction=None: None))
    report: dict[str, Any] = {
        "stiacciato": __version__,
        "job": str(job.root),
        "title": job.config.title,
        "artist": job.config.artist,
    }
    results: dict[str, Any] = {}
    try:
        previous: Any = job
        for name, run in stages:
            ts = time.perf_counter()
            ctx.progress(f"{name}", None)
            previous, section = run(ctx, previous)
            results[name] = previous
            report.update(section)
            timings[name] = time.perf_counter() - ts
            if name == until:
                break
        report["stages"] = [n for n in names[: names.index(until) + 1]]
        report["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
        report["timings_s"]["total"] = round(time.perf_counter() - t0, 4)
        write_json(stage_dir / "report.json", report)
        _publish(stage_dir, out_dir)
    finally:
        shutil.rmtree(stage_dir, ignore_errors=True)
    return BuildResult(out_dir=out_dir, report=report, results=results)


def _publish(stage_dir: Path, out_dir: Path) -> None:
    """Rename every staged file into the output folder; report.json goes last."""
    files = sorted(p for p in stage_dir.rglob("*") if p.is_file() and p.name != "report.json")
    files.append(stage_dir / "report.json")
    for src in files:
        dest = out_dir / src.relative_to(stage_dir)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)


def _clean_stale_staging(out_dir: Path) -> None:
    """Remove staging folders a killed build left behind (older than a day or not ours)."""
    for p in out_dir.glob(".build-*"):
        if p.is_dir() and time.time() - p.stat().st_mtime > 24 * 3600:
            shutil.rmtree(p, ignore_errors=True)


def read_report(out_dir: str | Path) -> dict[str, Any]:
    path = Path(out_dir) / "report.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
