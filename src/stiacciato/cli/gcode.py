"""`stiacciato gcode JOB` (build through the gcode stage) and `stiacciato gcode-info FILE`."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from .. import pipeline
from ..fab.info import DEFAULT_RAPID_MM_MIN, hms, info


@click.command("gcode")
@click.argument("job", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), help="Output folder (default JOB/out).")
@click.option("--profile", type=str, default=None, help="Machine profile name or path.")
@click.option("--direction", type=click.Choice(["x", "y", "both"]), default=None,
              help="CNC finishing scan lines along X, Y or both.")
@click.option("--stepover", "stepover_mm", type=float, default=None,
              help="CNC finishing step-over in mm (default: the tool's).")
@click.option("--allowance", "allowance_mm", type=float, default=None,
              help="Stock the CNC roughing leaves for the finish, mm (default 0.3).")
@click.option("--no-rough", is_flag=True, help="CNC: no roughing tool; the finishing tool steps down through the depth.")
@click.option("--split-tools/--one-file", default=None,
              help="CNC: one file per tool (the default when the tool changes: GRBL cannot be "
                   "re-zeroed at an M0), or one file with an M0 pause at each tool change.")
@click.option("--no-sim", is_flag=True, help="CNC: skip the simulated cut.")
@click.option("--force", is_flag=True, help="Rebuild every stage even if up to date.")
def command(job: Path, out: Path | None, profile: str | None, direction: str | None,
            stepover_mm: float | None, allowance_mm: float | None, no_rough: bool,
            split_tools: bool | None, no_sim: bool, force: bool) -> None:
    """Write the G-code JOB's machine profile needs (slice for FDM, mill for CNC)."""
    opts = {"direction": direction, "stepover_mm": stepover_mm, "allowance_mm": allowance_mm,
            "rough": False if no_rough else None, "split_tools": split_tools,
            "simulate": False if no_sim else None}
    opts = {k: v for k, v in opts.items() if v is not None}
    result = pipeline.build(job, out=out, until="gcode", profile=profile,
                            options={"gcode": opts}, force=force)
    rep = result.report
    g = rep.get("gcode", {})
    click.echo(f"gcode for {rep['job']} -> {result.out_dir}: {stages_done(result)}")
    for name in g.get("files", []):
        click.echo(f"  {name}")
    for w in pipeline.report_warnings(rep, gcode=False):   # its own come with the summary
        click.echo(f"  warning: {w}")
    echo_summary(g)


def stages_done(result: pipeline.BuildResult) -> str:
    """The stages a build ran, those up to date and its time, for `build` and `gcode` alike
    (gcode said only `(0.01 s)`: an edit that changed nothing for the G-code and one that did
    read the same until the time gave it away)."""
    done = ", ".join(result.ran) or "nothing"
    return (done + (f" (up to date: {', '.join(result.skipped)})" if result.skipped else "")
            + f" in {result.report['timings_s']['total']:.2f} s")


def echo_summary(g: dict, warnings: bool = True) -> None:
    """The G-code's figures and the operator's instructions (time, where to zero after
    roughing), for `gcode` and for `build` through the gcode stage alike; `build` prints the
    report's warnings with its own, hence `warnings`."""
    if g.get("machine") == "fdm":
        click.echo(f"  {g['layers']} layers of {g['layer_height_mm']:g} mm; print "
                   f"{g.get('print_time', '?')}; filament {g.get('filament_g', '?')} g "
                   f"({g.get('filament_mm', '?')} mm)")
        if g.get("rotated_90"):
            click.echo("  turned 90 degrees on the bed to fit it")
    elif g.get("machine") == "cnc":
        click.echo(f"  {g['lines']} lines; cutting {g['cutting_time']} at the feeds")
        if g.get("turned_90"):
            click.echo("  turned 90 degrees to fit the machine: the painting's top toward X+")
        fine = g.get("resampled")
        if fine:
            click.echo(f"  {fine['why']} (now {fine['mm_per_px']:g} mm a sample)")
            if "warning" in fine:
                click.echo(f"  warning: {fine['warning']}")
        if "rest" in g.get("note", {}):
            click.echo(f"  rest machining: {g['note']['rest']}")
        if "zero_after_roughing" in g:
            click.echo(f"  after roughing, set {zero_after_roughing(g)}: "
                       f"`{jog_command(g, 'PORT')}` jogs there and sets it{_plate_hint(g)}")
        sim = g.get("simulation")
        if sim:
            click.echo(f"  simulated cut: gouge {sim['max_gouge_mm']:.3f} mm "
                       f"(tolerance {sim['tolerance_mm']:g}), RMS {sim['rms_deviation_mm']:.3f} mm, "
                       f"{100 * sim['within_0.1mm_share']:.1f} % within 0.1 mm -> {sim['image']}")
            if sim.get("unreachable_area_mm2"):
                click.echo(f"  the tools cannot reach {sim['unreachable_area_mm2']:g} mm2 (inner "
                           f"corners finer than the ball): up to {sim['max_material_left_mm']:g} "
                           "mm left there")
        # the toolpath's own (the ball taking the whole depth) as well as the simulation's
        for w in g.get("warnings", []) if warnings else []:
            click.echo(f"  warning: {w}")
    else:
        click.echo(f"  {g.get('note', 'no G-code for this profile')}")


def zero_after_roughing(g: dict) -> str | None:
    """Where the tool after roughing is zeroed, with the patch's width: the report's hint is
    kept short for GRBL's message line, the operator's terminal has room for both."""
    if "zero_after_roughing" not in g:
        return None
    t = g.get("touch_off")
    return g["zero_after_roughing"] + (f" ({t['width_mm']:g} mm wide there)" if t else "")


def _plate_hint(g: dict) -> str:
    """Where a touch plate can be used: it must lie flat on the patch the tool is zeroed on."""
    t = g.get("touch_off")
    if t and t["z_mm"] != 0:
        return (f" (a touch plate fits only within the {t['width_mm']:g} mm flat: touch off by "
                "eye there unless it does)")
    return " (or add `--probe MM` for a touch plate MM thick on the stock top)"


def jog_command(g: dict, port: str) -> str:
    """The `stiacciato jog` line that touches the next tool off where `zero_after_roughing` says."""
    t = g.get("touch_off")
    port = shlex.quote(port)              # a line to paste into a shell ("PORT" stays as it is)
    if t:
        return f"stiacciato jog --port {port} --at {t['x_mm']:g},{t['y_mm']:g} --z {t['z_mm']:g}"
    return f"stiacciato jog --port {port} --z {-g['stock_mm'][2]:g}"


@click.command("gcode-info")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--rapid", "rapid_mm_min", type=float, default=DEFAULT_RAPID_MM_MIN,
              show_default=True, help="Rapid (G0) rate assumed for the time, mm/min.")
def info_command(file: Path, rapid_mm_min: float) -> None:
    """Lines, bounds and estimated time of any G-code FILE."""
    i = info(file, rapid_mm_min)
    click.echo(f"{file}: {i['lines']} lines, {i['moves']} moves")
    for axis, (lo, hi) in i["bounds_mm"].items():
        click.echo(f"  {axis} {lo:10.3f} .. {hi:10.3f} mm")
    click.echo(f"  feed path {i['feed_length_mm']:.0f} mm, rapids {i['rapid_length_mm']:.0f} mm")
    if i.get("unknown_moves"):
        click.echo(f"  {i['unknown_moves']} move(s) from or to a position the file does not give "
                   "(G53, GRBL's G28/G30, $H): in no length, no bound")
    click.echo(f"  estimated time {hms(i['estimated_time_s'])} (feeds; rapids at "
               f"{rapid_mm_min:g} mm/min; no acceleration)")
    if i.get("pauses"):
        click.echo(f"  {i['pauses']} pause(s) (M0/M1)")
    if "layers" in i:
        click.echo(f"  {i['layers']} layers")
    sl = i.get("slicer", {})
    if "estimated_time" in sl:
        click.echo(f"  slicer's estimate {hms(sl['estimated_time'])}")
    if "filament_mm" in sl:
        grams = f", {sl['filament_g']:g} g" if "filament_g" in sl else ""
        click.echo(f"  filament {sl['filament_mm']:g} mm{grams}")
