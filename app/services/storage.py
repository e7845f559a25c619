"""Where a sequence's arrays live, and storage errors as domain errors."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from app.models import ClusterSet, Sequence
from app.services.errors import InvalidInput, StorageCorrupt
from pipeline.io.arraystore import ArrayIntegrityError, ArrayNotFoundError, ArrayStore
from pipeline.io.layout import clusterset_labels_key

ProgressCallback = Callable[[int, int], None]


def sequence_store(data_dir: Path, sequence: Sequence) -> ArrayStore:
    if not sequence.storage_dir:
        raise InvalidInput(f"sequence {sequence.name!r} has no stored frames (ingest it first)")
    return ArrayStore(data_dir / sequence.storage_dir)


def labels_key(cluster_set_id: int, version: int) -> str:
    """Key of a run's labels array at ``version``.

    Version 0 is the clustering's own array (``clustersets/<id>/labels``); every edit of point labels
    writes the next version to a new key, ``clustersets/<id>/labels.v<version>``, and the run's
    ``labels_version`` column says which one is current (see ``docs/adr/0004-review-edits.md``).
    """
    if version < 0:
        raise ValueError(f"labels version must be >= 0, got {version}")
    base = clusterset_labels_key(cluster_set_id)
    return base if version == 0 else f"{base}.v{version}"


def labels_patch_key(cluster_set_id: int, version: int) -> str:
    """Key of the edit that made labels ``version`` from ``version - 1``.

    An int64 (M, 3) array of rows ``(point index, label before, label after)``, kept for undo and redo.
    """
    if version < 1:
        raise ValueError(f"labels patches start at version 1, got {version}")
    return f"clustersets/{int(cluster_set_id)}/patches/{version}"


def current_labels_key(run: ClusterSet) -> str:
    """Key of the run's current labels array (read every labels array through this)."""
    if run.id is None:
        raise ValueError("cluster set without id")
    return labels_key(run.id, run.labels_version)


@contextmanager
def storage_errors() -> Iterator[None]:
    """Report corrupt or missing arrays as StorageCorrupt naming the file."""
    try:
        yield
    except ArrayIntegrityError as exc:
        raise StorageCorrupt(str(exc)) from exc
    except ArrayNotFoundError as exc:
        raise StorageCorrupt(f"missing stored array: {exc}") from exc
