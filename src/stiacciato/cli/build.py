"""`stiacciato build JOB`: run the pipeline to a stage and say what it wrote."""

from __future__ import annotations

from pathlib import Path

import click

from .. import pipeline
from .progress import reporter


@click.command("build")
@click.argument("job", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), help="Output folder (default JOB/out).")
@click.option("--until", type=str, default=None,
              help="Last stage to run: heightmap, relief, solid (default) or gcode.")
@click.option("--profile", type=str, default=None, help="Machine profile name or path.")
@click.option("--force", is_flag=True, help="Rebuild every stage, even those up to date.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
def command(job: Path, out: Path | None, until: str | None, profile: str | None, force: bool,
            quiet: bool) -> None:
    """Build JOB's heightmap and the stages after it, skipping those up to date."""
    with reporter(quiet) as progress:
        result = pipeline.build(job, out=out, until=until, profile=profile, force=force,
                                progress=progress)
    rep = result.report
    done = ", ".join(result.ran) or "nothing"
    click.echo(f"built {rep['job']} -> {result.out_dir}: {done}"
               + (f" (up to date: {', '.join(result.skipped)})" if result.skipped else "")
               + f" in {rep['timings_s']['total']:.2f} s")
    regions = rep.get("regions", {})
    clipped = sum(r["clipped_pixels"] for r in regions.values())
    click.echo(f"  V = ({rep['vanishing_point'][0]:.2f}, {rep['vanishing_point'][1]:.2f}); "
               f"{len(regions)} regions; {rep['background_pixels']} background pixels; "
               f"{clipped} clipped pixels")
    for stage in rep["stages"]:
        files = rep["outputs"].get(stage, [])
        click.echo(f"  {stage:<10} {' '.join(files)}")
