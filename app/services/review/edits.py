"""Drawing, fitting, merging and splitting clusters of a run (the review's geometric edits).

Every edit names the version of each cluster it changes (409 with ``current`` when stale), changes the
run's labels array through :func:`app.services.review.labels.commit_change` (a new labels version,
claimed by compare-and-set), records an undoable audit event, and commits before it returns.

* draw: the new cluster is the map points inside a box (or a rectangle selection of point indices)
  that are not ground and in no other cluster; accepted, source ``manual``.
* fit box: the tightest axis-aligned box of the cluster's points.
* merge: the other cluster's points join the kept one, whose measures are recomputed from its points
  (count, box, DBH with the run's ground); the other is deleted, with a note, and has no points left.
* split: k-means (seeded) on the x-y of the cluster's points; the largest part keeps the row and the
  others become new ``manual`` rows with the cluster's status.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlmodel import Session

from app.models import Box, Cluster, ClusterSource, ClusterStatus, Role, utcnow
from app.models.cluster import box_columns
from app.services import audit
from app.services.errors import Conflict, InvalidInput
from app.services.review.common import (
    Snapshot,
    cas_update,
    change_payload,
    check_version,
    cluster_values,
    current_json,
    get_cluster,
    require_editor,
    snapshot,
)
from app.services.review.labels import RunArrays, commit_change, load_run
from pipeline.cluster.geometry import TreeGeometry
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points

MAX_PARTS = 8
KMEANS_ITERATIONS = 100
MAX_DRAWN_BOX_SIDE_M = 100.0
"""Largest side of a drawn tree box, metres (a 1e308 m box is a mistake, not a tree)."""
MAX_ABS_COORDINATE_M = 1.0e6


def box3d(box: Box) -> Box3D:
    """The pipeline box of an API box; InvalidInput for negative or non-finite values."""
    try:
        return Box3D(box.cx, box.cy, box.cz, box.dx, box.dy, box.dz, box.yaw)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


def draw_cluster(
    session: Session,
    *,
    data_dir: Path,
    cluster_set_id: int,
    box: Box3D,
    actor_id: int | None,
    actor_role: Role | None,
    labels_version: int | None = None,
) -> Cluster:
    """Add a missed tree: the free non-ground map points inside ``box`` (world, yaw allowed). Commits.

    The cluster keeps the drawn box (see :func:`fit_box`). InvalidInput when no point qualifies;
    Conflict when ``labels_version`` (the run's labels version the user saw) is given and stale.
    """
    require_editor(actor_role, "drawing clusters")
    if max(box.dx, box.dy, box.dz) > MAX_DRAWN_BOX_SIDE_M:
        raise InvalidInput(
            f"a drawn box may be at most {MAX_DRAWN_BOX_SIDE_M:g} m on a side, "
            f"got {max(box.dx, box.dy, box.dz):.3g} m"
        )
    if max(abs(box.x), abs(box.y), abs(box.z)) > MAX_ABS_COORDINATE_M:
        raise InvalidInput(f"a drawn box must lie within {MAX_ABS_COORDINATE_M:g} m of the origin")
    arrays = _load_at(session, data_dir, cluster_set_id, labels_version)
    inside = box.contains(arrays.points)
    return _draw(session, arrays, inside, box=box, actor_id=actor_id, how="inside the box")


def draw_cluster_from_points(
    session: Session,
    *,
    data_dir: Path,
    cluster_set_id: int,
    point_indices: Sequence[int] | npt.ArrayLike,
    actor_id: int | None,
    actor_role: Role | None,
    labels_version: int | None = None,
) -> Cluster:
    """Add a missed tree from a rectangle selection (indices into the map). Commits.

    Ground points and points of other clusters are left out; the box is fitted to the rest.
    """
    require_editor(actor_role, "drawing clusters")
    arrays = _load_at(session, data_dir, cluster_set_id, labels_version)
    idx = np.asarray(point_indices)
    n = len(arrays.labels)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise InvalidInput("point_indices must be a non-empty list of map point indices")
    if idx.min() < 0 or idx.max() >= n:
        raise InvalidInput(f"point indices must be in [0, {n - 1}] (the map has {n} points)")
    selected = np.zeros(n, dtype=bool)
    selected[idx] = True
    return _draw(session, arrays, selected, box=None, actor_id=actor_id, how="in the selection")


def _draw(
    session: Session,
    arrays: RunArrays,
    candidates: npt.NDArray[np.bool_],
    *,
    box: Box3D | None,
    actor_id: int | None,
    how: str,
) -> Cluster:
    mask = candidates & ~arrays.ground & (arrays.labels < 0)
    if not np.any(mask):
        raise InvalidInput(
            f"no free points {how}: every map point there is ground or in another cluster"
            if np.any(candidates)
            else f"no map points {how}"
        )
    geometry = arrays.measure(mask)
    label = arrays.next_label(session)
    new_labels = arrays.labels.copy()
    new_labels[mask] = label
    now = utcnow()
    row = Cluster(
        cluster_set_id=arrays.run_id,
        label=label,
        status=ClusterStatus.accepted,
        source=ClusterSource.manual,
        reviewed_by_id=actor_id,
        reviewed_at=now,
        created_at=now,
        **_measured(geometry, box),
    )

    def write(labels_version: int | None) -> None:
        session.add(row)
        session.flush()
        _record(session, "cluster.draw", actor_id, row.id, arrays, labels_version,
                {str(row.id): None}, {str(row.id): snapshot(row)})  # fmt: skip

    commit_change(session, arrays, new_labels, write, added_rows=1)
    session.refresh(row)
    return row


def fit_box(
    session: Session,
    *,
    data_dir: Path,
    cluster_id: int,
    version: int,
    actor_id: int | None,
    actor_role: Role | None,
) -> Cluster:
    """Fit the cluster's box tightly (axis-aligned) to its points. Commits."""
    require_editor(actor_role, "fitting boxes")
    cluster = _editable(session, cluster_id, version)
    arrays = load_run(session, data_dir=data_dir, cluster_set_id=cluster.cluster_set_id)
    mask = arrays.labels == cluster.label
    if not np.any(mask):
        raise InvalidInput(f"cluster {cluster_id} has no points to fit a box to")
    box = axis_aligned_from_points(arrays.points[mask])
    before = snapshot(cluster)
    after = {**before, **box_columns(box), "version": version + 1}

    def write(_labels_version: int | None) -> None:
        cas_update(session, cluster_id=cluster_id, version=version,
                   values=cluster_values(after), actor_id=actor_id)  # fmt: skip
        _record(session, "cluster.fit_box", actor_id, cluster_id, arrays, None,
                {str(cluster_id): before}, {str(cluster_id): after})  # fmt: skip

    commit_change(session, None, None, write)
    session.refresh(cluster)
    return cluster


def merge_clusters(
    session: Session,
    *,
    data_dir: Path,
    keep_id: int,
    keep_version: int,
    other_id: int,
    other_version: int,
    actor_id: int | None,
    actor_role: Role | None,
) -> Cluster:
    """Merge ``other`` into ``keep`` (same run): its points are relabelled, it is deleted. Commits."""
    require_editor(actor_role, "merging clusters")
    if keep_id == other_id:
        raise InvalidInput("cannot merge a cluster with itself")
    keep = _editable(session, keep_id, keep_version)
    other = _editable(session, other_id, other_version)
    if keep.cluster_set_id != other.cluster_set_id:
        raise InvalidInput(f"clusters {keep_id} and {other_id} belong to different runs")
    arrays = load_run(session, data_dir=data_dir, cluster_set_id=keep.cluster_set_id)
    other_mask = arrays.labels == other.label
    if not np.any(other_mask):
        raise InvalidInput(f"cluster {other_id} has no points to merge")
    merged = other_mask | (arrays.labels == keep.label)
    geometry = arrays.measure(merged)
    new_labels = arrays.labels.copy()
    new_labels[other_mask] = keep.label
    keep_before, other_before = snapshot(keep), snapshot(other)
    keep_after = {**keep_before, **_measured(geometry, None), "version": keep_version + 1}
    other_after = {**other_before, "status": str(ClusterStatus.deleted), "point_count": 0,
                   "note": f"merged into cluster {keep_id}", "version": other_version + 1}  # fmt: skip

    def write(labels_version: int | None) -> None:
        for cid, version, after in ((keep_id, keep_version, keep_after),
                                    (other_id, other_version, other_after)):  # fmt: skip
            cas_update(session, cluster_id=cid, version=version,
                       values=cluster_values(after), actor_id=actor_id)  # fmt: skip
        _record(session, "cluster.merge", actor_id, keep_id, arrays, labels_version,
                {str(keep_id): keep_before, str(other_id): other_before},
                {str(keep_id): keep_after, str(other_id): other_after})  # fmt: skip

    commit_change(session, arrays, new_labels, write)
    session.refresh(keep)
    session.refresh(other)
    return keep


def split_cluster(
    session: Session,
    *,
    data_dir: Path,
    cluster_id: int,
    version: int,
    parts: int = 2,
    actor_id: int | None,
    actor_role: Role | None,
    seed: int = 0,
) -> list[Cluster]:
    """Split a cluster (e.g. two trunks joined by foliage) by k-means on x-y. Commits.

    Returns the clusters of the parts, largest first; the first is the original row.
    """
    require_editor(actor_role, "splitting clusters")
    if not 2 <= parts <= MAX_PARTS:
        raise InvalidInput(f"parts must be between 2 and {MAX_PARTS}, got {parts}")
    cluster = _editable(session, cluster_id, version)
    arrays = load_run(session, data_dir=data_dir, cluster_set_id=cluster.cluster_set_id)
    members = np.flatnonzero(arrays.labels == cluster.label)
    if len(members) < parts:
        raise InvalidInput(f"cluster {cluster_id} has {len(members)} points; too few for {parts}")
    assignment = kmeans_xy(arrays.points[members, :2], parts, seed=seed)
    sizes = np.bincount(assignment, minlength=parts)
    if np.any(sizes == 0):
        raise InvalidInput(f"cluster {cluster_id} cannot be split into {parts} parts")
    order = np.argsort(-sizes, kind="stable")
    first_label = arrays.next_label(session)
    labels = [cluster.label] + [first_label + i for i in range(parts - 1)]
    new_labels = arrays.labels.copy()
    geometries: list[TreeGeometry] = []
    for label, part in zip(labels, order, strict=True):
        mask = np.zeros(len(new_labels), dtype=bool)
        mask[members[assignment == part]] = True
        new_labels[mask] = label
        geometries.append(arrays.measure(mask))
    before = snapshot(cluster)
    after = {**before, **_measured(geometries[0], None), "version": version + 1}
    now = utcnow()
    rows = [
        Cluster(
            cluster_set_id=arrays.run_id, label=label, status=cluster.status,
            source=ClusterSource.manual, note=f"split from cluster {cluster_id}",
            reviewed_by_id=actor_id, reviewed_at=now, created_at=now, **_measured(geometry, None),
        )
        for label, geometry in zip(labels[1:], geometries[1:], strict=True)
    ]  # fmt: skip

    def write(labels_version: int | None) -> None:
        cas_update(session, cluster_id=cluster_id, version=version,
                   values=cluster_values(after), actor_id=actor_id, now=now)  # fmt: skip
        session.add_all(rows)
        session.flush()
        befores: dict[str, Snapshot | None] = {str(cluster_id): before}
        afters: dict[str, Snapshot | None] = {str(cluster_id): after}
        for row in rows:
            befores[str(row.id)] = None
            afters[str(row.id)] = snapshot(row)
        _record(session, "cluster.split", actor_id, cluster_id, arrays, labels_version,
                befores, afters)  # fmt: skip

    commit_change(session, arrays, new_labels, write, added_rows=len(rows))
    for row in (cluster, *rows):
        session.refresh(row)
    return [cluster, *rows]


def kmeans_xy(xy: npt.NDArray[np.float64], k: int, *, seed: int = 0) -> npt.NDArray[np.int64]:
    """Part (0..k-1) of each (N, 2) point: Lloyd's k-means with a seeded k-means++ start."""
    pts = np.asarray(xy, dtype=np.float64)
    rng = np.random.default_rng(seed)
    centres = [pts[rng.integers(len(pts))]]
    for _ in range(1, k):
        d2 = np.min([np.sum((pts - c) ** 2, axis=1) for c in centres], axis=0)
        if d2.sum() <= 0:
            raise InvalidInput(f"the points are all in one place; cannot split into {k} parts")
        centres.append(pts[rng.choice(len(pts), p=d2 / d2.sum())])
    centre = np.array(centres)
    assignment = np.full(len(pts), -1, dtype=np.int64)
    for _ in range(KMEANS_ITERATIONS):
        distances = ((pts[:, None, :] - centre[None, :, :]) ** 2).sum(axis=2)
        new = np.argmin(distances, axis=1).astype(np.int64)
        if np.array_equal(new, assignment):
            break
        assignment = new
        for part in range(k):
            if np.any(assignment == part):
                centre[part] = pts[assignment == part].mean(axis=0)
    return assignment


def _load_at(
    session: Session, data_dir: Path, cluster_set_id: int, labels_version: int | None
) -> RunArrays:
    arrays = load_run(session, data_dir=data_dir, cluster_set_id=cluster_set_id)
    if labels_version is not None and labels_version != arrays.version:
        raise Conflict(
            f"the clusters of run {cluster_set_id} changed since you loaded them (labels version "
            f"{labels_version}, now {arrays.version}); reload and try again",
            current={"id": cluster_set_id, "labels_version": arrays.version},
        )
    return arrays


def _editable(session: Session, cluster_id: int, version: int) -> Cluster:
    cluster = get_cluster(session, cluster_id=cluster_id)
    session.refresh(cluster)
    check_version(cluster, version)
    if cluster.status == ClusterStatus.deleted:
        raise Conflict(
            f"cluster {cluster_id} is deleted; restore it first", current=current_json(cluster)
        )
    return cluster


def _measured(geometry: TreeGeometry, box: Box3D | None) -> dict[str, Any]:
    """Row values of measured points (the fitted box unless ``box`` is given)."""
    trunk = geometry.trunk_xy
    return {
        **box_columns(box or geometry.box),
        "point_count": int(geometry.point_count),
        "diameter_m": None if geometry.dbh_m is None else float(geometry.dbh_m),
        "height_m": max(0.0, float(geometry.height_m)),
        "trunk_x_m": None if trunk is None else float(trunk[0]),
        "trunk_y_m": None if trunk is None else float(trunk[1]),
        "base_z_m": float(geometry.base_z_m),
    }


def _record(
    session: Session,
    action: str,
    actor_id: int | None,
    object_id: int | None,
    arrays: RunArrays,
    labels_version: int | None,
    before: dict[str, Snapshot | None],
    after: dict[str, Snapshot | None],
) -> None:
    previous = None if labels_version is None else labels_version - 1
    audit.record(
        session,
        user_id=actor_id,
        action=action,
        object_type="cluster",
        object_id=object_id,
        before=change_payload(arrays.run_id, before, previous),
        after=change_payload(arrays.run_id, after, labels_version),
    )
