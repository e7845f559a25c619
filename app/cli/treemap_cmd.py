"""``arborist treemap``: the reviewed trees of a sequence as ``tree_map.csv`` and ``.geojson``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from app.cli.common import cli_session


def treemap(
    name: Annotated[str, typer.Argument(help="Sequence name.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for tree_map.csv and .geojson.")],
    crs: Annotated[
        str | None,
        typer.Option(help="CRS name written into the GeoJSON (e.g. urn:ogc:def:crs:EPSG::32633)."),
    ] = None,
) -> None:
    """Write the accepted trees of the latest clustering run (a map-only recording's result)."""
    from app.services import reviewed_trees
    from app.services import sequences as sequence_service

    with cli_session() as (_runtime, session):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        count, paths = reviewed_trees.export_tree_map(
            session, sequence_id=sequence.id or 0, out_dir=out, crs=crs
        )
    typer.echo(f"wrote {count} reviewed trees of {name}: {', '.join(str(p) for p in paths)}")
