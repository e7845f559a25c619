"""Job rows: enqueue validation, claim, ownership, cancel, stale re-queue."""

from __future__ import annotations

from datetime import timedelta

import pytest
from sqlmodel import Session

from app.models import Job, JobStatus, Role, utcnow
from app.services import jobs as job_service
from app.services.errors import Conflict, InvalidInput, NotFound, PermissionDenied
from tests.support.jobkinds import register_test_kinds


@pytest.fixture(autouse=True)
def _kinds() -> None:
    register_test_kinds()


def _enqueue(session: Session, **params: object) -> Job:
    return job_service.enqueue(session, kind="test.sleep", params=dict(params), actor_id=None)


def test_enqueue_validates_kind_and_params(session: Session) -> None:
    with pytest.raises(InvalidInput, match="unknown job kind 'nope'"):
        job_service.enqueue(session, kind="nope", params={}, actor_id=None)
    with pytest.raises(InvalidInput, match="seconds"):
        job_service.enqueue(session, kind="test.sleep", params={"seconds": "x"}, actor_id=None)
    with pytest.raises(InvalidInput, match="bogus: Extra inputs"):
        job_service.enqueue(session, kind="test.sleep", params={"bogus": 1}, actor_id=None)
    assert job_service.list_jobs(session) == []


def test_enqueue_checks_role(session: Session) -> None:
    with pytest.raises(PermissionDenied, match="lead"):
        job_service.enqueue(
            session, kind="test.sleep", params={}, actor_id=None, actor_role=Role.annotator
        )
    job = job_service.enqueue(
        session, kind="test.sleep", params={}, actor_id=None, actor_role=Role.lead
    )
    assert job.status == JobStatus.queued
    assert job.params == {"seconds": 0.0, "steps": 1, "log_dir": None, "fail": False}


def test_claim_takes_oldest_once(session: Session) -> None:
    first = _enqueue(session)
    second = _enqueue(session)
    a = job_service.claim_next(session, worker_id="w1")
    b = job_service.claim_next(session, worker_id="w2")
    c = job_service.claim_next(session, worker_id="w3")
    assert a is not None and b is not None
    assert (a.id, b.id, c) == (first.id, second.id, None)
    assert a.status == JobStatus.running and a.worker_id == "w1" and a.attempts == 1


def test_only_owner_reports(session: Session) -> None:
    job = _enqueue(session)
    claimed = job_service.claim_next(session, worker_id="w1")
    assert claimed is not None and job.id is not None
    lease = job_service.report_progress(session, job_id=job.id, worker_id="w2", progress=0.5)
    assert not lease.owned
    assert not job_service.complete(session, job_id=job.id, worker_id="w2", result={})
    lease = job_service.report_progress(session, job_id=job.id, worker_id="w1", progress=1.7)
    assert lease.owned and not lease.cancel_requested
    assert job_service.get_job(session, job_id=job.id).progress == 1.0
    assert job_service.complete(session, job_id=job.id, worker_id="w1", result={"n": 3})
    done = job_service.get_job(session, job_id=job.id)
    session.refresh(done)
    assert (done.status, done.result) == (JobStatus.succeeded, {"n": 3})
    assert not job_service.fail(session, job_id=job.id, worker_id="w1", error="late")


def test_cancel_queued_and_running(session: Session) -> None:
    queued = _enqueue(session)
    running = _enqueue(session)
    assert queued.id is not None and running.id is not None
    job_service.claim_next(session, worker_id="w1")  # claims `queued` (oldest)
    job_service.request_cancel(session, job_id=queued.id, actor_id=None)
    job = job_service.get_job(session, job_id=queued.id)
    session.refresh(job)
    assert job.status == JobStatus.running and job.cancel_requested
    lease = job_service.heartbeat(session, job_id=queued.id, worker_id="w1")
    assert lease.owned and lease.cancel_requested

    cancelled = job_service.request_cancel(session, job_id=running.id, actor_id=None)
    assert cancelled.status == JobStatus.cancelled
    with pytest.raises(Conflict, match="already cancelled"):
        job_service.request_cancel(session, job_id=running.id, actor_id=None)
    with pytest.raises(NotFound):
        job_service.request_cancel(session, job_id=9999, actor_id=None)


def test_stale_job_requeued_then_failed(session: Session) -> None:
    job = job_service.enqueue(session, kind="test.sleep", params={}, actor_id=None, max_attempts=2)
    assert job.id is not None
    job_service.claim_next(session, worker_id="dead-1")
    # Not stale yet.
    assert job_service.requeue_stale(session, stale_after_s=30) == []
    later = utcnow() + timedelta(seconds=31)
    reaped = job_service.requeue_stale(session, stale_after_s=30, now=later)
    assert [(r.job_id, r.requeued) for r in reaped] == [(job.id, True)]
    row = job_service.get_job(session, job_id=job.id)
    session.refresh(row)
    assert row.status == JobStatus.queued and row.worker_id is None
    assert "dead-1" in row.message

    job_service.claim_next(session, worker_id="dead-2")
    # The lost worker cannot finish what is no longer its job.
    assert not job_service.complete(session, job_id=job.id, worker_id="dead-1", result={})
    reaped = job_service.requeue_stale(
        session, stale_after_s=30, now=utcnow() + timedelta(seconds=31)
    )
    assert [(r.job_id, r.requeued) for r in reaped] == [(job.id, False)]
    session.refresh(row)
    assert row.status == JobStatus.failed
    assert row.error is not None and "gave up after 2 attempt(s)" in row.error
    assert row.finished_at is not None


def test_stale_cancel_requested_job_is_cancelled(session: Session) -> None:
    job = _enqueue(session)
    assert job.id is not None
    job_service.claim_next(session, worker_id="w")
    job_service.request_cancel(session, job_id=job.id, actor_id=None)
    job_service.requeue_stale(session, stale_after_s=1, now=utcnow() + timedelta(seconds=5))
    row = job_service.get_job(session, job_id=job.id)
    session.refresh(row)
    assert row.status == JobStatus.cancelled
