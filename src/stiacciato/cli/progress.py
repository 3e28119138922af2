"""Progress on stderr: a live line on a terminal, plain lines in logs, nothing with --quiet."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

import click

from ..pipeline import Progress


@contextlib.contextmanager
def reporter(quiet: bool) -> Iterator[Progress]:
    if quiet:
        yield lambda message, fraction=None: None
        return
    if sys.stderr.isatty():
        from rich.console import Console

        console = Console(stderr=True)
        with console.status("starting") as status:
            def live(message: str, fraction: float | None = None) -> None:
                status.update(message if fraction is None else f"{message} {100 * fraction:.0f}%")

            yield live
        return
    last = {"message": None, "t": 0.0}

    def plain(message: str, fraction: float | None = None) -> None:
        now = time.monotonic()
        if message != last["message"] or now - last["t"] >= 2.0:
            tail = "" if fraction is None else f" {100 * fraction:.0f}%"
            click.echo(f"... {message}{tail}", err=True)
            last.update(message=message, t=now)

    yield plain
