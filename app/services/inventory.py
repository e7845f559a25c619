"""Field inventories as a sequence's ground truth: mapped at ingest, or attached later.

The user's CSV (own column names, diameter in m, cm or mm) is read with
:mod:`pipeline.io.formats.inventory` and stored in the sequence's store
(``ground_truth/inventory.csv`` + ``inventory.json``); the recording's folder is never read
again. At ingest an inventory is optional: a file that cannot be used is left out with a
warning naming the reason, and the recording is kept. Attached later
(:func:`attach_inventory`) the inventory is the point of the call, so a bad file is an
:class:`InvalidInput` and the stored inventory stays as it was.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session

from app.services import audit
from app.services.errors import InvalidInput, NotFound
from app.services.sequences import get_sequence
from app.services.storage import sequence_store
from pipeline.io.formats.inventory import (
    Inventory,
    InventoryMapping,
    parse_inventory,
    read_inventory,
    read_stored_inventory,
    write_inventory,
)

MAX_CSV_CHARS = 20 * 1024**2


class InventorySpec(BaseModel):
    """Where a field inventory is and how its columns map (``id``, ``x``, ``y``, ``dbh``, and
    optionally ``species``, ``height``; unmapped fields default to columns of their own name)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    path: str = Field(min_length=1, max_length=4096, description="The CSV file.")
    columns: dict[str, str] = Field(
        default_factory=dict, description="Field -> column, e.g. {'id': 'tree', 'dbh': 'DBH_cm'}."
    )
    dbh_unit: Literal["m", "cm", "mm"] = Field(default="m", description="Unit of the dbh column.")

    def mapping(self) -> InventoryMapping:
        return mapping_of(self.columns, self.dbh_unit)


def mapping_of(columns: dict[str, str], dbh_unit: str) -> InventoryMapping:
    try:
        return InventoryMapping(columns=columns, dbh_unit=dbh_unit)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


def store_at_ingest(store_root: Path, spec: InventorySpec, warnings: list[str]) -> int:
    """Read and store an optional inventory into a staging store; the tree count, or 0 with a
    warning appended (never an exception for a bad file)."""
    try:
        mapping = InventoryMapping(columns=spec.columns, dbh_unit=spec.dbh_unit)
        inventory = read_inventory(Path(spec.path), mapping)
    except ValueError as exc:
        warnings.append(f"inventory left out: {exc}")
        return 0
    write_inventory(store_root, inventory, mapping, source=Path(spec.path).name)
    warnings.extend(f"inventory {Path(spec.path).name}: skipped {s}" for s in inventory.skipped)
    return len(inventory)


def attach_inventory(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    mapping: InventoryMapping,
    actor_id: int | None,
    path: Path | None = None,
    text: str | None = None,
    source: str = "",
) -> dict[str, Any]:
    """Read an inventory (a file at ``path``, or CSV ``text``) and store it for the sequence,
    replacing an earlier one. Commits the audit event. Returns :func:`inventory_summary`.

    Raises
    ------
    InvalidInput
        The file or text cannot be used (the message names it and the reason); nothing changes.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    if (path is None) == (text is None):
        raise InvalidInput("give the inventory as a file path or as CSV text, not both")
    try:
        if path is not None:
            inventory = read_inventory(path, mapping)
            name = source or Path(path).name
        else:
            assert text is not None
            if len(text) > MAX_CSV_CHARS:
                raise ValueError(f"larger than {MAX_CSV_CHARS // 1024**2} MB")
            name = source or "inventory.csv"
            inventory = parse_inventory(text, mapping, name=name)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    store = sequence_store(data_dir, sequence)
    write_inventory(store.root, inventory, mapping, source=name)
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.inventory",
        object_type="sequence",
        object_id=sequence.id,
        after={"source": name, "trees": len(inventory), "skipped": len(inventory.skipped)},
    )
    session.commit()
    return inventory_summary(session, data_dir=data_dir, sequence_id=sequence_id)


def stored_inventory(
    session: Session, *, data_dir: Path, sequence_id: int
) -> tuple[Inventory, dict[str, Any]]:
    """The sequence's stored inventory and its metadata; NotFound when it has none."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    try:
        found = read_stored_inventory(sequence_store(data_dir, sequence).root)
    except ValueError as exc:
        raise InvalidInput(f"stored inventory of {sequence.name!r}: {exc}") from exc
    if found is None:
        raise NotFound(f"sequence {sequence.name!r} has no field inventory")
    return found


def inventory_summary(session: Session, *, data_dir: Path, sequence_id: int) -> dict[str, Any]:
    """``source``, ``columns``, ``dbh_unit``, ``skipped`` and ``trees`` (one object per tree:
    ``id``, ``x``, ``y``, ``dbh_m``, ``height_m`` (null when not measured), ``species``)."""
    inventory, meta = stored_inventory(session, data_dir=data_dir, sequence_id=sequence_id)
    return {
        "source": meta.get("source", ""),
        "columns": meta.get("columns", {}),
        "dbh_unit": meta.get("dbh_unit", "m"),
        "skipped": meta.get("skipped", []),
        "count": len(inventory),
        "trees": [
            {
                "id": t.tree_id,
                "x": t.x_m,
                "y": t.y_m,
                "dbh_m": t.dbh_m,
                "height_m": None if math.isnan(t.height_m) else t.height_m,
                "species": t.species,
            }
            for t in inventory.trees
        ],
    }
