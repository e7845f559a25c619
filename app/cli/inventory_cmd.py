"""``arborist inventory``: a field inventory (CSV, own columns and units) as a sequence's truth."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from app.cli.common import cli_session, fail

if TYPE_CHECKING:
    from pipeline.io.formats.inventory import InventoryMapping

app = typer.Typer(
    help="Field inventories: measured trees used as the sequence's ground truth.",
    no_args_is_help=True,
)

COLUMNS_HELP = (
    "FIELD=COLUMN pairs, comma-separated (fields id, x, y, dbh, species, height; unmapped fields "
    "use columns of their own name), e.g. id=tree,x=X,y=Y,dbh=DBH_cm."
)
UNITS_HELP = "Unit of the dbh column: m, cm or mm."


def mapping_from_options(columns: str | None, units: str) -> InventoryMapping:
    """The :class:`InventoryMapping` of the command-line options; exit 2 with one sentence."""
    from pipeline.io.formats.inventory import InventoryMapping

    try:
        return InventoryMapping.parse(columns, units)
    except ValueError as exc:
        fail(f"--inventory-columns / --units: {exc}", code=2)


@app.command("attach")
def attach(
    name: Annotated[str, typer.Argument(help="Sequence name.")],
    csv_file: Annotated[Path, typer.Argument(help="The inventory CSV.")],
    columns: Annotated[str | None, typer.Option("--columns", help=COLUMNS_HELP)] = None,
    units: Annotated[str, typer.Option("--units", help=UNITS_HELP)] = "m",
) -> None:
    """Store a field inventory as the sequence's ground truth (replacing an earlier one)."""
    from app.services import inventory as inventory_service
    from app.services import sequences as sequence_service

    mapping = mapping_from_options(columns, units)
    with cli_session() as (runtime, session):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        summary = inventory_service.attach_inventory(
            session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
            mapping=mapping, actor_id=None, path=csv_file,
        )  # fmt: skip
    for skipped in summary["skipped"]:
        typer.echo(f"warning: skipped {skipped}", err=True)
    typer.echo(f"attached {summary['count']} trees of {csv_file.name} to {name}")


@app.command("show")
def show(name: Annotated[str, typer.Argument(help="Sequence name.")]) -> None:
    """Print the stored inventory as CSV (tree_id,x,y,dbh_m,height_m,species)."""
    from app.services import inventory as inventory_service
    from app.services import sequences as sequence_service

    with cli_session() as (runtime, session):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        summary = inventory_service.inventory_summary(
            session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0
        )
    typer.echo(f"# {summary['count']} trees from {summary['source']}")
    typer.echo("tree_id,x,y,dbh_m,height_m,species")
    for t in summary["trees"]:
        height = "" if t["height_m"] is None else f"{t['height_m']:.3f}"
        typer.echo(f"{t['id']},{t['x']:.3f},{t['y']:.3f},{t['dbh_m']:.4f},{height},{t['species']}")
