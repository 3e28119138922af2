"""The stages in order: heightmap -> relief -> solid -> gcode, built incrementally.

A stage is a module with three functions:

- `run(ctx, previous) -> (result, report section)`: does the work, writing its files into
  `ctx.stage_dir`;
- `load(ctx) -> result`: the result a previous build published in `ctx.out_dir`;
- `fingerprint(ctx) -> dict`: what it reads besides the previous stage's result (job tables,
  profile values, options, files).

A stage with settings of its own (relief, solid, gcode) also has `settings(ctx)`: its job.toml
table under the command line's overrides, checked, as a frozen dataclass, parsed by its
package's `settings.parse(table, options, file)`, which every build (for the tables of stages
it does not run) and tests call as well.

A stage whose fingerprint (its inputs, its predecessor's fingerprint, the package's version and
its code) matches the last published build, and whose files are all there, is skipped. Outputs are
staged in a hidden folder inside the output folder and published (renamed into place,
report.json last) only when every requested stage succeeded, so a failed or killed build leaves
the earlier outputs as they were.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from . import __version__
from . import profiles as profiles_mod
from .errors import StiacciatoError
from .files import dangling_link, read_report, write_json
from .fingerprint import code_digest, digest
from .job import config as config_mod
from .job.loader import resolve_root
from .job.model import Job, JobConfig

Progress = Callable[[str, float | None], None]  # (message, fraction done or None)
DEFAULT_UNTIL = "solid"


def _quiet(message: str, fraction: float | None = None) -> None:
    return None


@dataclass
class StageContext:
    """What every stage may read: the job, the output folders, the profile and options.

    The painting and segmentation are loaded only when a stage asks for `job`, so a build
    whose early stages are up to date never decodes the painting.
    """

    root: Path
    config: JobConfig
    out_dir: Path                 # where outputs end up
    stage_dir: Path               # where this build writes them first
    profile_name: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    progress: Progress = _quiet
    _profile: profiles_mod.Profile | None = None
    _job: Job | None = None

    @property
    def job(self) -> Job:
        if self._job is None:
            from .job import load

            self._job = load(self.root)
        return self._job

    @property
    def profile(self) -> profiles_mod.Profile:
        """The machine profile: --profile, else the job's `profile`, else the default."""
        if self._profile is None:
            given = self.profile_name is not None     # `--profile ""` (an unset $P) is refused
            name = self.profile_name if given else \
                self.config.profile or profiles_mod.DEFAULT_PROFILE
            try:   # the job's own path is the job folder's; an option's, the working folder's
                self._profile = profiles_mod.load(name, base=None if given else self.root)
            except StiacciatoError as err:
                if err.file is not None or given or not self.config.profile:
                    raise
                # the job's own `profile = ...` names none: say where it was written
                raise StiacciatoError(err.message, file=self.config.path) from None
        return self._profile


def _stages() -> list[tuple[str, ModuleType]]:
    from .fab import stage as gcode_stage
    from .mesh import stage as solid_stage
    from .relief import stage as relief_stage
    from .scene import stage as heightmap_stage

    return [
        ("heightmap", heightmap_stage),
        ("relief", relief_stage),
        ("solid", solid_stage),
        ("gcode", gcode_stage),
    ]


def stage_names() -> list[str]:
    return [name for name, _ in _stages()]


def last_stage(until: str | None) -> str:
    """The stage a build stops after: `until`, or the default; an unknown name is refused."""
    names = stage_names()
    until = until or (DEFAULT_UNTIL if DEFAULT_UNTIL in names else names[-1])
    if until not in names:
        from .job.names import did_you_mean

        raise StiacciatoError(f"unknown stage '{until}'{did_you_mean(until, names)} (stages: "
                              f"{', '.join(names)})")
    return until


@dataclass(frozen=True)
class BuildResult:
    out_dir: Path
    report: dict[str, Any]
    ran: tuple[str, ...]          # stages built this time
    skipped: tuple[str, ...]      # stages up to date
    results: dict[str, Any]       # stage name -> result object (for stages built or loaded)

    @property
    def gcode_files(self) -> tuple[Path, ...]:
        """The G-code files the build published, in the order they run (one per tool, or one):
        what `build --send` streams, the first at once, each later one after its tool change.
        Empty for an export-only machine, or a build that stopped before the gcode stage."""
        return tuple(self.out_dir / f for f in self.report["outputs"].get("gcode", [])
                     if f.endswith((".gcode", ".nc")))


def report_warnings(report: dict[str, Any], gcode: bool = True) -> list[str]:
    """A build's warnings in the order they are printed: the perspective's (a V the detector
    disagrees with), the scene's and relief's (a slot down to the base, a region flattened to
    the background), then, with `gcode`, the G-code stage's. Every command that builds names
    them: a job with a slot in it is milled with the slot."""
    found = report.get("perspective", {}).get("warnings", []) + report.get("warnings", [])
    return found + (report.get("gcode", {}).get("warnings", []) if gcode else [])


def _out_folder(out: str | Path | None, root: Path) -> Path:
    """--out made absolute, or the job's out/. Either is checked for a link that leads nowhere,
    --out before it is resolved: resolving followed `--out LINK` to its missing target (which
    the build then made) and, for a loop, was a RuntimeError traceback ('Symlink loop from')."""
    given = root / "out" if out is None else Path(out)
    if (why := dangling_link(given)) is not None:
        raise StiacciatoError(f"the output folder {why}", file=given)
    if out is None:
        return given
    try:
        return given.resolve()
    except (RuntimeError, OSError):           # a loop further up (Python 3.11: RuntimeError)
        raise StiacciatoError("the output folder's path runs through a symbolic link that loops "
                              "back on itself", file=given) from None


def build(
    job_dir: str | Path,
    *,
    out: str | Path | None = None,
    until: str | None = None,
    profile: str | None = None,
    options: dict[str, Any] | None = None,
    progress: Progress | None = None,
    force: bool = False,
) -> BuildResult:
    """Build a job up to and including stage `until` (default: the solid)."""
    until = last_stage(until)
    stages = _stages()
    names = [n for n, _ in stages]
    t0 = time.perf_counter()
    root = resolve_root(job_dir)
    cfg = config_mod.read(root / "job.toml")
    _check_tables(cfg, dict(options or {}))
    out_dir = _out_folder(out, root)
    if out_dir.exists() and not out_dir.is_dir():
        raise StiacciatoError("the output folder is a file", file=out_dir)
    created = not out_dir.exists()
    lock = None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        lock = _lock(out_dir)
        stage_dir = Path(tempfile.mkdtemp(prefix=f".build-{os.getpid()}-", dir=out_dir))
    except OSError as err:
        _unlock(lock)
        if created:
            _remove_if_empty(out_dir)
        raise StiacciatoError(f"cannot write the output folder: {err.strerror}",
                              file=out_dir) from None
    try:   # from here on the staging folder goes, whatever happens (Ctrl-C, SIGTERM too)
        _clean_stale_staging(out_dir)
        published = read_report(out_dir)       # what out/ holds now, --force or not
        old = {} if force else published
        ctx = StageContext(root=root, config=cfg, out_dir=out_dir, stage_dir=stage_dir,
                           profile_name=profile, options=dict(options or {}),
                           progress=progress or _quiet)
        wanted = stages[: names.index(until) + 1]
        report: dict[str, Any] = {"stiacciato": __version__, "job": str(root), "title": cfg.title,
                                  "artist": cfg.artist}
        fingerprints: dict[str, str] = {}
        outputs: dict[str, list[str]] = {}
        keys: dict[str, list[str]] = {}
        timings: dict[str, float] = {}
        ran: list[str] = []
        skipped: list[str] = []
        results: dict[str, Any] = {}
        previous_fp = digest({"version": __version__, "code": code_digest()})
        previous: tuple[str, ModuleType] | None = None
        for name, module in wanted:
            fp = digest({"stage": name, "after": previous_fp, "inputs": module.fingerprint(ctx)})
            fingerprints[name] = fp
            previous_fp = fp
            if not ran and _up_to_date(old, name, fp, out_dir):
                skipped.append(name)
                outputs[name] = old["outputs"][name]
                keys[name] = old.get("stage_keys", {}).get(name, [])
                report.update({k: old[k] for k in keys[name] if k in old})
                timings[name] = old.get("timings_s", {}).get(name, 0.0)
                previous = (name, module)
                continue
            ts = time.perf_counter()
            ctx.progress(name, None)
            if previous is None:
                prev_result: Any = None
            elif previous[0] in results:
                prev_result = results[previous[0]]
            else:
                prev_result = results[previous[0]] = previous[1].load(ctx)
            before = _files(stage_dir)
            try:
                result, section = module.run(ctx, prev_result)
            except StiacciatoError as err:
                raise _published_names(err, stage_dir, out_dir) from None
            results[name] = result
            outputs[name] = sorted(_files(stage_dir) - before)
            keys[name] = sorted(section)
            report.update(section)
            timings[name] = round(time.perf_counter() - ts, 4)
            ran.append(name)
            previous = (name, module)
        # stages after `until` stay published only while everything before them was skipped
        for name, _ in stages[len(wanted):]:
            if not ran and name in old.get("fingerprints", {}):
                fingerprints[name] = old["fingerprints"][name]
                outputs[name] = old["outputs"][name]
                keys[name] = old.get("stage_keys", {}).get(name, [])
                report.update({k: old[k] for k in keys[name] if k in old})
        stale = ({f for fs in published.get("outputs", {}).values() for f in fs}
                 - {f for fs in outputs.values() for f in fs})
        report["stages"] = [n for n, _ in wanted]
        report["ran"] = ran
        report["skipped"] = skipped
        report["fingerprints"] = fingerprints
        report["outputs"] = outputs
        report["stage_keys"] = keys
        report["timings_s"] = {**timings, "total": round(time.perf_counter() - t0, 4)}
        write_json(stage_dir / "report.json", report)
        _refuse_overwriting_inputs(ctx, stage_dir, out_dir, stale)
        _publish(stage_dir, out_dir, stale)
        created = False
    finally:
        shutil.rmtree(stage_dir, ignore_errors=True)
        _unlock(lock)
        if created:   # a failed first build leaves no empty out/ behind
            _remove_if_empty(out_dir)
    return BuildResult(out_dir=out_dir, report=report, ran=tuple(ran), skipped=tuple(skipped),
                       results=results)


def _check_tables(cfg: JobConfig, options: dict[str, Any]) -> None:
    """Every build checks the later stages' tables, `--until heightmap` too: the spec makes
    unknown keys errors, not silently ignored (tool names wait for the gcode stage's profile)."""
    from .fab import settings as gcode_settings
    from .mesh import settings as solid_settings
    from .relief import settings as relief_settings

    relief_settings.parse(cfg.tables.get("relief"), options, file=cfg.path)
    solid_settings.parse(cfg.tables.get("solid"), options, file=cfg.path)
    gcode_settings.parse(cfg.tables.get("gcode"), options.get("gcode"), file=cfg.path)


def profile_for(job_dir: str | Path, profile: str | None = None) -> profiles_mod.Profile:
    """The machine profile a build of the job uses: `profile`, else the job's, else the default
    (for refusing `build --send` to the wrong machine before anything is built)."""
    root = resolve_root(job_dir)
    return StageContext(root=root, config=config_mod.read(root / "job.toml"), out_dir=root,
                        stage_dir=root, profile_name=profile).profile


@dataclass(frozen=True)
class Checked:
    """What `check` found: the job, the V it uses (and how), the heightmap's planes."""

    job: Job
    vp_section: dict[str, Any]   # the scene report's perspective part (source, warnings)
    heightmap: Any               # scene.model.Heightmap

    @property
    def vp(self) -> tuple[float, float]:
        return self.heightmap.vanishing_point

    @property
    def warnings(self) -> tuple[str, ...]:
        """The perspective's and the heightmap's, in that order."""
        return tuple(self.vp_section.get("warnings", [])) + tuple(self.heightmap.report["warnings"])


def check(job_dir: str | Path, profile: str | None = None) -> Checked:
    """Everything a build would refuse in the job's own values, writing nothing: the heightmap
    (V, planes, trees), then [relief], [solid], [gcode] and the profile as their stages read
    them, and the relief's size against the machine (`profile`, else the job's)."""
    from .fab import stage as gcode_stage
    from .job import load
    from .mesh import stage as solid_stage
    from .relief import scale
    from .relief import stage as relief_stage
    from .scene import stage as scene_stage

    job = load(job_dir)
    hm, section, _ = scene_stage.compute(job)
    ctx = StageContext(root=job.root, config=job.config, out_dir=job.root / "out",
                       stage_dir=job.root / "out", profile_name=profile)   # read only
    relief = relief_stage.settings(ctx)
    scale.fit(job.labels.shape, relief, ctx.profile, file=job.config.path)
    solid_stage.settings(ctx)
    gcode_stage.settings(ctx)
    return Checked(job, section, hm)


def _published_names(err: StiacciatoError, stage_dir: Path, out_dir: Path) -> StiacciatoError:
    """An error about a file being written names it where it would have been published, not in
    the hidden staging folder that is gone by the time the user reads it."""
    hidden = str(stage_dir)
    if err.file is not None and err.file.startswith(hidden):
        err.file = str(out_dir) + err.file[len(hidden):]
    err.message = err.message.replace(hidden, str(out_dir))
    return err


def _lock(out_dir: Path) -> int:
    """An exclusive lock on the output folder itself (flock on its descriptor; no lock file to
    go stale): two builds of one job at once would publish a mix of each other's files."""
    import fcntl
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise StiacciatoError("another build is writing this output folder right now: wait for "
                              "it, or give another --out", file=out_dir) from None
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)          # closing the descriptor releases the lock


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


def _refuse_overwriting_inputs(ctx: StageContext, stage_dir: Path, out_dir: Path,
                               stale: set[str]) -> None:
    """An output folder holding the job's own files (`--out JOB`) must not replace or delete
    them: an input named like an output (a label map called labels.png) would be lost."""
    cfg = ctx.config
    inputs = {p.resolve() for p in (cfg.path, cfg.image, cfg.labelme, cfg.labels) if p is not None}
    touched = _files(stage_dir) | stale
    for rel in sorted(touched):
        if (out_dir / rel).resolve() in inputs:
            raise StiacciatoError(f"the build would overwrite the job's input {rel} in the output "
                                  f"folder: give another --out", file=out_dir / rel)


def _up_to_date(old: dict[str, Any], name: str, fp: str, out_dir: Path) -> bool:
    if old.get("fingerprints", {}).get(name) != fp:
        return False
    files = old.get("outputs", {}).get(name)
    return files is not None and all((out_dir / f).is_file() for f in files)


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def _publish(stage_dir: Path, out_dir: Path, stale: set[str]) -> None:
    """Rename every staged file into the output folder, report.json last; drop stale files.

    The old report goes first: were the publishing to fail halfway (a disk error), it would
    vouch for files already replaced, and a later build with the old inputs would skip stages
    whose outputs are the new ones. With no report, the next build redoes every stage."""
    staged = sorted(_files(stage_dir) - {"report.json"})
    try:
        (out_dir / "report.json").unlink(missing_ok=True)
        for rel in staged:
            dest = out_dir / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(stage_dir / rel, dest)
        os.replace(stage_dir / "report.json", out_dir / "report.json")
    except OSError as err:      # no report is left: the next build redoes every stage
        raise StiacciatoError(f"cannot publish the build: {err.strerror or err}",
                              file=Path(err.filename) if err.filename else out_dir) from None
    for rel in stale - set(staged):
        (out_dir / rel).unlink(missing_ok=True)


def _clean_stale_staging(out_dir: Path) -> None:
    """Remove staging folders that killed builds left behind (their process is gone)."""
    for p in out_dir.glob(".build-*"):
        try:
            pid = int(p.name.split("-")[1])
        except (IndexError, ValueError):
            pid = -1
        if pid > 0 and _alive(pid):
            continue
        shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:   # a killed worker whose parent died too may linger as a zombie: not alive
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True
