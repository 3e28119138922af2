"""`stiacciato build JOB`: run the pipeline to a stage, say what it wrote, optionally send it."""

from __future__ import annotations

import math
import shlex
from pathlib import Path

import click

from .. import pipeline
from ..send.session import check_machine
from ..errors import StiacciatoError
from .gcode import echo_summary, jog_command, stages_done, zero_after_roughing
from .progress import reporter


def _positive(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A size on the command line: a finite number above zero (NaN passes click's ranges)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"must be a positive number of mm, not {value}")
    return value


@click.command("build")
@click.argument("job", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), help="Output folder (default JOB/out).")
@click.option("--until", type=str, default=None,
              help="Last stage to run: heightmap, relief, solid (default) or gcode.")
@click.option("--profile", type=str, default=None, help="Machine profile name or path.")
@click.option("--width-mm", type=float, default=None, callback=_positive, help="Relief width (overrides [relief]).")
@click.option("--height-mm", type=float, default=None, callback=_positive, help="Relief height (overrides [relief]).")
@click.option("--depth-mm", type=float, default=None, callback=_positive, help="Relief depth above the base.")
@click.option("--base-mm", type=float, default=None, callback=_positive, help="Base (back plate) thickness.")
@click.option("--operator", type=click.Choice(["linear", "stiacciato", "gradient"]), default=None,
              help="Depth compression (default: [relief] operator, else stiacciato).")
@click.option("--lift/--no-lift", default=None,
              help="Lift regions to meet the tactile minimum, or fail naming each pair.")
@click.option("--max-error-mm", type=float, default=None, callback=_positive, help="Mesh error bound (default 0.05).")
@click.option("--send", "send", is_flag=True, help="Build through the G-code and stream it.")
@click.option("--port", type=str, default=None,
              help="With --send: the machine's port (/dev/ttyUSB0, socket://…, sim://grbl).")
@click.option("--resume-pauses", is_flag=True,
              help="With --send: show each M0 pause's message and go on (no one to press Enter).")
@click.option("--force", is_flag=True, help="Rebuild every stage, even those up to date.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def command(job: Path, out: Path | None, until: str | None, profile: str | None,
            width_mm: float | None, height_mm: float | None, depth_mm: float | None,
            base_mm: float | None, operator: str | None, lift: bool | None,
            max_error_mm: float | None, send: bool, port: str | None, resume_pauses: bool,
            force: bool, quiet: bool) -> None:
    """Build JOB's heightmap and the stages after it, skipping those up to date."""
    if send:
        if port is None:
            raise StiacciatoError("--send needs --port (e.g. /dev/ttyUSB0 or sim://grbl)")
        if until not in (None, "gcode"):
            raise StiacciatoError(f"--send builds through the G-code; --until {until} stops before it")
        until = "gcode"
        # the wrong machine: say so before building
        check_machine(pipeline.profile_for(job, profile), None, port)
    elif port is not None or resume_pauses:
        raise StiacciatoError(f"{'--port' if port is not None else '--resume-pauses'} is for --send")
    options = {"width_mm": width_mm, "height_mm": height_mm, "depth_mm": depth_mm,
               "base_mm": base_mm, "operator": operator, "lift": lift,
               "max_error_mm": max_error_mm}
    with reporter(quiet) as progress:
        result = pipeline.build(job, out=out, until=until, profile=profile, force=force,
                                progress=progress,
                                options={k: v for k, v in options.items() if v is not None})
    rep = result.report
    click.echo(f"built {rep['job']} -> {result.out_dir}: {stages_done(result)}")
    regions = rep.get("regions", {})
    clipped = sum(r["clipped_pixels"] for r in regions.values())
    click.echo(f"  V = ({rep['vanishing_point'][0]:.2f}, {rep['vanishing_point'][1]:.2f}); "
               f"{len(regions)} regions; {rep['background_pixels']} background pixels; "
               f"{clipped} clipped pixels")
    for w in pipeline.report_warnings(rep):
        click.echo(f"  warning: {w}")
    if "relief" in rep and "relief" in rep["stages"]:
        r = rep["relief"]
        click.echo(f"  relief {r['width_mm']:.1f} x {r['height_mm']:.1f} mm, depth {r['depth_mm']:g} mm "
                   f"on a {r['base_mm']:g} mm base ({r['operator']}, profile {r['profile']}, "
                   f"tactile minimum {r['tactile_min_mm']:g} mm"
                   + ("; sized to lie turned 90 degrees on the bed" if r.get("turned_on_bed") else "")
                   + ")")
    if "solid" in rep and "solid" in rep["stages"]:
        s = rep["solid"]
        click.echo(f"  solid {s['triangles']} triangles, deviation {s['deviation_mm']:.3f} mm, "
                   f"volume {s['volume_mm3'] / 1000:.1f} cm3, watertight: "
                   f"{'yes' if s['checks']['ok'] else 'NO'}")
    if "gcode" in rep["stages"] and rep.get("gcode", {}).get("machine") in ("fdm", "cnc"):
        echo_summary(rep["gcode"], warnings=False)     # its warnings are among those above
    for stage in rep["stages"]:
        files = " ".join(rep["outputs"].get(stage, []))
        if not files and stage == "gcode":     # an export-only machine (a PolyJet)
            files = f"(none: {rep.get('gcode', {}).get('note', 'no G-code for this profile')})"
        click.echo(f"  {stage:<10} {files}")
    if send:
        _send(result, port, profile, resume_pauses)


def _send(result: pipeline.BuildResult, port: str, profile: str | None,
          resume_pauses: bool = False) -> None:
    """Stream the built program exactly as `stiacciato send FILE --port PORT` would."""
    from . import send as send_cli

    files = result.gcode_files
    if not files:
        raise StiacciatoError(f"profile {result.report.get('relief', {}).get('profile', '?')} makes "
                              "no G-code to send (export-only machine)")
    name = profile or result.report.get("relief", {}).get("profile")
    click.get_current_context().invoke(send_cli.command, file=files[0], port=port,
                                       profile=name, resume_pauses=resume_pauses)
    if len(files) > 1:
        # one file per tool: the operator changes and zeroes the tool between them, with the
        # machine idle (GRBL cannot be jogged or zeroed while held at an M0)
        g = result.report.get("gcode", {})
        where = zero_after_roughing(g) or "Z0 on the stock top"
        jog = jog_command(g, port) if "zero_after_roughing" in g else \
            f"stiacciato jog --port {shlex.quote(port)}"
        for f in files[1:]:
            click.echo(f"next: load the tool that {f.name} names, set {where} (`{jog}` jogs "
                       f"there and sets it), then run "
                       f"`stiacciato send {shlex.quote(str(f))} "
                       f"--port {shlex.quote(port)}"
                       + (f" --profile {shlex.quote(name)}" if name else "") + "`")
