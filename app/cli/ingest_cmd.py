"""``arborist ingest``: bring a recording in as a new sequence, with a progress bar."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli.common import fail, open_runtime
from app.cli.inventory_cmd import COLUMNS_HELP, UNITS_HELP, mapping_from_options
from app.cli.options import IngestFormat


def _parse_options(items: list[str]) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            fail(f"--option expects KEY=VALUE, got {item!r}", code=2)
        try:
            options[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            options[key.strip()] = raw
    return options


def ingest(
    path: Annotated[Path, typer.Argument(help="Recording folder or file.")],
    name: Annotated[str, typer.Option("--name", help="Name of the new sequence.")],
    fmt: Annotated[
        IngestFormat, typer.Option("--format", help="Recording format, or auto (detected).")
    ] = IngestFormat.auto,
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--option",
            "-o",
            help="Format option KEY=VALUE (VALUE parsed as JSON when it can be), repeatable; "
            "e.g. -o pose_convention=optical -o cloud_topic=/points.",
        ),
    ] = None,
    description: Annotated[str, typer.Option(help="Free text shown in the dashboard.")] = "",
    inventory: Annotated[
        Path | None,
        typer.Option(
            "--inventory",
            help="A field inventory CSV stored as ground truth (optional: one that cannot be "
            "used is a warning, the recording is kept).",
        ),
    ] = None,
    inventory_columns: Annotated[
        str | None, typer.Option("--inventory-columns", help=COLUMNS_HELP)
    ] = None,
    inventory_units: Annotated[str, typer.Option("--inventory-units", help=UNITS_HELP)] = "m",
) -> None:
    """Ingest a recording as a new sequence (all or nothing).

    Formats: folder (calibration.yaml, poses.txt, pointcloud/), stereo (image_2/ + image_3/ or
    left/ + right/ with calib.txt or calibration.yaml), depth (depth/ PNGs), pointfiles (PLY, PCD,
    LAS, LAZ per frame), rosbag (ROS 1 .bag or ROS 2 folder) and map (one LAS/LAZ/PLY/PCD cloud,
    or a folder with only map.ply: a map-only recording, clustered without fuse).
    """
    from tqdm import tqdm

    from app.db.engine import session_scope
    from app.jobs.executors import make_executor
    from app.services import ingest as ingest_service
    from app.services.errors import DomainError

    options = _parse_options(option or [])
    spec = None
    if inventory is not None:
        from app.services.inventory import InventorySpec

        mapping = mapping_from_options(inventory_columns, inventory_units)
        spec = InventorySpec(
            path=str(inventory.expanduser().resolve()),
            columns=dict(mapping.columns),
            dbh_unit=mapping.dbh_unit,
        )
    elif inventory_columns is not None:
        fail("--inventory-columns needs --inventory F.csv", code=2)
    runtime = open_runtime()
    executor = make_executor(runtime.settings)
    bar = tqdm(total=0, unit="frame", desc=name, disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    warnings: list[str] = []
    try:
        with session_scope(runtime.engine) as session:
            sequence = ingest_service.ingest_sequence(
                session,
                sequences_dir=runtime.settings.sequences_dir,
                data_dir=runtime.settings.data_dir,
                path=path,
                name=name,
                fmt=fmt.value,
                options=options,
                description=description,
                actor_id=None,
                executor=executor,
                on_progress=progress,
                limits=runtime.settings.ingest_limits,
                warnings=warnings,
                inventory=spec,
            )
    except DomainError as exc:
        bar.close()
        fail(exc.detail)
    finally:
        bar.close()
        executor.close()
        runtime.close()
    for warning in warnings:
        typer.echo(f"warning: {warning}", err=True)
    typer.echo(
        f"ingested sequence {sequence.name} (id {sequence.id}): {sequence.frame_count} frames, "
        f"format {sequence.source_format}"
        + (f", map of {sequence.map_point_count} points" if sequence.map_point_count else "")
    )
