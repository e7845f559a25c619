"""Field inventories: a CSV of measured trees with the user's own column names and units.

A field crew's table (``tree,X,Y,DBH_cm,Species``, or any other names) is mapped onto the
inventory's fields with :class:`InventoryMapping` (``id=tree,x=X,y=Y,dbh=DBH_cm``), read with
:func:`read_inventory` and stored in the sequence's store in one canonical form
(:data:`INVENTORY_FILE`, :data:`INVENTORY_META_FILE`); the evaluation uses it as the ground truth
(:func:`pipeline.evaluation.truth.frame_truth_of_trees`).

Fields
    ``id`` (any text, unique), ``x`` and ``y`` (metres, the world frame of the recording's poses or
    map), ``dbh`` (diameter at breast height in ``dbh_unit``: ``m``, ``cm`` or ``mm``) are required;
    ``species`` (text) and ``height`` (metres) are optional.

Reading
    The delimiter (``,``, ``;`` or tab) is detected; with ``;`` or tab a decimal comma is accepted
    (``12,5``). A row that cannot be used (a value that is not a number, a diameter outside
    (0, 5] m, a repeated id) is skipped and named in :attr:`Inventory.skipped`; a file without a
    header, without a mapped column, or without a usable row is a ``ValueError`` naming the file.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.store.atomic import write_atomic

__all__ = [
    "DBH_UNITS",
    "INVENTORY_FIELDS",
    "INVENTORY_FILE",
    "INVENTORY_META_FILE",
    "Inventory",
    "InventoryMapping",
    "InventoryTree",
    "parse_inventory",
    "read_inventory",
    "read_stored_inventory",
    "write_inventory",
]

INVENTORY_FILE = "ground_truth/inventory.csv"
"""The stored inventory, relative to the sequence's store: ``tree_id,x,y,dbh_m,height_m,species``."""
INVENTORY_META_FILE = "ground_truth/inventory.json"
"""Where it came from: source file name, mapping, unit, tree count, skipped rows."""
INVENTORY_FIELDS = ("id", "x", "y", "dbh", "species", "height")
REQUIRED_FIELDS = ("id", "x", "y", "dbh")
DBH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MAX_DBH_M = 5.0
MAX_BYTES = 50 * 1024**2
_STORED_COLUMNS = ("tree_id", "x", "y", "dbh_m", "height_m", "species")


@dataclass(frozen=True)
class InventoryMapping:
    """Which of the file's columns holds each field, and the diameter's unit.

    Parameters
    ----------
    columns : mapping of str to str, default: each field's own name
        Field (``id``, ``x``, ``y``, ``dbh``, ``species``, ``height``) to the file's column name
        (case-sensitive, surrounding spaces ignored). ``id``, ``x``, ``y`` and ``dbh`` must be
        mapped; fields not given default to a column of the field's own name when the file has it.
    dbh_unit : {"m", "cm", "mm"}, default="m"
        Unit of the ``dbh`` column.
    """

    columns: Mapping[str, str] = field(default_factory=dict)
    dbh_unit: str = "m"

    def __post_init__(self) -> None:
        unknown = sorted(set(self.columns) - set(INVENTORY_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown inventory field(s) {', '.join(unknown)} (fields: "
                f"{', '.join(INVENTORY_FIELDS)})"
            )
        for key, value in self.columns.items():
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"inventory field {key!r} needs a column name")
        if self.dbh_unit not in DBH_UNITS:
            raise ValueError(
                f"inventory dbh unit must be one of {', '.join(DBH_UNITS)}, got {self.dbh_unit!r}"
            )
        object.__setattr__(self, "columns", {k: v.strip() for k, v in self.columns.items()})

    @classmethod
    def parse(cls, spec: str | None, dbh_unit: str = "m") -> InventoryMapping:
        """From ``"id=tree,x=X,y=Y,dbh=DBH_cm"`` (None or "": the fields' own names)."""
        columns: dict[str, str] = {}
        for item in (spec or "").split(","):
            if not item.strip():
                continue
            key, sep, value = item.partition("=")
            if not sep:
                raise ValueError(f"inventory columns: expected FIELD=COLUMN, got {item.strip()!r}")
            columns[key.strip()] = value
        return cls(columns=columns, dbh_unit=dbh_unit)

    def to_json(self) -> dict[str, Any]:
        return {"columns": dict(self.columns), "dbh_unit": self.dbh_unit}


@dataclass(frozen=True)
class InventoryTree:
    """One measured tree: ``x_m``, ``y_m`` (metres), ``dbh_m`` (metres), optional height (NaN)."""

    tree_id: str
    x_m: float
    y_m: float
    dbh_m: float
    height_m: float = math.nan
    species: str = ""


@dataclass(frozen=True)
class Inventory:
    """The usable trees of a file and the rows that were skipped (``"line 7: ..."``)."""

    trees: tuple[InventoryTree, ...]
    skipped: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.trees)


def _number(text: str, decimal_comma: bool) -> float:
    value = text.strip()
    if decimal_comma:
        value = value.replace(",", ".")
    return float(value)


def parse_inventory(text: str, mapping: InventoryMapping, *, name: str = "inventory") -> Inventory:
    """Parse inventory CSV ``text`` (module docstring); ``name`` prefixes every message."""
    lines = text.lstrip("\ufeff")
    if not lines.strip():
        raise ValueError(f"{name}: empty file")
    first = lines.splitlines()[0]
    delimiter = max((",", ";", "\t"), key=first.count)
    reader = csv.reader(io.StringIO(lines), delimiter=delimiter)
    header = [h.strip() for h in next(reader)]
    if len(header) < 2:
        raise ValueError(
            f"{name}: the first line must name the columns (found {len(header)} column(s))"
        )
    wanted = {f: f for f in INVENTORY_FIELDS if f in header}
    wanted.update(mapping.columns)
    position: dict[str, int] = {}
    for key, column in wanted.items():
        if column not in header:
            shown = ", ".join(header[:12])
            raise ValueError(f"{name}: no column {column!r} (for {key}); the columns are {shown}")
        position[key] = header.index(column)
    missing = [f for f in REQUIRED_FIELDS if f not in position]
    if missing:
        raise ValueError(
            f"{name}: no column for {', '.join(missing)}: map them, e.g. id=tree,x=X,y=Y,dbh=DBH_cm"
        )
    scale = DBH_UNITS[mapping.dbh_unit]
    decimal_comma = delimiter != ","
    trees: list[InventoryTree] = []
    skipped: list[str] = []
    seen: set[str] = set()
    for line_no, row in enumerate(reader, start=2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) < len(header):
            skipped.append(f"line {line_no}: {len(row)} values for {len(header)} columns")
            continue
        tree_id = row[position["id"]].strip()
        try:
            x, y, dbh = (_number(row[position[k]], decimal_comma) for k in ("x", "y", "dbh"))
            height = (
                _number(row[position["height"]], decimal_comma)
                if "height" in position and row[position["height"]].strip()
                else math.nan
            )
        except ValueError:
            skipped.append(f"line {line_no}: x, y, dbh and height must be numbers")
            continue
        dbh_m = dbh * scale
        if not (math.isfinite(x) and math.isfinite(y)):
            skipped.append(f"line {line_no}: x and y must be finite")
        elif not (0 < dbh_m <= MAX_DBH_M):
            skipped.append(
                f"line {line_no}: dbh {dbh:g} {mapping.dbh_unit} is outside (0, {MAX_DBH_M:g}] m"
            )
        elif not tree_id:
            skipped.append(f"line {line_no}: empty id")
        elif tree_id in seen:
            skipped.append(f"line {line_no}: id {tree_id[:16]!r} repeats an earlier tree")
        else:
            seen.add(tree_id)
            species = row[position["species"]].strip() if "species" in position else ""
            trees.append(InventoryTree(tree_id, x, y, dbh_m, height, species))
    if not trees:
        reason = f" ({skipped[0]})" if skipped else ""
        raise ValueError(f"{name}: no usable tree row{reason}")
    return Inventory(tuple(trees), tuple(skipped))


def read_inventory(path: Path, mapping: InventoryMapping) -> Inventory:
    """Read an inventory CSV file (UTF-8, at most 50 MB); ``ValueError`` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such inventory file")
    if p.stat().st_size > MAX_BYTES:
        raise ValueError(f"{p}: larger than {MAX_BYTES // 1024**2} MB")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    return parse_inventory(text, mapping, name=str(p))


def write_inventory(
    store_root: Path, inventory: Inventory, mapping: InventoryMapping, *, source: str
) -> Path:
    """Store ``inventory`` under ``store_root`` (:data:`INVENTORY_FILE` and the metadata file)."""
    rows = [",".join(_STORED_COLUMNS)]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    for t in inventory.trees:
        height = "" if math.isnan(t.height_m) else f"{t.height_m:.6f}"
        writer.writerow(
            [t.tree_id, f"{t.x_m:.6f}", f"{t.y_m:.6f}", f"{t.dbh_m:.6f}", height, t.species]
        )
    target = Path(store_root) / INVENTORY_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, ("\n".join(rows) + "\n" + out.getvalue()).encode())
    meta = {
        "source": source,
        **mapping.to_json(),
        "trees": len(inventory),
        "skipped": list(inventory.skipped),
    }
    write_atomic(
        Path(store_root) / INVENTORY_META_FILE, (json.dumps(meta, indent=1) + "\n").encode()
    )
    return target


def read_stored_inventory(store_root: Path) -> tuple[Inventory, dict[str, Any]] | None:
    """The inventory stored under ``store_root`` and its metadata; None when there is none."""
    target = Path(store_root) / INVENTORY_FILE
    if not target.is_file():
        return None
    mapping = InventoryMapping(
        {"id": "tree_id", "x": "x", "y": "y", "dbh": "dbh_m", "height": "height_m"}
    )
    inventory = parse_inventory(target.read_text(encoding="utf-8"), mapping, name=str(target))
    meta_path = Path(store_root) / INVENTORY_META_FILE
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return inventory, meta
