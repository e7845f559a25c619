"""Job rows: enqueue, cancel, and the worker side (atomic claim, heartbeat, finish, re-queue).

Every worker-side write is guarded by ``worker_id`` and ``status = running`` so that a worker whose job
was taken away (stale heartbeat, re-queued) can no longer change it. :func:`fence` extends the guard
to a stage's own results: it checks, inside the transaction that commits them, that the job row still
belongs to this attempt (``attempts``), and locks the row until the commit.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import update
from sqlmodel import Session, col, select

from app.models import Job, JobStatus, Role, Sequence, utcnow
from app.services import audit
from app.services.errors import Conflict, DomainError, NotFound, PermissionDenied
from app.services.job_kinds import get_kind

CLAIM_RETRIES = 20


def enqueue(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any] | None,
    actor_id: int | None,
    actor_role: Role | None = None,
    sequence_id: int | None = None,
    max_attempts: int = 3,
) -> Job:
    """Validate and queue a job. ``actor_role`` (when given) must meet the kind's role. Commits."""
    spec = get_kind(kind)
    if actor_role is not None and not actor_role.at_least(spec.required_role):
        raise PermissionDenied(f"launching {kind!r} jobs needs the {spec.required_role} role")
    if sequence_id is not None and session.get(Sequence, sequence_id) is None:
        raise NotFound(f"sequence {sequence_id} not found")
    job = Job(
        kind=kind,
        params=spec.validate_params(params),
        max_attempts=max_attempts,
        created_by_id=actor_id,
        sequence_id=sequence_id,
    )
    session.add(job)
    session.flush()
    audit.record(
        session,
        user_id=actor_id,
        action="job.enqueue",
        object_type="job",
        object_id=job.id,
        after={"kind": kind, "params": job.params},
    )
    session.commit()
    session.refresh(job)
    return job


def get_job(session: Session, *, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} not found")
    return job


def list_jobs(
    session: Session,
    *,
    status: JobStatus | None = None,
    sequence_id: int | None = None,
    kind: str | None = None,
    created_by_id: int | None = None,
    limit: int = 100,
    offset: int = 0,
) -> list[Job]:
    """Jobs newest first, filtered by status, sequence, kind and the user who launched them."""
    query = select(Job)
    if status is not None:
        query = query.where(Job.status == status)
    if sequence_id is not None:
        query = query.where(Job.sequence_id == sequence_id)
    if kind is not None:
        query = query.where(Job.kind == kind)
    if created_by_id is not None:
        query = query.where(Job.created_by_id == created_by_id)
    query = query.order_by(col(Job.id).desc()).offset(offset).limit(limit)
    return list(session.exec(query))


def request_cancel(session: Session, *, job_id: int, actor_id: int | None) -> Job:
    """Cancel a queued job now, or ask the worker of a running job to stop. Commits."""
    job = get_job(session, job_id=job_id)
    if JobStatus(job.status).finished:
        raise Conflict(
            f"job {job_id} has already {job.status}", current=job.model_dump(mode="json")
        )
    now = utcnow()
    result = session.exec(
        update(Job)
        .where(col(Job.id) == job_id, col(Job.status) == JobStatus.queued)
        .values(
            status=JobStatus.cancelled,
            cancel_requested=True,
            finished_at=now,
            message="cancelled before it started",
        )
    )
    if result.rowcount == 0:
        session.exec(
            update(Job)
            .where(col(Job.id) == job_id, col(Job.status) == JobStatus.running)
            .values(cancel_requested=True, message="cancellation requested")
        )
    audit.record(
        session, user_id=actor_id, action="job.cancel", object_type="job", object_id=job_id
    )
    session.commit()
    session.refresh(job)
    return job


# --- worker side -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Lease:
    """What a worker learns when it reports on its job."""

    owned: bool
    cancel_requested: bool


def claim_next(session: Session, *, worker_id: str, kinds: list[str] | None = None) -> Job | None:
    """Atomically claim the oldest queued job, or return None.

    The claim is a conditional ``UPDATE ... WHERE status = 'queued'``: of several workers racing for
    one row, exactly one sees a changed row. On PostgreSQL the candidate is selected ``FOR UPDATE
    SKIP LOCKED``, so racing workers take different rows instead of retrying on the same one (SQLite
    has no row locks and ignores the clause; its single writer makes the conditional update enough).
    Commits.
    """
    for _ in range(CLAIM_RETRIES):
        query = select(Job.id).where(Job.status == JobStatus.queued)
        if kinds:
            query = query.where(col(Job.kind).in_(kinds))
        query = query.order_by(col(Job.id)).limit(1).with_for_update(skip_locked=True)
        candidate = session.exec(query).first()
        if candidate is None:
            session.rollback()
            return None
        now = utcnow()
        result = session.exec(
            update(Job)
            .where(col(Job.id) == candidate, col(Job.status) == JobStatus.queued)
            .values(
                status=JobStatus.running,
                worker_id=worker_id,
                attempts=Job.attempts + 1,
                started_at=now,
                heartbeat_at=now,
                progress=0.0,
            )
        )
        session.commit()
        if result.rowcount == 1:
            job = session.get(Job, candidate, populate_existing=True)
            return job
    return None


class StaleAttempt(DomainError):
    """This attempt of a job no longer owns it (re-queued, cancelled or finished elsewhere).

    Raised by :func:`fence`; what the attempt was about to commit or publish is refused.
    """


def fence(session: Session, *, job_id: int, worker_id: str, attempt: int) -> None:
    """Check, in the caller's transaction, that attempt ``attempt`` of ``worker_id`` owns the job.

    A conditional ``UPDATE`` of the job's heartbeat (``id``, ``worker_id``, ``attempts`` and
    ``status = running``) that also locks the row (PostgreSQL) or the database (SQLite) until the
    caller commits or rolls back: a re-queue cannot slip in between this check and the commit.
    Does not commit.

    Raises
    ------
    StaleAttempt
        When no row matched: the caller must roll back.
    """
    result = session.exec(
        update(Job)
        .where(
            col(Job.id) == job_id,
            col(Job.worker_id) == worker_id,
            col(Job.attempts) == attempt,
            col(Job.status) == JobStatus.running,
        )
        .values(heartbeat_at=utcnow())
    )
    if result.rowcount != 1:
        raise StaleAttempt(
            f"job {job_id}: attempt {attempt} on worker {worker_id} no longer owns the job "
            "(it was re-queued, cancelled or finished); its results are discarded"
        )


def _owned_update(session: Session, job_id: int, worker_id: str, **values: Any) -> bool:
    result = session.exec(
        update(Job)
        .where(
            col(Job.id) == job_id,
            col(Job.worker_id) == worker_id,
            col(Job.status) == JobStatus.running,
        )
        .values(**values)
    )
    session.commit()
    return bool(result.rowcount == 1)


def _lease(session: Session, job_id: int, owned: bool) -> Lease:
    flag = session.exec(select(Job.cancel_requested).where(Job.id == job_id)).first()
    session.rollback()
    return Lease(owned=owned, cancel_requested=bool(flag))


def heartbeat(session: Session, *, job_id: int, worker_id: str) -> Lease:
    owned = _owned_update(session, job_id, worker_id, heartbeat_at=utcnow())
    return _lease(session, job_id, owned)


def report_progress(
    session: Session, *, job_id: int, worker_id: str, progress: float, message: str | None = None
) -> Lease:
    values: dict[str, Any] = {
        "progress": min(max(float(progress), 0.0), 1.0),
        "heartbeat_at": utcnow(),
    }
    if message is not None:
        values["message"] = message[:2000]
    owned = _owned_update(session, job_id, worker_id, **values)
    return _lease(session, job_id, owned)


def complete(
    session: Session, *, job_id: int, worker_id: str, result: dict[str, Any] | None
) -> bool:
    return _owned_update(
        session,
        job_id,
        worker_id,
        status=JobStatus.succeeded,
        progress=1.0,
        result=result,
        finished_at=utcnow(),
        message="done",
    )


def fail(session: Session, *, job_id: int, worker_id: str, error: str) -> bool:
    return _owned_update(
        session,
        job_id,
        worker_id,
        status=JobStatus.failed,
        error=error[:20000],
        finished_at=utcnow(),
        message=error.splitlines()[0][:2000] if error else "failed",
    )


def mark_cancelled(session: Session, *, job_id: int, worker_id: str) -> bool:
    return _owned_update(
        session,
        job_id,
        worker_id,
        status=JobStatus.cancelled,
        finished_at=utcnow(),
        message="cancelled",
    )


@dataclass(frozen=True)
class Reaped:
    job_id: int
    requeued: bool
    message: str


def requeue_stale(
    session: Session, *, stale_after_s: float, now: datetime | None = None
) -> list[Reaped]:
    """Re-queue running jobs whose heartbeat is older than ``stale_after_s``; fail them when out of
    attempts. Each change is a conditional update on the stale heartbeat, so two reapers never
    act twice on one job. Commits.
    """
    now = now or utcnow()
    cutoff = now - timedelta(seconds=stale_after_s)
    stale = session.exec(
        select(Job).where(Job.status == JobStatus.running, col(Job.heartbeat_at) < cutoff)
    ).all()
    reaped: list[Reaped] = []
    for job in stale:
        last = job.heartbeat_at.isoformat() if job.heartbeat_at else "never"
        who = job.worker_id or "unknown"
        guard = (
            col(Job.id) == job.id,
            col(Job.status) == JobStatus.running,
            col(Job.heartbeat_at) == job.heartbeat_at,
        )
        if job.cancel_requested:
            values: dict[str, Any] = {
                "status": JobStatus.cancelled,
                "finished_at": now,
                "message": f"cancelled; worker {who} stopped responding",
            }
            requeued = False
        elif job.attempts >= job.max_attempts:
            msg = (
                f"worker {who} stopped sending heartbeats (last {last}); gave up after "
                f"{job.attempts} attempt(s)"
            )
            values = {"status": JobStatus.failed, "finished_at": now, "error": msg, "message": msg}
            requeued = False
        else:
            msg = (
                f"re-queued: worker {who} stopped sending heartbeats (last {last}); "
                f"attempt {job.attempts} of {job.max_attempts} lost"
            )
            values = {
                "status": JobStatus.queued,
                "worker_id": None,
                "heartbeat_at": None,
                "progress": 0.0,
                "message": msg,
            }
            requeued = True
        result = session.exec(update(Job).where(*guard).values(**values))
        if result.rowcount == 1:
            if job.id is None:
                raise RuntimeError("job row without id")
            reaped.append(Reaped(job_id=job.id, requeued=requeued, message=str(values["message"])))
    session.commit()
    return reaped
