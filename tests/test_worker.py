"""The worker loop in-process: success, failure, cancellation, lost ownership."""

from __future__ import annotations

import threading
import time

import pytest
from sqlmodel import Session

from app.db.engine import session_scope
from app.jobs.worker import Worker
from app.models import JobStatus
from app.runtime import Runtime
from app.services import jobs as job_service
from tests.support.jobkinds import register_test_kinds


@pytest.fixture(autouse=True)
def _kinds() -> None:
    register_test_kinds()


def _status(runtime: Runtime, job_id: int) -> tuple[JobStatus, float, str, str | None]:
    with session_scope(runtime.engine) as s:
        job = job_service.get_job(s, job_id=job_id)
        return JobStatus(job.status), job.progress, job.message, job.error


def test_success_records_result_and_progress(runtime: Runtime, session: Session) -> None:
    job = job_service.enqueue(session, kind="test.sleep", params={"steps": 4}, actor_id=None)
    worker = Worker(engine=runtime.engine, settings=runtime.settings, worker_id="w-test")
    ran = worker.run_once()
    assert ran is not None and ran.id == job.id
    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=ran.id)
        assert row.status == JobStatus.succeeded
        assert row.progress == 1.0
        assert row.result is not None and set(row.result) == {"pid", "started", "ended"}
        assert row.finished_at is not None and row.started_at is not None
    assert worker.run_once() is None


def test_handler_error_fails_job_with_message(runtime: Runtime, session: Session) -> None:
    job = job_service.enqueue(session, kind="test.sleep", params={"fail": True}, actor_id=None)
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    assert job.id is not None
    status, _, message, error = _status(runtime, job.id)
    assert status == JobStatus.failed
    assert message == "RuntimeError: asked to fail"
    assert error is not None and "Traceback" in error


def test_running_job_honours_cancellation(runtime: Runtime, session: Session) -> None:
    job = job_service.enqueue(
        session, kind="test.sleep", params={"seconds": 20, "steps": 400}, actor_id=None
    )
    assert job.id is not None
    worker = Worker(engine=runtime.engine, settings=runtime.settings)
    thread = threading.Thread(target=worker.run_once)
    thread.start()
    deadline = time.monotonic() + 10
    while _status(runtime, job.id)[1] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    with session_scope(runtime.engine) as s:
        job_service.request_cancel(s, job_id=job.id, actor_id=None)
    thread.join(timeout=10)
    assert not thread.is_alive()
    status, progress, _, _ = _status(runtime, job.id)
    assert status == JobStatus.cancelled
    assert 0 < progress < 1


def test_unknown_kind_at_run_time_fails_cleanly(runtime: Runtime, session: Session) -> None:
    job = job_service.enqueue(session, kind="test.sleep", params={}, actor_id=None)
    assert job.id is not None
    row = job_service.get_job(session, job_id=job.id)
    row.kind = "removed.kind"
    session.add(row)
    session.commit()
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    status, _, message, _ = _status(runtime, job.id)
    assert status == JobStatus.failed
    assert "unknown job kind 'removed.kind'" in message
