"""`stiacciato profiles`: the machine profiles and their key figures."""

from __future__ import annotations

import click

from .. import profiles


def _machine(p: profiles.Profile) -> str:
    """Layer and nozzle (FDM), tools (CNC), or nothing (export-only)."""
    parts = []
    if p.fdm is not None:
        parts.append(f"layer {p.fdm.layer_height_mm:g} mm, nozzle {p.fdm.nozzle_mm:g} mm")
    if p.cnc is not None:
        tools = ", ".join(f"{t.diameter_mm:g} mm {t.shape}"
                          + (f" {t.angle_deg:g}°" if t.shape == "v" else "") for t in p.cnc.tools)
        parts.append(f"tools {tools}; stock {p.cnc.stock_thickness_mm:g} mm")
    if p.serial is not None:
        parts.append(f"{p.serial.protocol} @ {p.serial.baud}")
    return "; ".join(parts) or "export only (STL, 3MF)"


@click.command("profiles")
@click.option("--plain", is_flag=True, help="Tab-separated lines instead of a table.")
def command(plain: bool) -> None:
    """List the machine profiles shipped in src/stiacciato/profiles.d/ with their key figures."""
    rows = []
    for path in profiles.available():
        p = profiles.load(path)
        x, y, z = p.work_area_mm
        rows.append((p.name, p.kind, f"{x:g} x {y:g} x {z:g}", f"{p.tactile_min_mm:g}",
                     f"{p.max_span_mm:g}", _machine(p), p.description))
    head = ("profile", "kind", "work area mm", "min relief mm", "max span mm", "machine",
            "description")
    if plain:
        for row in (head, *rows):
            click.echo("\t".join(row))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="machine profiles (src/stiacciato/profiles.d/*.toml)")
    for h in head[:-1]:   # a name and an area are never broken: `marlin-prin` / `ter` at 80
        table.add_column(h, overflow="fold", no_wrap=h in ("profile", "work area mm"))
    for row in rows:
        table.add_row(*row[:-1])
    console = Console()
    console.print(table)
    for row in rows:                    # a sentence each, too long for a column
        if row[-1]:
            console.print(f"{row[0]}: {row[-1]}", highlight=False)
