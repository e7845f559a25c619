"""Pieces shared by the review services: permissions, the public shape, cluster snapshots.

Every review event in the audit log stores, for each cluster it touched, a *snapshot* of the
cluster's reviewable state before and after (``None`` before: the event created the row), so that it
can be inverted later (:mod:`app.services.review.history`)::

    {"cluster_set_id": 3, "labels_version": 5, "clusters": {"12": {"status": "accepted", ...}}}

``labels_version`` is present only when the event changed point labels; the change itself is stored
as a patch in the array store (:func:`app.services.storage.labels_patch_key`).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import update
from sqlmodel import Session, col

from app.models import Cluster, ClusterPublic, ClusterSet, ClusterStatus, Role, utcnow
from app.services.errors import Conflict, NotFound, PermissionDenied

UNDO_ACTION = "review.undo"
REDO_ACTION = "review.redo"
EDIT_ACTIONS = (
    "cluster.accept",
    "cluster.delete",
    "cluster.restore",
    "cluster.promote",
    "cluster.draw",
    "cluster.fit_box",
    "cluster.merge",
    "cluster.split",
)
"""Audit actions that a user can undo (and then redo)."""

STATE_FIELDS = (
    "status",
    "point_count",
    "box_cx",
    "box_cy",
    "box_cz",
    "box_dx",
    "box_dy",
    "box_dz",
    "box_yaw",
    "diameter_m",
    "height_m",
    "trunk_x_m",
    "trunk_y_m",
    "base_z_m",
    "note",
)
"""The reviewable state of a cluster: what an edit changes and an undo puts back.

``version``, ``reviewed_by_id`` and ``reviewed_at`` are not part of it: every change, an undo too,
bumps the version and records who made it and when (so labels made before an undo count as stale).
"""

Snapshot = dict[str, Any]


class StaleWrite(Exception):
    """A compare-and-set update lost its race (raised inside a transaction, then rolled back)."""

    def __init__(
        self, detail: str, *, cluster_id: int | None = None, cluster_set_id: int | None = None
    ) -> None:
        super().__init__(detail)
        self.detail = detail
        self.cluster_id = cluster_id
        self.cluster_set_id = cluster_set_id


def require_editor(actor_role: Role | None, what: str = "reviewing clusters") -> None:
    """Raise PermissionDenied below the annotator role (``None``: a trusted caller, e.g. the CLI)."""
    if actor_role is not None and not Role(actor_role).at_least(Role.annotator):
        raise PermissionDenied(f"{what} needs the annotator role (you are {actor_role})")


def public(cluster: Cluster) -> ClusterPublic:
    return ClusterPublic.model_validate(cluster, update={"box": cluster.box})


def current_json(cluster: Cluster) -> dict[str, Any]:
    return public(cluster).model_dump(mode="json")


def get_cluster(session: Session, *, cluster_id: int) -> Cluster:
    cluster = session.get(Cluster, cluster_id)
    if cluster is None:
        raise NotFound(f"cluster {cluster_id} not found")
    return cluster


def check_version(cluster: Cluster, version: int) -> None:
    """Conflict (with the stored cluster as ``current``) unless ``version`` is the stored one."""
    if cluster.version != version:
        raise Conflict(
            f"cluster {cluster.id} changed since you loaded it (version {version}, now "
            f"{cluster.version}); reload and try again",
            current=current_json(cluster),
        )


def snapshot(cluster: Cluster) -> Snapshot:
    """The cluster's reviewable state plus its version, as JSON data."""
    state: Snapshot = {name: getattr(cluster, name) for name in STATE_FIELDS}
    state["status"] = str(cluster.status)
    state["version"] = cluster.version
    return state


def same_state(cluster: Cluster, state: Snapshot) -> bool:
    """True when the cluster's reviewable state equals ``state`` (versions aside)."""
    mine = snapshot(cluster)
    return all(mine[name] == state.get(name) for name in STATE_FIELDS)


def cluster_values(state: Snapshot) -> dict[str, Any]:
    """Column values for an UPDATE that puts ``state`` back."""
    values = {name: state[name] for name in STATE_FIELDS}
    values["status"] = ClusterStatus(values["status"])
    return values


def void_state(cluster: Cluster, note: str) -> Snapshot:
    """The state of a row whose creation was undone: deleted, without points of its own."""
    state = snapshot(cluster)
    state.update(status=str(ClusterStatus.deleted), point_count=0, note=note)
    return state


def cas_update(
    session: Session,
    *,
    cluster_id: int,
    version: int,
    values: dict[str, Any],
    actor_id: int | None,
    now: datetime | None = None,
) -> int:
    """``UPDATE cluster ... WHERE id = :id AND version = :version``, bumping the version.

    Returns the new version; raises :class:`StaleWrite` when another writer got there first.
    """
    result = session.exec(
        update(Cluster)
        .where(col(Cluster.id) == cluster_id, col(Cluster.version) == version)
        .values(
            **values,
            version=version + 1,
            reviewed_by_id=actor_id,
            reviewed_at=now or utcnow(),
        )
    )
    if result.rowcount != 1:
        raise StaleWrite(f"cluster {cluster_id} changed while saving", cluster_id=cluster_id)
    return version + 1


def stale_conflict(session: Session, exc: StaleWrite) -> Conflict:
    """The Conflict for a lost race, with the stored state (call after the rollback)."""
    if exc.cluster_id is None:
        run = session.get(ClusterSet, exc.cluster_set_id) if exc.cluster_set_id else None
        if run is not None:
            session.refresh(run)
        current = None if run is None else {"id": run.id, "labels_version": run.labels_version}
        return Conflict(f"{exc.detail}; reload and try again", current=current)
    fresh = get_cluster(session, cluster_id=exc.cluster_id)
    session.refresh(fresh)
    return Conflict(f"{exc.detail}; reload and try again", current=current_json(fresh))


def change_payload(
    run_id: int, clusters: dict[str, Snapshot | None], labels_version: int | None
) -> dict[str, Any]:
    """The ``before`` or ``after`` of a review event."""
    payload: dict[str, Any] = {"cluster_set_id": run_id, "clusters": clusters}
    if labels_version is not None:
        payload["labels_version"] = labels_version
    return payload
