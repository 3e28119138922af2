"""The command line: parse, call the library, print. One module a command.

User-facing failures (`StiacciatoError`) are caught here, once: one line on stderr, exit 2.
"""

from __future__ import annotations

import sys

import click

from .. import __version__
from ..errors import StiacciatoError


class _Group(click.Group):
    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except StiacciatoError as err:
            click.echo(f"stiacciato: error: {err}", err=True)
            sys.exit(2)
        except click.UsageError as err:   # a mistyped option or value: one line too, exit 2
            where = err.ctx.command_path if err.ctx is not None else "stiacciato"
            text = " ".join(err.format_message().split())
            click.echo(f"stiacciato: error: {text} (see '{where} --help')", err=True)
            sys.exit(err.exit_code)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="stiacciato")
def main() -> None:
    """Paintings in single-point perspective to tactile bas-reliefs, G-code and the machine."""


def _register() -> None:
    from . import batch, build, check, gcode, init, profiles, send, vp

    for module in (build, check, profiles, batch, send, gcode, vp, init):
        main.add_command(module.command)
    main.add_command(gcode.info_command)


_register()
