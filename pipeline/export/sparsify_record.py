"""How a sequence's sparse frames were made: the sparsify record next to ``sparse/``.

A detector trained on an export must prepare a new recording's frames as the export's scans were
prepared. The sparsify service writes the :class:`~pipeline.sparsify.SparsifyConfig` it used to
``<store root>/sparse/sparsify.json`` after every frame of the sequence was sparsified (and
removes it before it starts, so an interrupted pass leaves no record rather than a wrong one);
:func:`~pipeline.export.kitti_export.export_kitti` copies it into the manifest's sequence entry.

The file holds ``{"record_version": 1, "sparsify": {<SparsifyConfig fields>}}`` with sorted keys.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from pipeline.sparsify import SparsifyConfig
from pipeline.store.atomic import write_atomic

__all__ = [
    "SPARSIFY_RECORD_PATH",
    "clear_sparsify_record",
    "read_sparsify_record",
    "sparsify_from_json",
    "sparsify_to_json",
    "write_sparsify_record",
]

#: The record's path relative to the sequence's array-store root (not an array key: no ``.npy``).
SPARSIFY_RECORD_PATH = "sparse/sparsify.json"
_RECORD_VERSION = 1


def sparsify_to_json(config: SparsifyConfig) -> dict[str, Any]:
    """Every field of ``config`` as a JSON object (``None`` for unset options)."""
    if not isinstance(config, SparsifyConfig):
        raise ValueError(f"expected a SparsifyConfig, got {type(config).__name__}")
    return asdict(config)


def sparsify_from_json(values: object, *, where: str) -> SparsifyConfig:
    """Inverse of :func:`sparsify_to_json`; ``ValueError`` naming ``where`` for an object with
    unknown keys, wrong types or invalid values. Missing keys take the defaults."""
    known = {f.name for f in fields(SparsifyConfig)}
    if not isinstance(values, dict) or set(values) - known:
        raise ValueError(f"{where}: unreadable sparsify parameters {values!r}")
    for name in ("n_lines", "n_azimuth_bins"):
        v = values.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
            raise ValueError(f"{where}: sparsify {name} must be an integer, got {v!r}")
    floats: dict[str, float] = {}
    for name in ("min_elevation_deg", "max_elevation_deg", "azimuth_fov_deg", "max_range_m"):
        v = values.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise ValueError(f"{where}: sparsify {name} must be a number, got {v!r}")
        if v is not None:
            floats[name] = float(v)  # JSON may write -35.0 as -35
    try:
        return SparsifyConfig(**{**values, **floats})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: invalid sparsify parameters: {exc}") from exc


def _path(store_root: Path | str) -> Path:
    return Path(store_root) / SPARSIFY_RECORD_PATH


def write_sparsify_record(store_root: Path | str, config: SparsifyConfig) -> Path:
    """Record ``config`` as the preparation of the store's sparse frames (atomic, durable);
    replaces an earlier record. Returns the file's path."""
    body = {"record_version": _RECORD_VERSION, "sparsify": sparsify_to_json(config)}
    text = json.dumps(body, sort_keys=True, indent=2) + "\n"
    return write_atomic(_path(store_root), text.encode("utf-8"))


def clear_sparsify_record(store_root: Path | str) -> None:
    """Remove the record (no error when there is none): the sparse frames are about to change."""
    _path(store_root).unlink(missing_ok=True)


def read_sparsify_record(store_root: Path | str) -> SparsifyConfig | None:
    """The recorded :class:`SparsifyConfig` of the store's sparse frames, or None when the store
    has no record (sparsified before records existed, or a sparsify pass did not finish).

    Raises ``ValueError`` naming the file when it exists but cannot be read.
    """
    path = _path(store_root)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable sparsify record: {exc}") from exc
    if not isinstance(data, dict) or data.get("record_version") != _RECORD_VERSION:
        raise ValueError(f"{path}: not a sparsify record of version {_RECORD_VERSION}")
    return sparsify_from_json(data.get("sparsify"), where=str(path))
