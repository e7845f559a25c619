"""Detector checkpoints: what a trained model needs to run again, and a run to resume.

A checkpoint is a :func:`torch.save` dictionary with ``format == "arborist-detector"`` and
``format_version == 1``:

* ``kind`` (family), ``family_config`` (its hyperparameters), ``stats`` (:class:`DatasetStats` of
  the training split), ``input_preparation`` (:class:`InputPreparation`), ``train_config``;
* ``model_state``; for resuming: ``optimizer_state``, ``rng_state`` (torch, NumPy and Python
  generators), ``epoch`` (completed epochs), ``best_val_loss``, ``best_epoch``,
  ``epochs_since_best``, ``elapsed_s`` (training wall time so far), ``history`` (per-epoch
  metrics as dicts).

Files are written atomically (temporary file, then rename). Reading checks the structure and
raises ``ValueError`` naming the file for anything that is not such a checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.store.atomic import write_atomic

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "read_checkpoint", "write_checkpoint"]

CHECKPOINT_FORMAT = "arborist-detector"
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = (
    "kind", "family_config", "stats", "input_preparation", "train_config", "model_state",
)  # fmt: skip


def write_checkpoint(path: Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus the format markers) to ``path`` atomically and durably."""
    data = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, **payload}
    return write_atomic(Path(path), lambda handle: torch.save(data, handle))


def read_checkpoint(path: Path, *, kind: str | None = None) -> dict[str, Any]:
    """Read a checkpoint written by :func:`write_checkpoint` (on the CPU).

    Parameters
    ----------
    path : Path
    kind : str, optional
        When given, the checkpoint must be of this family.

    Raises
    ------
    ValueError
        The file is missing, unreadable or corrupt, not a detector checkpoint, of another
        format version, or of another kind than ``kind``.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not an Arborist detector checkpoint")
    if data.get("format_version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path}: checkpoint format version {data.get('format_version')!r} is not "
            f"{CHECKPOINT_VERSION}"
        )
    missing = [key for key in REQUIRED_KEYS if key not in data]
    if missing:
        raise ValueError(f"{path}: checkpoint lacks {', '.join(missing)}")
    if kind is not None and data["kind"] != kind:
        raise ValueError(f"{path} is a checkpoint of a {data['kind']!r} detector, not of {kind!r}")
    return data
