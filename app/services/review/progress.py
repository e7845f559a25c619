"""Review progress of a sequence, and marking its review complete."""

from __future__ import annotations

from sqlmodel import Session, col, func, select

from app.models import Cluster, ClusterStatus, ReviewProgress, Role, Sequence, utcnow
from app.services import audit
from app.services.clustering import latest_cluster_set
from app.services.errors import Conflict
from app.services.review.common import require_editor
from app.services.sequences import get_sequence


def review_progress(session: Session, *, sequence_id: int) -> ReviewProgress:
    """Counts by status of the latest run; ``reviewed`` = accepted + deleted, ``remaining`` = proposed.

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
    if run is None:
        return progress
    rows = session.exec(
        select(Cluster.status, func.count())
        .where(Cluster.cluster_set_id == run.id, col(Cluster.point_count) > 0)
        .group_by(Cluster.status)
    ).all()
    counts = {ClusterStatus(status): int(n) for status, n in rows}
    for status in ClusterStatus:
        setattr(progress, status.value, counts.get(status, 0))
    progress.reviewed = progress.accepted + progress.deleted
    progress.remaining = progress.proposed
    return progress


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
    latest run remain, unless ``force``.
    """
    require_editor(actor_role, "marking a review complete")
    sequence = get_sequence(session, sequence_id=sequence_id)
    progress = review_progress(session, sequence_id=sequence_id)
    if complete and progress.remaining and not force:
        raise Conflict(
            f"{progress.remaining} proposed cluster(s) of {sequence.name!r} are not reviewed yet; "
            "review them first or force it",
            current=progress.model_dump(mode="json"),
        )
    before = {"review_complete": sequence.review_complete}
    sequence.review_complete = complete
    sequence.updated_at = utcnow()
    session.add(sequence)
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
        },
    )
    session.commit()
    session.refresh(sequence)
    return sequence
