"""Review decisions on clusters, with optimistic concurrency and an audit trail.

Each action names the version of the cluster the reviewer saw; a stale version is refused with the
current state (409), so two annotators never overwrite each other silently.

==========  ======================================  ==========================
action      from                                    to
==========  ======================================  ==========================
accept      proposed                                accepted
promote     candidate                               accepted
delete      proposed, accepted, candidate           deleted
restore     accepted, deleted                       what the clustering run made of it
                                                    (``Cluster.run_status``: proposed or candidate)
==========  ======================================  ==========================

A cluster without a ``run_status`` (drawn or split by hand, or stored before it was recorded) is
restored as a candidate when it is smaller than the run's ``min_cluster_points``, else as proposed.

A cluster without points of its own (merged into another, or a drawing that was undone) cannot be
restored; undo the merge instead.
"""

from __future__ import annotations

from enum import StrEnum

from sqlmodel import Session, select

from app.models import Cluster, ClusterSet, ClusterStatus, Role, utcnow
from app.services import audit
from app.services.errors import Conflict
from app.services.review.common import (
    cas_update,
    check_version,
    cluster_values,
    current_json,
    get_cluster,
    require_editor,
    snapshot,
)
from app.services.review.labels import commit_change


class ReviewAction(StrEnum):
    accept = "accept"
    delete = "delete"
    restore = "restore"
    promote = "promote"


_ALLOWED_FROM: dict[ReviewAction, tuple[ClusterStatus, ...]] = {
    ReviewAction.accept: (ClusterStatus.proposed,),
    ReviewAction.promote: (ClusterStatus.candidate,),
    ReviewAction.delete: (ClusterStatus.proposed, ClusterStatus.accepted, ClusterStatus.candidate),
    ReviewAction.restore: (ClusterStatus.accepted, ClusterStatus.deleted),
}


def _target(cluster: Cluster, action: ReviewAction, session: Session) -> ClusterStatus:
    if action in (ReviewAction.accept, ReviewAction.promote):
        return ClusterStatus.accepted
    if action == ReviewAction.delete:
        return ClusterStatus.deleted
    if cluster.run_status is not None:
        return cluster.run_status
    run = session.get(ClusterSet, cluster.cluster_set_id)
    threshold = int((run.params if run else {}).get("min_cluster_points", 0))
    return ClusterStatus.candidate if cluster.point_count < threshold else ClusterStatus.proposed


def apply_action(
    session: Session,
    *,
    cluster_id: int,
    action: ReviewAction,
    version: int,
    actor_id: int | None,
    actor_role: Role | None,
) -> Cluster:
    """Apply one review action. Commits.

    Raises
    ------
    PermissionDenied
        The actor is below the annotator role.
    Conflict
        ``version`` is stale (``current`` holds the cluster as stored), or the action does not apply
        to the cluster's status.
    """
    require_editor(actor_role)
    cluster = get_cluster(session, cluster_id=cluster_id)
    session.refresh(cluster)
    check_version(cluster, version)
    action = ReviewAction(action)
    if cluster.status not in _ALLOWED_FROM[action]:
        raise Conflict(
            f"cannot {action} a cluster that is {cluster.status}", current=current_json(cluster)
        )
    if action == ReviewAction.restore and cluster.point_count == 0:
        raise Conflict(
            f"cluster {cluster_id} has no points of its own ({cluster.note or 'merged away'}); "
            "undo the edit that emptied it instead",
            current=current_json(cluster),
        )
    before = snapshot(cluster)
    after = {**before, "status": str(_target(cluster, action, session)), "version": version + 1}

    def write(_labels_version: int | None) -> None:
        cas_update(
            session,
            cluster_id=cluster_id,
            version=version,
            values=cluster_values(after),
            actor_id=actor_id,
        )
        audit.record(
            session,
            user_id=actor_id,
            action=f"cluster.{action}",
            object_type="cluster",
            object_id=cluster_id,
            before={
                "cluster_set_id": cluster.cluster_set_id,
                "clusters": {str(cluster_id): before},
            },
            after={"cluster_set_id": cluster.cluster_set_id, "clusters": {str(cluster_id): after}},
        )

    commit_change(session, None, None, write)
    session.refresh(cluster)
    return cluster


def accept_all_proposed(session: Session, *, cluster_set_id: int, actor_id: int | None) -> int:
    """Accept every proposed cluster of a run (unattended review for scripts). Commits.

    Not undoable: it is one event for the whole run, made by scripts.
    """
    rows = session.exec(
        select(Cluster).where(
            Cluster.cluster_set_id == cluster_set_id, Cluster.status == ClusterStatus.proposed
        )
    ).all()
    now = utcnow()
    for row in rows:
        row.status = ClusterStatus.accepted
        row.version += 1
        row.reviewed_by_id = actor_id
        row.reviewed_at = now
        session.add(row)
    audit.record(
        session,
        user_id=actor_id,
        action="clusterset.accept_proposed",
        object_type="cluster_set",
        object_id=cluster_set_id,
        after={"accepted": len(rows)},
    )
    session.commit()
    return len(rows)
