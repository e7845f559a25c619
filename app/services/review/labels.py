"""A run's point labels during review: loading, measuring, and committing a labels edit.

Durability (``docs/adr/0004-review-edits.md``): an edit never rewrites the current labels array. It
claims the next ``labels_version`` of the run with a compare-and-set ``UPDATE`` (a writer that lost the
race gets 409), writes the new array to a *new* key (``labels.v<N>``) and the edit as a small patch
(``patches/<N>``), and then commits the rows and the audit event in the same transaction as the new
version. The commit is the switch: until it happens readers keep reading the previous version, and a
failure deletes the new files before the rollback (a crash leaves an orphan file that nothing reads
and that the next claim of that version overwrites). The array two versions back is deleted after a
commit; the patches stay, so undo and redo are exact.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
import numpy.typing as npt
from sqlalchemy import update
from sqlmodel import Session, col, func, select

from app.models import Cluster, ClusterSet
from app.services.clustering import get_cluster_set
from app.services.errors import InvalidInput, StorageCorrupt
from app.services.review.common import StaleWrite, stale_conflict
from app.services.sequences import get_sequence
from app.services.storage import labels_key, labels_patch_key, sequence_store, storage_errors
from pipeline.cluster.geometry import GroundHeight, TreeGeometry, measure_cluster
from pipeline.cluster.run import plane_height
from pipeline.ground.ransac import GroundPlane
from pipeline.ground.terrain import TerrainConfig, terrain_ground
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import MAP_POINTS_KEY, clusterset_ground_key

T = TypeVar("T")
GROUND_MARGIN_M = 5.0
"""Map points this far around a cluster rebuild a terrain run's ground under it."""


@dataclass
class RunArrays:
    """One run's arrays as an edit sees them (``labels`` is a private, writable copy)."""

    run: ClusterSet
    run_id: int
    store: ArrayStore
    version: int
    labels: npt.NDArray[np.int32]
    _points: npt.NDArray[np.float64] | None = field(default=None, repr=False)
    _ground: npt.NDArray[np.bool_] | None = field(default=None, repr=False)

    @property
    def points(self) -> npt.NDArray[np.float64]:
        if self._points is None:
            with storage_errors():
                self._points = np.asarray(self.store.read(MAP_POINTS_KEY), dtype=np.float64)
            if self._points.shape != (len(self.labels), 3):
                raise StorageCorrupt(
                    f"map of run {self.run_id} has {len(self._points)} points but its labels "
                    f"array {len(self.labels)}; cluster the sequence again"
                )
        return self._points

    @property
    def ground(self) -> npt.NDArray[np.bool_]:
        if self._ground is None:
            with storage_errors():
                ground = np.asarray(self.store.read(clusterset_ground_key(self.run_id)), dtype=bool)
            if ground.shape != self.labels.shape:
                raise StorageCorrupt(f"ground mask of run {self.run_id} does not match its labels")
            self._ground = ground
        return self._ground

    def next_label(self, session: Session) -> int:
        """A label no row of the run uses yet."""
        used = session.exec(
            select(func.max(Cluster.label)).where(Cluster.cluster_set_id == self.run_id)
        ).one()
        return max(-1 if used is None else int(used), int(self.labels.max(initial=-1))) + 1

    def ground_height(self, near: npt.NDArray[np.float64]) -> GroundHeight | None:
        """The run's ground under (M, 2) positions, rebuilt from what the run stored.

        RANSAC runs: the total-least-squares plane of the run's ground points (the plane the
        clustering refitted to its slab). Terrain runs (also RANSAC runs whose plane failed its
        check, ``ground_used`` "terrain"): the terrain model of the map points within
        :data:`GROUND_MARGIN_M` of ``near`` (the cluster's points), with the run's parameters.
        None when there is no ground to go by (the base is then the cluster's lowest point).
        """
        params = self.run.params
        if params.get("ground_used", params.get("ground")) == "terrain":
            lo = near[:, :2].min(axis=0) - GROUND_MARGIN_M
            hi = near[:, :2].max(axis=0) + GROUND_MARGIN_M
            local = self.points[np.all((self.points[:, :2] >= lo) & (self.points[:, :2] <= hi), 1)]
            config = TerrainConfig(
                cell_m=float(params.get("terrain_cell_m", 1.0)),
                height_m=float(params.get("terrain_height_m", 0.15)),
            )
            if not len(local):
                return None
            corner = self.points[:, :2].min(axis=0)  # the run's grid: the whole map's corner
            return terrain_ground(local, config, grid_origin_xy=corner).height_at
        ground = self.points[self.ground]
        if len(ground) < 3:
            return None
        centre = ground.mean(axis=0)
        offsets = ground - centre
        _, vectors = np.linalg.eigh(offsets.T @ offsets)
        normal = vectors[:, 0] if vectors[2, 0] >= 0 else -vectors[:, 0]
        if normal[2] < 1e-6:
            return None
        plane = GroundPlane(normal=normal, offset=float(-normal @ centre), ground=self.ground)
        return plane_height(plane)

    def measure(self, mask: npt.NDArray[np.bool_]) -> TreeGeometry:
        """Box, base, height, trunk position and DBH of the points under ``mask``."""
        points = self.points[mask]
        if len(points) == 0:
            raise InvalidInput(
                "cannot measure the cluster: it holds no map points (a far tree is measured "
                "from the long-range map; draw its box instead)"
            )
        try:
            return measure_cluster(points, ground_height=self.ground_height(points))
        except ValueError as exc:
            raise InvalidInput(f"cannot measure the cluster: {exc}") from exc


def load_run(session: Session, *, data_dir: Path, cluster_set_id: int) -> RunArrays:
    run = get_cluster_set(session, cluster_set_id=cluster_set_id)
    session.refresh(run)  # the labels version must be the stored one
    sequence = get_sequence(session, sequence_id=run.sequence_id)
    store = sequence_store(data_dir, sequence)
    if run.id is None:
        raise RuntimeError("cluster set without id")
    with storage_errors():
        labels = np.array(store.read(labels_key(run.id, run.labels_version)), dtype=np.int32)
    return RunArrays(run=run, run_id=run.id, store=store, version=run.labels_version, labels=labels)


def read_patch(store: ArrayStore, cluster_set_id: int, version: int) -> npt.NDArray[np.int64]:
    """The ``(index, before, after)`` rows of the edit that made labels ``version``."""
    with storage_errors():
        patch = np.asarray(store.read(labels_patch_key(cluster_set_id, version)), dtype=np.int64)
    if patch.ndim != 2 or patch.shape[1] != 3:
        raise StorageCorrupt(f"labels patch {version} of run {cluster_set_id} is malformed")
    return patch


def commit_change(
    session: Session,
    arrays: RunArrays | None,
    new_labels: npt.NDArray[np.int32] | None,
    write_rows: Callable[[int | None], T],
    *,
    added_rows: int = 0,
) -> T:
    """Commit one review change: the labels (when ``new_labels`` is given), rows and audit event.

    ``write_rows(labels_version)`` makes the row updates and records the audit event; it gets the new
    labels version (None when the labels do not change) and may raise :class:`StaleWrite`. Nothing is
    acknowledged before the commit; a lost race raises Conflict with the stored state.
    """
    written: list[str] = []
    version: int | None = None
    committing = False
    try:
        if arrays is not None and new_labels is not None:
            version = _claim(session, arrays, added_rows)
            patch = _patch(arrays.labels, new_labels)
            with storage_errors():
                for key, array in (
                    (labels_patch_key(arrays.run_id, version), patch),
                    (labels_key(arrays.run_id, version), new_labels.astype(np.int32)),
                ):
                    written.append(key)
                    arrays.store.write(key, array)
        result = write_rows(version)
        committing = True
        session.commit()
    except StaleWrite as exc:
        _discard(arrays, written)
        session.rollback()
        raise stale_conflict(session, exc) from None
    except BaseException:
        if not committing:  # a failed commit may have released the lock: leave the orphan
            _discard(arrays, written)
        session.rollback()
        raise
    if arrays is not None and version is not None and version >= 3:
        arrays.store.delete(labels_key(arrays.run_id, version - 2), missing_ok=True)
    return result


def _claim(session: Session, arrays: RunArrays, added_rows: int) -> int:
    """Take the next labels version of the run (compare-and-set on the version read)."""
    result = session.exec(
        update(ClusterSet)
        .where(
            col(ClusterSet.id) == arrays.run_id, col(ClusterSet.labels_version) == arrays.version
        )
        .values(
            labels_version=arrays.version + 1,
            cluster_count=col(ClusterSet.cluster_count) + added_rows,
        )
    )
    if result.rowcount != 1:
        raise StaleWrite(
            f"the clusters of run {arrays.run_id} were edited by someone else meanwhile "
            f"(labels version {arrays.version} is no longer current)",
            cluster_set_id=arrays.run_id,
        )
    return arrays.version + 1


def _patch(old: npt.NDArray[np.int32], new: npt.NDArray[np.int32]) -> npt.NDArray[np.int64]:
    changed = np.flatnonzero(old != new)
    return np.column_stack([changed, old[changed], new[changed]]).astype(np.int64)


def _discard(arrays: RunArrays | None, keys: list[str]) -> None:
    """Delete files of a failed change (we still hold the run's write lock: nobody else wrote them)."""
    if arrays is None:
        return
    for key in reversed(keys):
        arrays.store.delete(key, missing_ok=True)
