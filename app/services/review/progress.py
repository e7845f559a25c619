"""Review counts (the one place they are computed), and marking a sequence's review complete.

Every count the product shows (the demo's "N clusters to review", the dashboard's sequence and task
rows, the review panel's totals, the warning of labels and export) comes from :func:`count_review`
over the latest clustering run's clusters with points of their own, and says it with
:func:`count_text`:

* ``total`` = proposed + accepted + deleted: the clusters someone has to decide on;
* ``reviewed`` = accepted + deleted; ``remaining`` = proposed;
* ``candidate``: small clusters the run did not propose as trees. They are not counted in ``total``;
  Promote makes one proposed-then-accepted, Delete discards it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from sqlalchemy import ColumnElement, and_
from sqlmodel import Session, col, func, select

from app.models import Cluster, ClusterStatus, ReviewProgress, Role, Sequence, utcnow
from app.models.review_task import ReviewTask, TaskScope, TaskStatus
from app.services import audit
from app.services.clustering import latest_cluster_set
from app.services.errors import Conflict, InvalidInput
from app.services.review.common import require_editor
from app.services.sequences import get_sequence

CANDIDATE_NOTE = "small clusters not proposed as trees, not counted; Promote one to review it"


@dataclass(frozen=True)
class ReviewCounts:
    """Cluster counts by status (clusters with points of their own)."""

    proposed: int = 0
    accepted: int = 0
    deleted: int = 0
    candidate: int = 0

    @property
    def reviewed(self) -> int:
        return self.accepted + self.deleted

    @property
    def remaining(self) -> int:
        return self.proposed

    @property
    def total(self) -> int:
        return self.proposed + self.accepted + self.deleted

    @property
    def text(self) -> str:
        return count_text(total=self.total, remaining=self.remaining, candidate=self.candidate)


def count_review(statuses: Iterable[tuple[ClusterStatus | str, int]]) -> ReviewCounts:
    """Counts from ``(status, number of clusters)`` pairs (a status may repeat)."""
    counts = dict.fromkeys(ClusterStatus, 0)
    for status, n in statuses:
        counts[ClusterStatus(status)] += int(n)
    return ReviewCounts(**{status.value: n for status, n in counts.items()})


def count_text(*, total: int, remaining: int, candidate: int) -> str:
    """``"6 of 14 clusters not reviewed (plus 6 candidates: ...)"``, or ``"all 14 clusters ..."``."""
    noun = "cluster" if total == 1 else "clusters"
    if total == 0:
        text = "no clusters to review"
    elif remaining == 0:
        text = f"all {total} {noun} reviewed" if total > 1 else "the 1 cluster is reviewed"
    else:
        text = f"{remaining} of {total} {noun} not reviewed"
    if candidate:
        plural = "candidate" if candidate == 1 else "candidates"
        text += f" (plus {candidate} {plural}: {CANDIDATE_NOTE})"
    return text


def _in_run(run_id: int) -> ColumnElement[bool]:
    return and_(col(Cluster.cluster_set_id) == run_id, col(Cluster.point_count) > 0)


def review_progress(session: Session, *, sequence_id: int) -> ReviewProgress:
    """Counts by status of the latest run (see the module docstring), with ``summary``.

    Clusters without points of their own (merged into another, or drawings that were undone) are not
    counted: the view does not show them either.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    run = latest_cluster_set(session, sequence_id=sequence_id)
    progress = ReviewProgress(
        sequence_id=sequence_id,
        cluster_set_id=None if run is None else run.id,
        review_complete=sequence.review_complete,
    )
    if run is None or run.id is None:
        return progress
    rows = session.exec(
        select(Cluster.status, func.count()).where(_in_run(run.id)).group_by(Cluster.status)
    ).all()
    counts = count_review(rows)
    for status in ClusterStatus:
        setattr(progress, status.value, getattr(counts, status.value))
    progress.reviewed = counts.reviewed
    progress.remaining = counts.remaining
    progress.total = counts.total
    progress.summary = counts.text
    return progress


def task_clusters(session: Session, *, task: ReviewTask) -> list[Cluster]:
    """The clusters of the sequence's latest run that ``task`` covers (with points of their own).

    A ``clusters`` task lists ids of the run it was made on; a later run's cluster that carries
    one of them over (``carried_from_id``) counts in its place.
    """
    run = latest_cluster_set(session, sequence_id=task.sequence_id)
    if run is None or run.id is None:
        return []
    query = select(Cluster).where(_in_run(run.id))
    if task.scope == TaskScope.region:
        query = query.where(
            col(Cluster.box_cx) >= task.region_x_min_m,
            col(Cluster.box_cx) <= task.region_x_max_m,
            col(Cluster.box_cy) >= task.region_y_min_m,
            col(Cluster.box_cy) <= task.region_y_max_m,
        )
    elif task.scope == TaskScope.clusters:
        ids = list(task.cluster_ids)
        query = query.where(col(Cluster.id).in_(ids) | col(Cluster.carried_from_id).in_(ids))
    return list(session.exec(query.order_by(col(Cluster.id))).all())


def task_counts(session: Session, *, task: ReviewTask) -> ReviewCounts:
    clusters = task_clusters(session, task=task)
    return count_review((c.status, 1) for c in clusters)


def review_shortfall(session: Session, *, sequence: Sequence) -> str | None:
    """Why the review of ``sequence`` is not finished, in one sentence; None when it is.

    Finished: no proposed cluster left and the review marked complete.
    """
    progress = review_progress(session, sequence_id=sequence.id or 0)
    if progress.cluster_set_id is None:
        return f"{sequence.name!r} has no clustering run"
    if progress.remaining:
        return f"review of {sequence.name!r} is incomplete: {progress.summary}"
    if not sequence.review_complete:
        return (
            f"review of {sequence.name!r} is not marked complete ({progress.summary}); "
            "mark it complete in the review view"
        )
    return None


def check_review(session: Session, *, sequence: Sequence, require: bool) -> str | None:
    """The shortfall as a warning, or (``require``) InvalidInput naming it: for labels and export."""
    shortfall = review_shortfall(session, sequence=sequence)
    if shortfall is not None and require:
        raise InvalidInput(f"{shortfall}; refused because the review is required")
    return shortfall


def set_review_complete(
    session: Session,
    *,
    sequence_id: int,
    complete: bool,
    actor_id: int | None,
    actor_role: Role | None = None,
    force: bool = False,
) -> Sequence:
    """Mark (or unmark) a sequence's review complete (annotators and above). Commits.

    Completing is refused (Conflict, with the progress as ``current``) while proposed clusters of the
    latest run remain, unless ``force``. Completing also closes the sequence's open review tasks
    that have nothing left to review.
    """
    require_editor(actor_role, "marking a review complete")
    sequence = get_sequence(session, sequence_id=sequence_id)
    progress = review_progress(session, sequence_id=sequence_id)
    if complete and progress.remaining and not force:
        raise Conflict(
            f"{progress.summary} in {sequence.name!r}; review them first or force it",
            current=progress.model_dump(mode="json"),
        )
    before = {"review_complete": sequence.review_complete}
    sequence.review_complete = complete
    sequence.updated_at = utcnow()
    session.add(sequence)
    closed: list[int] = []
    if complete:
        closed = _close_finished_tasks(session, sequence_id=sequence_id)
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.review_complete",
        object_type="sequence",
        object_id=sequence_id,
        before=before,
        after={
            "review_complete": complete,
            "forced": bool(complete and force and progress.remaining),
            "remaining": progress.remaining,
            "tasks_closed": closed,
        },
    )
    session.commit()
    session.refresh(sequence)
    return sequence


def _close_finished_tasks(session: Session, *, sequence_id: int) -> list[int]:
    """Mark the sequence's open tasks without remaining clusters done (the caller commits)."""
    tasks = session.exec(
        select(ReviewTask).where(
            ReviewTask.sequence_id == sequence_id, ReviewTask.status == TaskStatus.open
        )
    ).all()
    closed = []
    now = utcnow()
    for task in tasks:
        if task_counts(session, task=task).remaining == 0:
            task.status = TaskStatus.done
            task.completed_at = now
            session.add(task)
            closed.append(task.id or 0)
    return closed
