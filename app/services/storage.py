"""Where a sequence's arrays live, and storage errors as domain errors."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from app.models import ClusterSet, Sequence
from app.services.errors import InvalidInput, StorageCorrupt
from pipeline.store.arraystore import ArrayIntegrityError, ArrayNotFoundError, ArrayStore
from pipeline.store.layout import clusterset_labels_key

ProgressCallback = Callable[[int, int], None]

log = logging.getLogger(__name__)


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


STAGING_PATTERNS: tuple[tuple[str, str], ...] = (
    ("sequences", ".incoming-*"),
    ("sequences", ".orphan-*"),
    ("exports", ".*.tmp-*"),
)
"""Folders that only an interrupted ingest or export leaves behind: (where, glob pattern)."""


def _newest_mtime(path: Path) -> float:
    """Latest modification time of ``path`` and everything below it (links not followed)."""
    newest = path.lstat().st_mtime
    if path.is_dir() and not path.is_symlink():
        for folder, dirs, files in os.walk(path, followlinks=False):
            for name in (*dirs, *files):
                with contextlib.suppress(FileNotFoundError):
                    newest = max(newest, (Path(folder) / name).lstat().st_mtime)
    return newest


def sweep_orphans(
    *,
    sequences_dir: Path,
    export_roots: list[Path],
    older_than_s: float,
    now: float | None = None,
) -> list[Path]:
    """Remove staging folders of interrupted ingests and exports; returns what was removed.

    A staging folder (``sequences/.incoming-*``, ``sequences/.orphan-*``, ``<export root>/.*.tmp-*``)
    goes when nothing inside it changed for ``older_than_s`` seconds, so that one still being
    written by a running ingest or export (in this or another process) is left alone. Called at
    server start-up and by ``arborist storage gc``.
    """
    if older_than_s < 0:
        raise ValueError(f"older_than_s must be >= 0, got {older_than_s}")
    cutoff = (time.time() if now is None else now) - older_than_s
    places = {"sequences": [sequences_dir], "exports": list(export_roots)}
    removed: list[Path] = []
    for where, pattern in STAGING_PATTERNS:
        for base in places[where]:
            if not base.is_dir():
                continue
            for path in sorted(base.glob(pattern)):
                try:
                    if _newest_mtime(path) > cutoff:
                        continue
                    if path.is_dir() and not path.is_symlink():
                        shutil.rmtree(path)
                    else:
                        path.unlink()
                except FileNotFoundError:
                    continue  # removed meanwhile by its owner
                removed.append(path)
    if removed:
        log.info("removed %d orphaned staging folder(s): %s", len(removed), removed)
    return removed
