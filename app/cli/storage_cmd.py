"""``arborist storage gc``: remove staging folders that interrupted ingests and exports left."""

from __future__ import annotations

from typing import Annotated

import typer

app = typer.Typer(help="Stored data housekeeping.", no_args_is_help=True)


@app.command()
def gc(
    grace_s: Annotated[
        float | None,
        typer.Option(
            "--grace-s",
            min=0,
            help="Leave folders changed within this many seconds (ARBORIST_ORPHAN_GRACE_S).",
        ),
    ] = None,
) -> None:
    """Remove sequences/.incoming-*, sequences/.orphan-* and exports/.*.tmp-* left behind."""
    from app.services.storage import sweep_orphans  # imported here: --help stays light
    from app.settings import get_settings

    settings = get_settings()
    removed = sweep_orphans(
        sequences_dir=settings.sequences_dir,
        export_roots=settings.allowed_export_roots,
        older_than_s=settings.orphan_grace_s if grace_s is None else grace_s,
    )
    for path in removed:
        typer.echo(f"removed {path}")
    typer.echo(f"{len(removed)} staging folder(s) removed")
