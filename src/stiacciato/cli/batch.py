"""`stiacciato batch JOB_OR_FOLDER...`: many jobs in parallel, a live table, a summary."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import click

from .. import batch
from ..errors import StiacciatoError
from ..files import write_json, written_into
from ..signals import ignored


ENDED = ("built", "up to date", "failed")    # a job's last event: its row and clock stop


@click.command("batch")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-j", "--jobs", "workers", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: the cores).")
@click.option("--until", type=str, default=None, help="Last stage to build.")
@click.option("--profile", type=str, default=None, help="Machine profile for every job.")
@click.option("--keep-going", is_flag=True, help="Go on building the others after a failure.")
@click.option("--force", is_flag=True, help="Rebuild every stage, up to date or not.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=Path("batch.json"),
              show_default=True, help="Where to record the outcome for scripts.")
@click.option("-q", "--quiet", is_flag=True, help="No live table; the summary only.")
def command(paths: tuple[Path, ...], workers: int | None, until: str | None, profile: str | None,
            keep_going: bool, force: bool, json_path: Path, quiet: bool) -> None:
    """Build every job found in PATHS on a process pool; rebuild only what changed."""
    blocked = next((a for a in json_path.parents if a.exists() and not a.is_dir()), None)
    if json_path.is_dir() or blocked is not None:   # say so before building, not after
        raise StiacciatoError("--json must name a file to write"
                              + (f" ({blocked} is a file)" if blocked is not None else
                                 ", not a folder"), file=json_path)
    if not json_path.parent.is_dir():    # a mistyped folder is not made up on the spot
        raise StiacciatoError(f"--json: the folder {json_path.parent} does not exist",
                              file=json_path)
    _check_writable(json_path)
    rows: dict[str, list[str]] = {}
    started: dict[str, float] = {}
    ended: dict[str, float] = {}

    def on_event(job: str, stage: str, message: str) -> None:
        if job in ended:
            return
        started.setdefault(job, time.monotonic())
        if stage in ENDED:
            ended[job] = time.monotonic()           # its clock stops with it
        rows[job] = [stage, message]
        if not quiet and not sys.stderr.isatty():
            click.echo(f"{Path(job).name}: {stage} {message}".rstrip(), err=True)

    def run(on: batch.Event) -> batch.BatchResult:
        return batch.run(paths, workers=workers, until=until, profile=profile,
                         keep_going=keep_going, force=force, on_event=on)

    try:
        result = run(on_event) if quiet or not sys.stderr.isatty() else \
            _live(run, on_event, rows, started, ended)
    except batch.Interrupted as stop:    # Ctrl-C, SIGTERM: the record says what ended, and how
        with ignored():                  # written whatever signal follows the first
            write_json(json_path, stop.result.as_json())
            _summary(stop.result, json_path, "interrupted: ")
        sys.exit(stop.code)
    write_json(json_path, result.as_json())
    _summary(result, json_path)
    if result.failed:
        sys.exit(1)


def _check_writable(json_path: Path) -> None:
    """The record's folder must take a file now, not after hours of building: a batch run from
    a read-only share built every job, then failed on batch.json with exit 2, its summary (which
    jobs failed, and why) never printed. A device or a pipe (/dev/null) is written straight
    into, so its folder need not take a file."""
    if written_into(json_path):
        return
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{json_path.name}.", dir=json_path.parent)
    except OSError as err:
        raise StiacciatoError(f"cannot write the batch record here: {err.strerror} (give "
                              "--json PATH in a folder you can write)", file=json_path) from None
    os.close(fd)
    os.unlink(probe)


def _live(run, on_event, rows: dict[str, list[str]], started: dict[str, float],
          ended: dict[str, float]) -> batch.BatchResult:
    """The batch with a live table of its jobs on a terminal."""
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    def table() -> Table:
        t = Table("job", "stage", "time", "result")
        for job, (stage, msg) in rows.items():
            secs = ended.get(job, time.monotonic()) - started[job]
            done = stage in ENDED
            t.add_row(Path(job).name, "" if done else stage, f"{secs:.1f} s",
                      stage if done else msg)
        return t

    with Live(table(), console=Console(stderr=True), refresh_per_second=4) as live:
        def refresh(job: str, stage: str, message: str) -> None:
            on_event(job, stage, message)
            live.update(table())

        return run(refresh)


def _echo_warnings(o: batch.JobOutcome) -> None:
    """A job's warnings under its line, as `build` prints them (a slot down to the base, a V
    the detector disagrees with): the batch is how most jobs are built."""
    for w in o.warnings:
        click.echo(f"              warning: {w}")


def _summary(result: batch.BatchResult, json_path: Path, head: str = "") -> None:
    built = [o for o in result.outcomes if o.status == "built"]
    fresh = [o for o in result.outcomes if o.status == "up to date"]
    failed = sum(o.status == "failed" for o in result.outcomes)
    not_run = sum(o.status == "not run" for o in result.outcomes)
    stopped = sum(o.status == "interrupted" for o in result.outcomes)
    click.echo(f"{head}{len(result.outcomes)} jobs on {result.workers} workers in "
               f"{result.seconds:.1f} s: {len(built)} built, {len(fresh)} up to date, "
               f"{failed} failed" + (f", {not_run} not run" if not_run else "")
               + (f", {stopped} interrupted" if stopped else ""))
    for o in built:
        click.echo(f"  built       {o.job}  ({', '.join(o.ran)}; {o.seconds:.1f} s)")
        _echo_warnings(o)
    for o in fresh:
        click.echo(f"  up to date  {o.job}")
        _echo_warnings(o)
    for o in result.failed:
        click.echo(f"  {o.status:<11} {o.job}: {o.error}")
    click.echo(f"  record: {json_path}")
