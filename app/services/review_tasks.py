"""Review tasks: leads assign sequences (or regions, or clusters) to annotators; annotators see theirs.

Roles: leads and admins create, list every task, reopen and delete; annotators and viewers see and
complete only their own tasks. ``actor_role=None`` is a trusted caller (the command line). Counts
come from :mod:`app.services.review.progress`; who decided on a cluster is its ``reviewed_by_id``
(and, in full, the audit log).
"""

from __future__ import annotations

from datetime import UTC, date, datetime

from sqlmodel import Session, col, select

from app.models import (
    ClusterStatus,
    ReviewTask,
    ReviewTaskCreate,
    ReviewTaskPublic,
    Role,
    TaskProgress,
    TaskRegion,
    TaskReviewer,
    TaskScope,
    TaskStatus,
    User,
    utcnow,
)
from app.services import audit
from app.services.clustering import latest_cluster_set, list_clusters
from app.services.errors import Conflict, InvalidInput, NotFound, PermissionDenied
from app.services.review.common import StaleWrite, cas_update, snapshot, stale_conflict
from app.services.review.progress import count_review, task_clusters, task_counts
from app.services.sequences import get_sequence
from app.services.users import get_user, get_user_by_name


def _is_lead(actor_role: Role | None) -> bool:
    return actor_role is None or Role(actor_role).at_least(Role.lead)


def _require_lead(actor_role: Role | None, what: str) -> None:
    if not _is_lead(actor_role):
        raise PermissionDenied(f"{what} needs the lead role (you are {actor_role})")


def _assignee(session: Session, username: str) -> User:
    user = get_user_by_name(session, username=username)
    if user is None:
        raise InvalidInput(f"no user named {username!r}")
    if not user.is_active:
        raise InvalidInput(f"user {username!r} is deactivated")
    if not Role(user.role).at_least(Role.annotator):
        raise InvalidInput(
            f"user {username!r} is a {user.role}; review tasks go to annotators (or above)"
        )
    return user


def _check_region(region: TaskRegion) -> None:
    if not (region.x_min_m < region.x_max_m and region.y_min_m < region.y_max_m):
        raise InvalidInput("region: x_min_m must be below x_max_m and y_min_m below y_max_m")


def _check_cluster_ids(session: Session, *, sequence_id: int, ids: list[int]) -> None:
    run = latest_cluster_set(session, sequence_id=sequence_id)
    if run is None or run.id is None:
        raise InvalidInput("the sequence has no clustering run, so it has no clusters to assign")
    known = {c.id for c in list_clusters(session, cluster_set_id=run.id) if c.point_count > 0}
    unknown = sorted(set(ids) - known)
    if unknown:
        shown = ", ".join(str(i) for i in unknown[:10])
        raise InvalidInput(f"cluster ids not in the latest clustering run {run.id}: {shown}")


def create_task(
    session: Session, *, data: ReviewTaskCreate, actor_id: int | None, actor_role: Role | None
) -> ReviewTask:
    """Assign a review (leads). ``region`` or ``cluster_ids`` narrow it, not both. Commits."""
    _require_lead(actor_role, "assigning reviews")
    sequence = get_sequence(session, sequence_id=data.sequence_id)
    assignee = _assignee(session, data.assignee)
    if data.region is not None and data.cluster_ids is not None:
        raise InvalidInput("give a region or a list of cluster ids, not both")
    task = ReviewTask(
        sequence_id=data.sequence_id,
        assignee_id=assignee.id or 0,
        assigned_by_id=actor_id,
        due_date=data.due_date,
        note=data.note,
    )
    if data.region is not None:
        _check_region(data.region)
        task.scope = TaskScope.region
        task.region_x_min_m, task.region_y_min_m = data.region.x_min_m, data.region.y_min_m
        task.region_x_max_m, task.region_y_max_m = data.region.x_max_m, data.region.y_max_m
    elif data.cluster_ids is not None:
        ids = sorted(set(data.cluster_ids))
        _check_cluster_ids(session, sequence_id=data.sequence_id, ids=ids)
        task.scope = TaskScope.clusters
        task.cluster_ids = ids
    session.add(task)
    session.flush()
    audit.record(
        session,
        user_id=actor_id,
        action="task.assign",
        object_type="review_task",
        object_id=task.id,
        after={
            "sequence": sequence.name,
            "assignee": assignee.username,
            "scope": str(task.scope),
            "due_date": None if task.due_date is None else task.due_date.isoformat(),
        },
    )
    session.commit()
    session.refresh(task)
    return task


def list_tasks(
    session: Session,
    *,
    actor_id: int | None,
    actor_role: Role | None,
    username: str | None = None,
    status: TaskStatus | None = None,
) -> list[ReviewTask]:
    """Tasks, open ones first by due date. Below the lead role: only the actor's own."""
    query = select(ReviewTask)
    if not _is_lead(actor_role):
        me = get_user(session, user_id=actor_id or 0)
        if username is not None and username != me.username:
            raise PermissionDenied("annotators see only their own review tasks")
        query = query.where(ReviewTask.assignee_id == me.id)
    elif username is not None:
        user = get_user_by_name(session, username=username)
        if user is None:
            raise NotFound(f"no user named {username!r}")
        query = query.where(ReviewTask.assignee_id == user.id)
    if status is not None:
        query = query.where(ReviewTask.status == status)
    tasks = list(session.exec(query.order_by(col(ReviewTask.id))).all())
    return sorted(tasks, key=lambda t: (t.status != TaskStatus.open, t.due_date or date.max))


def get_task(
    session: Session, *, task_id: int, actor_id: int | None, actor_role: Role | None
) -> ReviewTask:
    """One task; below the lead role only one's own (PermissionDenied otherwise)."""
    task = session.get(ReviewTask, task_id)
    if task is None:
        raise NotFound(f"review task {task_id} not found")
    if not _is_lead(actor_role) and task.assignee_id != actor_id:
        raise PermissionDenied(f"review task {task_id} is assigned to someone else")
    return task


def complete_task(
    session: Session, *, task_id: int, actor_id: int | None, actor_role: Role | None
) -> ReviewTask:
    """Mark a task done (its assignee or a lead); Conflict while clusters remain. Commits."""
    task = get_task(session, task_id=task_id, actor_id=actor_id, actor_role=actor_role)
    if task.status == TaskStatus.done:
        return task
    counts = task_counts(session, task=task)
    if counts.remaining:
        raise Conflict(f"review task {task_id}: {counts.text}; review them first")
    task.status = TaskStatus.done
    task.completed_at = utcnow()
    session.add(task)
    audit.record(
        session,
        user_id=actor_id,
        action="task.complete",
        object_type="review_task",
        object_id=task.id,
        after={"round": task.round, "reviewed": counts.reviewed},
    )
    session.commit()
    session.refresh(task)
    return task


def reopen_task(
    session: Session, *, task_id: int, actor_id: int | None, actor_role: Role | None
) -> ReviewTask:
    """Send a task back for another review (leads). Commits.

    Its accepted and deleted clusters go back to proposed (a deleted candidate back to candidate),
    so each is decided on again; the sequence's review is no longer complete; the task is open again
    with ``round`` + 1. The audit event ``task.reopen`` keeps every cluster's decision before.
    """
    _require_lead(actor_role, "sending a review back")
    task = get_task(session, task_id=task_id, actor_id=actor_id, actor_role=actor_role)
    sequence = get_sequence(session, sequence_id=task.sequence_id)
    now = utcnow()
    before: dict[str, object] = {}
    try:
        for cluster in task_clusters(session, task=task):
            if cluster.status not in (ClusterStatus.accepted, ClusterStatus.deleted):
                continue
            back = ClusterStatus.proposed
            if (
                cluster.status == ClusterStatus.deleted
                and cluster.run_status == ClusterStatus.candidate
            ):
                back = ClusterStatus.candidate
            before[str(cluster.id)] = snapshot(cluster)
            cas_update(
                session,
                cluster_id=cluster.id or 0,
                version=cluster.version,
                values={"status": back},
                actor_id=actor_id,
                now=now,
            )
    except StaleWrite as exc:
        session.rollback()
        raise stale_conflict(session, exc) from None
    previous = {"status": str(task.status), "round": task.round}
    task.status = TaskStatus.open
    task.round += 1
    task.reopened_at = now
    task.completed_at = None
    sequence.review_complete = False
    sequence.updated_at = now
    session.add_all([task, sequence])
    audit.record(
        session,
        user_id=actor_id,
        action="task.reopen",
        object_type="review_task",
        object_id=task.id,
        before={**previous, "clusters": before},
        after={"status": str(task.status), "round": task.round, "clusters_reopened": len(before)},
    )
    session.commit()
    session.refresh(task)
    return task


def delete_task(
    session: Session, *, task_id: int, actor_id: int | None, actor_role: Role | None
) -> None:
    """Remove an assignment (leads); the clusters' decisions stay. Commits."""
    _require_lead(actor_role, "removing a review task")
    task = get_task(session, task_id=task_id, actor_id=actor_id, actor_role=actor_role)
    audit.record(
        session,
        user_id=actor_id,
        action="task.delete",
        object_type="review_task",
        object_id=task.id,
        before={"sequence_id": task.sequence_id, "assignee_id": task.assignee_id},
    )
    session.delete(task)
    session.commit()


def task_public(
    session: Session, *, task: ReviewTask, today: date | None = None
) -> ReviewTaskPublic:
    """The task as the API and the dashboard show it: progress, reviewers, the review link."""
    sequence = get_sequence(session, sequence_id=task.sequence_id)
    clusters = task_clusters(session, task=task)
    counts = count_review((c.status, 1) for c in clusters)
    names: dict[int | None, str | None] = {None: None}
    by_reviewer: dict[int | None, int] = {}
    for c in clusters:
        if c.status in (ClusterStatus.accepted, ClusterStatus.deleted):
            by_reviewer[c.reviewed_by_id] = by_reviewer.get(c.reviewed_by_id, 0) + 1

    def name(user_id: int | None) -> str | None:
        if user_id not in names:
            try:
                names[user_id] = get_user(session, user_id=user_id or 0).username
            except NotFound:
                names[user_id] = f"user {user_id}"
        return names[user_id]

    region = None
    if task.scope == TaskScope.region:
        region = TaskRegion(
            x_min_m=task.region_x_min_m or 0.0,
            y_min_m=task.region_y_min_m or 0.0,
            x_max_m=task.region_x_max_m or 0.0,
            y_max_m=task.region_y_max_m or 0.0,
        )
    today = today or datetime.now(UTC).date()
    return ReviewTaskPublic(
        id=task.id or 0,
        sequence_id=task.sequence_id,
        sequence_name=sequence.name,
        assignee=name(task.assignee_id) or "",
        assigned_by=name(task.assigned_by_id),
        scope=task.scope,
        region=region,
        cluster_ids=list(task.cluster_ids),
        due_date=task.due_date,
        note=task.note,
        status=task.status,
        round=task.round,
        overdue=task.status == TaskStatus.open
        and task.due_date is not None
        and task.due_date < today,
        created_at=task.created_at,
        reopened_at=task.reopened_at,
        completed_at=task.completed_at,
        progress=TaskProgress(
            total=counts.total,
            reviewed=counts.reviewed,
            remaining=counts.remaining,
            candidate=counts.candidate,
            text=counts.text,
        ),
        reviewers=[
            TaskReviewer(username=name(uid) if uid is not None else "script", clusters=n)
            for uid, n in sorted(by_reviewer.items(), key=lambda kv: -kv[1])
        ],
        review_url=f"/sequences/{task.sequence_id}/review",
    )
