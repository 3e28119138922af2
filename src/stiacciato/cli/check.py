"""`stiacciato check JOB`: validate everything, print classification and trees, write nothing."""

from __future__ import annotations

from pathlib import Path

import click

from ..pipeline import check
from ..scene.model import Plane


# the report's perspective.source as the line reads it ("from given" said nothing of where)
_SOURCES = {"given": "vanishing_point in job.toml", "detected": "the detector"}


@click.command("check")
@click.argument("job", type=click.Path(path_type=Path))
@click.option("--profile", help="Machine profile to check the job's sizes and [gcode] against "
              "(default: the job's, else prusa-mk4), as `build --profile` would use.")
def command(job: Path, profile: str | None) -> None:
    """Check JOB: V, every region's plane type, contact and touching tree."""
    c = check(job, profile)
    planes = c.heightmap.planes
    h, w = c.job.labels.shape
    vp = c.vp
    source = c.vp_section.get("source", "detected")   # the report's word: given, N lines, detected
    source = _SOURCES.get(source, source)
    click.echo(f"{c.job.root}: {w}x{h}, {len(planes)} regions, "
               f"V = ({vp[0]:.2f}, {vp[1]:.2f}) from {source}")
    for warning in c.warnings:
        click.echo(f"  warning: {warning}")
    header = f"  {'region':<24} {'type':<17} {'how':<9} {'G_ref':>7} {'pixels':>9}  contact"
    click.echo(header)
    for p in planes:
        contact = f"({p.contact[0]:.1f}, {p.contact[1]:.1f})" if p.contact else "-"
        click.echo(f"  {p.label:<24} {p.type:<17} {p.classified:<9} {p.g_ref:7.4f} "
                   f"{p.pixels:9d}  {contact}")
    click.echo("touching trees:")
    by_master: dict[str | None, list[Plane]] = {}
    for p in planes:
        by_master.setdefault(p.master, []).append(p)

    def show(p: Plane, indent: int) -> None:
        tag = "main" if p.main else ("non-touching" if p.master is None else "on " + p.master)
        click.echo(f"  {'  ' * indent}{'└─ ' if indent else ''}{p.label}  [{tag}, depth {p.depth}]")
        for child in by_master.get(p.label, []):
            show(child, indent + 1)

    for root in by_master.get(None, []):
        show(root, 0)

