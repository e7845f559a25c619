"""Review decisions on clusters, with optimistic concurrency and an audit trail.

Each action names the version of the cluster the reviewer saw; a stale version is refused with the
current state (409), so two annotators never overwrite each other silently.

==========  ======================================  ==========================
action      from                                    to
==========  ======================================  ==========================
accept      proposed                                accepted
promote     candidate                               accepted
delete      proposed, accepted, candidate           deleted
restore     accepted, deleted                       proposed (or candidate when smaller than the run's
                                                    ``min_cluster_points``)
==========  ======================================  ==========================
"""

from __future__ import annotations

from enum import StrEnum

from sqlalchemy import update
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterPublic, ClusterSet, ClusterStatus, Role, utcnow
from app.services import audit
from app.services.errors import Conflict, NotFound, PermissionDenied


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


def public(cluster: Cluster) -> ClusterPublic:
    return ClusterPublic.model_validate(cluster, update={"box": cluster.box})


def get_cluster(session: Session, *, cluster_id: int) -> Cluster:
    cluster = session.get(Cluster, cluster_id)
    if cluster is None:
        raise NotFound(f"cluster {cluster_id} not found")
    return cluster


def _target(cluster: Cluster, action: ReviewAction, session: Session) -> ClusterStatus:
    if action in (ReviewAction.accept, ReviewAction.promote):
        return ClusterStatus.accepted
    if action == ReviewAction.delete:
        return ClusterStatus.deleted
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
    if actor_role is not None and not actor_role.at_least(Role.annotator):
        raise PermissionDenied("reviewing clusters needs the annotator role")
    cluster = get_cluster(session, cluster_id=cluster_id)
    current = public(cluster).model_dump(mode="json")
    if cluster.version != version:
        raise Conflict(
            f"cluster {cluster_id} changed since you loaded it (version {version}, now "
            f"{cluster.version}); reload and try again",
            current=current,
        )
    action = ReviewAction(action)
    if cluster.status not in _ALLOWED_FROM[action]:
        raise Conflict(f"cannot {action} a cluster that is {cluster.status}", current=current)
    before = {"status": str(cluster.status), "version": cluster.version}
    new_status = _target(cluster, action, session)
    # Conditional update on the version: a concurrent writer between our read and write loses.
    now = utcnow()
    result = session.exec(
        update(Cluster)
        .where(col(Cluster.id) == cluster_id, col(Cluster.version) == version)
        .values(
            status=new_status,
            version=version + 1,
            reviewed_by_id=actor_id,
            reviewed_at=now,
        )
    )
    if result.rowcount != 1:
        session.rollback()
        fresh = get_cluster(session, cluster_id=cluster_id)
        session.refresh(fresh)
        raise Conflict(
            f"cluster {cluster_id} changed while saving; reload and try again",
            current=public(fresh).model_dump(mode="json"),
        )
    audit.record(
        session,
        user_id=actor_id,
        action=f"cluster.{action}",
        object_type="cluster",
        object_id=cluster_id,
        before=before,
        after={"status": str(new_status), "version": version + 1},
    )
    session.commit()
    session.refresh(cluster)
    return cluster


def accept_all_proposed(session: Session, *, cluster_set_id: int, actor_id: int | None) -> int:
    """Accept every proposed cluster of a run (unattended review for scripts). Commits."""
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
