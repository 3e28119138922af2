"""`stiacciato send FILE --port PORT`: stream G-code to a GRBL or Marlin machine."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..send import Progress, SendStopped, send_file


class _Display:
    """A rich progress bar on stderr (stdout stays for the summary, which scripts may read)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty() or enabled == "force"
        self._bar = None
        self._task = None

    def __enter__(self) -> "_Display":
        if self.enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as Bar,
                                       TextColumn, TimeRemainingColumn)
            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                            console=Console(stderr=True), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task("connecting", total=None, info="")
        return self

    def __call__(self, p: Progress) -> None:
        if self._bar is None:
            return
        info = f"line {p.line}"
        if p.position:
            info += "  " + " ".join(f"{a}{v:.2f}" for a, v in zip("XYZ", p.position))
        if p.temperatures:
            info += "  " + " ".join(f"{k} {c:.0f}/{t:.0f}°C" for k, (c, t) in p.temperatures.items())
        self._bar.update(self._task, completed=p.acked, total=p.total or None,
                         description=f"{p.protocol} {p.state}", info=info)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)


@click.command("send")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--port", required=True, help="/dev/ttyUSB0, socket://host:port, rfc2217://…, "
              "or sim://grbl | sim://marlin for a dry run against the emulators")
@click.option("--protocol", help="grbl or marlin (default: from --profile, or the sim:// kind)")
@click.option("--baud", type=int, help="baud rate (default: the profile's, else 115200)")
@click.option("--profile", help="machine profile supplying protocol, baud, buffer, safe Z")
@click.option("--resume", is_flag=True, help="continue after the journal's last complete line")
@click.option("--i-know-printer-resume", "printer_resume", is_flag=True,
              help="allow --resume on a 3D printer (risky: see the warning)")
@click.option("--check", is_flag=True, help="GRBL: run the whole file in $C check mode first")
@click.option("--journal", type=click.Path(path_type=Path),
              help="journal path (default: FILE.journal beside the G-code)")
@click.option("--no-journal", is_flag=True, help="keep no journal (no resume possible)")
@click.option("--no-dtr", is_flag=True, help="don't assert DTR on open (avoids resetting the board)")
@click.option("--rx-buffer", type=int, help="GRBL receive buffer in bytes (default 128)")
@click.option("--window", type=int, default=1, show_default=True,
              help="Marlin: lines in flight")
@click.option("--safe-z", type=float, help="resume: safe Z in mm (default: the profile's, else 5)")
@click.option("--send-and-wait", is_flag=True, help="GRBL: one line at a time (slow; for debugging)")
@click.option("-q", "--quiet", is_flag=True, help="no progress display; only the summary")
def command(file: Path, port: str, protocol: str | None, baud: int | None, profile: str | None,
            resume: bool, printer_resume: bool, check: bool, journal: Path | None,
            no_journal: bool, no_dtr: bool, rx_buffer: int | None, window: int,
            safe_z: float | None, send_and_wait: bool, quiet: bool) -> None:
    """Stream a G-code FILE to a GRBL (CNC) or Marlin (printer) machine on PORT."""
    with _Display(not quiet) as display:
        try:
            res = send_file(file, port, protocol, baud, profile, resume, check=check,
                            journal=False if no_journal else journal, dtr=False if no_dtr else None,
                            rx_buffer=rx_buffer, window=window, printer_resume=printer_resume,
                            safe_z_mm=safe_z, on_progress=display,
                            mode="wait" if send_and_wait else "count")
        except SendStopped as stop:
            if not stop.cancelled:
                raise
            display.__exit__(None, None, None)
            click.echo(f"stiacciato: stopped: {stop}", err=True)
            sys.exit(130)
    for w in res.warnings:
        click.echo(f"stiacciato: warning: {w}", err=True)
    what = f"resumed after line {res.resumed_from}, " if res.resumed_from is not None else ""
    checked = "checked ($C) and " if res.checked else ""
    click.echo(f"{res.path}: {checked}sent {res.lines_acked} lines to {res.protocol} on {res.port} "
               f"({what}{res.elapsed_s:.1f} s, {res.lines_per_s:.0f} lines/s)"
               + (f"; journal {res.journal}" if res.journal else ""))
