"""Progress on stderr: a live line on a terminal, plain lines in logs, nothing with --quiet."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator

import click

from ..pipeline import Progress

LOG_DELAY_S = 2.0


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
    # In logs, a step is reported only once it has run for a while: quick builds and quick
    # refusals stay silent, so a user's mistake is still the one line on stderr.
    state: dict = {"timer": None, "message": None, "since": 0.0, "printed": float("-inf")}

    def say(text: str) -> None:
        state["printed"] = time.monotonic()
        click.echo(f"... {text}", err=True)

    def plain(message: str, fraction: float | None = None) -> None:
        text = message if fraction is None else f"{message} {100 * fraction:.0f}%"
        now = time.monotonic()
        if message != state["message"]:
            state.update(message=message, since=now)
        if state["timer"] is not None:
            state["timer"].cancel()
        wait = max(LOG_DELAY_S - (now - state["since"]), LOG_DELAY_S - (now - state["printed"]))
        if wait <= 0:
            say(text)
            return
        state["timer"] = threading.Timer(wait, say, args=(text,))
        state["timer"].daemon = True
        state["timer"].start()

    try:
        yield plain
    finally:
        if state["timer"] is not None:
            state["timer"].cancel()
