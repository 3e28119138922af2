"""Many jobs on a process pool: one job's failure never stops or corrupts another's.

Each job builds in its own worker process through `pipeline.build`, which stages its outputs
and publishes them only on success, so a failing or killed worker leaves that job's earlier
outputs as they were and touches no other job.
"""

from __future__ import annotations

import multiprocessing
import contextlib
import os
import queue as queue_mod
import signal
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing.managers import SyncManager
from pathlib import Path
from typing import Any

from .errors import StiacciatoError
from .signals import ignored

Event = Callable[[str, str, str], None]   # (job, stage or state, message)


@dataclass(frozen=True)
class JobOutcome:
    job: str
    status: str                    # built | up to date | failed | not run
    ran: tuple[str, ...] = ()
    skipped: tuple[str, ...] = ()
    seconds: float = 0.0
    error: str | None = None
    warnings: tuple[str, ...] = ()   # the build's report's, as `build` prints them


@dataclass(frozen=True)
class BatchResult:
    outcomes: tuple[JobOutcome, ...]
    workers: int
    seconds: float
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> tuple[JobOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status in ("failed", "not run", "interrupted"))

    def as_json(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for o in self.outcomes:
            counts[o.status] = counts.get(o.status, 0) + 1
        return {"workers": self.workers, "seconds": round(self.seconds, 3), "counts": counts,
                "options": self.options, "jobs": [asdict(o) for o in self.outcomes]}


def find_jobs(paths: Iterable[str | Path]) -> list[Path]:
    """Job folders named directly, or found below the folders named (out/ and hidden skipped)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise StiacciatoError("no such job or folder", file=p)
        if p.is_file() and p.name == "job.toml":
            p = p.parent
        if (p / "job.toml").is_file():
            found.append(p.resolve())
            continue
        hits = []
        for dirpath, dirnames, filenames in os.walk(p):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "out")
            if "job.toml" in filenames:
                hits.append(Path(dirpath).resolve())
                dirnames[:] = []
        if not hits:
            raise StiacciatoError("holds no job folder (no job.toml below it)", file=p)
        found.extend(hits)
    unique = list(dict.fromkeys(found))
    return unique


def _worker_init(batch_pid: int) -> None:
    """Each worker is one of N processes on N cores: OpenCV's own thread pool would oversubscribe.
    A SIGTERM to the batch's process group lets each worker clean its staging folder, and a
    worker whose batch is gone (killed, whatever the signal) leaves within a second instead of
    waiting for work forever, and with it the pool's fork server and resource tracker (the
    watcher sends the worker SIGTERM, so a build it interrupts still cleans up)."""
    import cv2

    from .signals import exit_on_sigterm

    cv2.setNumThreads(1)
    exit_on_sigterm()
    # Ctrl-C reaches the whole process group: the batch alone takes it and stops its workers
    # with SIGTERM; a worker acting on it as well would be cut short by that SIGTERM in the
    # middle of its own cleanup, leaving its staging folder behind
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            try:
                os.kill(batch_pid, 0)
            except OSError:           # gone: stop as SIGTERM (a pid reused by then goes unseen)
                os.kill(os.getpid(), signal.SIGTERM)    # does, once back from C, cleaning up
                return

    threading.Thread(target=watch, daemon=True).start()


def _schedule(pool: ProcessPoolExecutor, jobs: list[str], workers: int, keep_going: bool,
              notify: Event, outcomes: dict[str, JobOutcome], build_args: tuple) -> list[str]:
    """Keep `workers` builds running, record each outcome as it ends; after a failure start no
    new one unless `keep_going`. Returns the jobs never started."""
    pending: dict[Future, str] = {}
    todo = list(jobs)
    failed = False
    while todo or pending:
        while todo and len(pending) < workers and not (failed and not keep_going):
            job = todo.pop(0)
            notify(job, "queued", "")
            pending[pool.submit(_build_one, job, *build_args)] = job
        if not pending:
            break
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for fut in done:
            job = pending.pop(fut)
            try:
                outcome = fut.result()
            except Exception as err:   # the worker died (killed, out of memory)
                outcome = JobOutcome(job, "failed", error=f"worker died: {err}")
            outcomes[job] = outcome
            failed = failed or outcome.status == "failed"
            notify(job, outcome.status, outcome.error or "")
    return todo


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """SIGTERM each worker (signals.py: it cleans its staging folder and leaves), drop the queue.
    The pool has no public list of its processes; `_processes` is CPython's, absent is fine."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive() and proc.pid is not None:
            try:
                os.kill(proc.pid, signal.SIGTERM)
            except OSError:
                pass
    pool.shutdown(wait=True, cancel_futures=True)


def _build_one(job: str, until: str | None, profile: str | None, force: bool,
               events: Any) -> JobOutcome:
    from . import pipeline

    t0 = time.perf_counter()

    def progress(message: str, fraction: float | None = None) -> None:
        if events is not None:
            events.put((job, message, "" if fraction is None else f"{100 * fraction:.0f}%"))

    try:
        result = pipeline.build(job, until=until, profile=profile, force=force, progress=progress)
    except StiacciatoError as err:
        return JobOutcome(job, "failed", seconds=time.perf_counter() - t0, error=str(err))
    except Exception as err:  # a bug, not the user's mistake: say what it was, keep the batch going
        return JobOutcome(job, "failed", seconds=time.perf_counter() - t0,
                          error=f"internal error: {type(err).__name__}: {err}")
    except SystemExit as stop:  # SIGTERM (signals.py): the build has cleaned up, now go; the
        # pool's worker loop would catch the exit and wait for work from a batch that is gone
        os._exit(stop.code if isinstance(stop.code, int) else 1)
    status = "built" if result.ran else "up to date"
    return JobOutcome(job, status, result.ran, result.skipped, time.perf_counter() - t0,
                      warnings=tuple(pipeline.report_warnings(result.report)))


def run(paths: Iterable[str | Path], *, workers: int | None = None, until: str | None = None,
        profile: str | None = None, keep_going: bool = False, force: bool = False,
        on_event: Event | None = None) -> BatchResult:
    """Build every job found; without `keep_going`, start no new job after a failure."""
    # options every job would refuse alike are refused once, before any job is listed failed
    from . import pipeline, profiles

    if until is not None:
        pipeline.last_stage(until)
    if profile is not None:   # a name, or a path from the working folder, as for `build`
        path = profiles.load(profile).source
        if (profile.endswith(".toml") or "/" in profile) and path is not None:
            profile = str(Path(path).resolve())     # the workers' folder need not be this one
    jobs = [str(j) for j in find_jobs(paths)]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    options = {"until": until, "profile": profile, "keep_going": keep_going, "force": force}
    t0 = time.perf_counter()
    notify = on_event or (lambda job, stage, message: None)
    ctx = multiprocessing.get_context("forkserver")
    manager = SyncManager(ctx=ctx)
    manager.start(_ignore_sigint)       # the progress queue outlives a Ctrl-C to the group
    events = manager.Queue()
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            try:
                job, stage, msg = events.get(timeout=0.1)
            except queue_mod.Empty:
                continue
            except (EOFError, OSError):
                return
            notify(job, stage, msg)

    listener = threading.Thread(target=pump, daemon=True)
    listener.start()
    outcomes: dict[str, JobOutcome] = {}
    stopping = contextlib.ExitStack()   # once a signal stops the batch, until it has stopped
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 initializer=_worker_init,
                                 initargs=(os.getpid(),)) as pool:
            try:
                todo = _schedule(pool, jobs, workers, keep_going, notify, outcomes,
                                 (until, profile, force, events))
            except (KeyboardInterrupt, SystemExit) as sig:   # Ctrl-C, SIGTERM: the builds
                # stop too, rather than the pool's shutdown waiting; a second signal would cut
                # that short and the caller would never get the record of what ended
                stopping.enter_context(ignored())
                _stop_workers(pool)
                code = 130 if isinstance(sig, KeyboardInterrupt) else \
                    (sig.code if isinstance(sig.code, int) else 1)
                for job in jobs:
                    outcomes.setdefault(job, JobOutcome(job, "interrupted",
                                                        error="stopped by a signal"))
                raise Interrupted(_result(jobs, outcomes, workers, t0, options), code) from None
            except BaseException:
                _stop_workers(pool)
                raise
            for job in todo:
                outcomes[job] = JobOutcome(job, "not run", error="not started after an earlier "
                                           "failure (use --keep-going)")
    finally:
        with stopping:
            stop.set()
            listener.join(timeout=1)
            manager.shutdown()
    return _result(jobs, outcomes, workers, t0, options)


def _result(jobs: list[str], outcomes: dict[str, JobOutcome], workers: int, t0: float,
            options: dict[str, Any]) -> BatchResult:
    return BatchResult(tuple(outcomes[j] for j in jobs), workers, time.perf_counter() - t0,
                       options)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Interrupted(Exception):
    """The batch was stopped by Ctrl-C or SIGTERM: `result` has the jobs that ended, the others
    `interrupted`; `code` is the exit status the signal asks for (130, 143)."""

    def __init__(self, result: BatchResult, code: int) -> None:
        super().__init__(f"interrupted (exit {code})")
        self.result = result
        self.code = code
