"""`stiacciato build JOB`: run the pipeline to a stage and say what it wrote."""

from __future__ import annotations

from pathlib import Path

import click

from .. import pipeline


@click.command("build")
@click.argument("job", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), help="Output folder (default JOB/out).")
@click.option("--until", type=str, default=None,
              help="Last stage to run: heightmap, relief, solid, gcode.")
@click.option("--profile", type=str, default=None, help="Machine profile name or path.")
def command(job: Path, out: Path | None, until: str | None, profile: str | None) -> None:
    """Build JOB's heightmap and the stages after it."""
    result = pipeline.build(job, out=out, until=until, profile=profile)
    rep = result.report
    click.echo(f"built {rep['job']} -> {result.out_dir} "
               f"({', '.join(rep['stages'])}; {rep['timings_s']['total']:.2f} s)")
    regions = rep.get("regions", {})
    clipped = sum(r["clipped_pixels"] for r in regions.values())
    click.echo(f"  V = ({rep['vanishing_point'][0]:.2f}, {rep['vanishing_point'][1]:.2f}); "
               f"{len(regions)} regions; {rep['background_pixels']} background pixels; "
               f"{clipped} clipped pixels")
    for name in sorted(p.name for p in result.out_dir.iterdir() if p.is_file()
                       and not p.name.startswith(".")):
        click.echo(f"  {name}")
