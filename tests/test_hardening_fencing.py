"""A SIGKILLed worker leaves no pool behind; a stale attempt never commits or publishes (issue 15, 4)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from datetime import timedelta
from pathlib import Path

import psutil
import pytest
from sqlmodel import Session, select

from app.db.engine import session_scope
from app.jobs.context import JobContext
from app.jobs.fencing import attempt_fence
from app.models import AuditEvent, JobStatus, utcnow
from app.runtime import Runtime
from app.services import audit
from app.services import jobs as job_service
from pipeline.store.atomic import write_atomic
from tests.support.jobkinds import register_test_kinds

ROOT = Path(__file__).resolve().parents[1]


def _wait(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.1)
    return False


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux's")
def test_sigkilled_worker_leaves_no_pool_process_behind(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    register_test_kinds()
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    job = job_service.enqueue(
        session,
        kind="test.pool_sleep",
        params={"items": 2, "seconds": 120, "log_dir": str(log_dir)},
        actor_id=None,
    )
    env = dict(
        os.environ,
        ARBORIST_DATA_DIR=str(runtime.settings.data_dir),
        ARBORIST_EXECUTOR="local",
        ARBORIST_EXECUTOR_WORKERS="2",
        ARBORIST_WORKER_POLL_S="0.02",
        PYTHONPATH=str(ROOT),
    )
    victim = subprocess.Popen(
        [sys.executable, "-m", "tests.support.worker_proc", "--idle-exit", "300"], cwd=ROOT, env=env
    )
    try:
        assert _wait(lambda: len(list(log_dir.glob("pool-*"))) == 2, 120), "pool never started"
        pool_pids = {int(p.name.removeprefix("pool-")) for p in log_dir.glob("pool-*")}
        descendants = {p.pid for p in psutil.Process(victim.pid).children(recursive=True)}
        # The forkserver (parent of the pool processes) and the resource tracker are there too.
        assert pool_pids < descendants and len(descendants) >= 4, descendants
        assert all(_alive(pid) for pid in descendants)
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=10)

    survivors = lambda: {pid for pid in descendants if _alive(pid)}  # noqa: E731
    assert _wait(lambda: not survivors(), 20), f"still running after the kill: {survivors()}"
    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=job.id)  # type: ignore[arg-type]
        assert row.status == JobStatus.running and row.attempts == 1  # for the reaper to re-queue


def _stale_and_new_attempt(runtime: Runtime, session: Session) -> tuple[JobContext, int]:
    """Attempt 1 of a job on worker "old"; the job re-queued and claimed again by worker "new"."""
    register_test_kinds()
    job = job_service.enqueue(session, kind="test.sleep", params={}, actor_id=None)
    first = job_service.claim_next(session, worker_id="old")
    assert first is not None and first.attempts == 1
    # The old worker falls silent: the lease runs out and a reaper re-queues the job ...
    short = runtime.settings.model_copy(update={"stale_after_s": 0.2})
    old = JobContext(
        job_id=first.id,  # type: ignore[arg-type]
        worker_id="old",
        engine=runtime.engine,
        settings=short,
        attempt=1,
    )
    time.sleep(0.15)
    later = utcnow() + timedelta(seconds=60)
    reaped = job_service.requeue_stale(session, stale_after_s=30, now=later)
    assert [r.requeued for r in reaped] == [True]
    # ... and a newer attempt takes it.
    second = job_service.claim_next(session, worker_id="new")
    assert second is not None and second.id == job.id and second.attempts == 2
    return old, second.attempts


def test_stale_attempt_cannot_commit_its_results(runtime: Runtime, session: Session) -> None:
    old, _ = _stale_and_new_attempt(runtime, session)
    with attempt_fence(old), session_scope(runtime.engine) as s:
        audit.record(s, user_id=None, action="stale.result", object_type="job", object_id=1)
        with pytest.raises(job_service.StaleAttempt, match="attempt 1 on worker old"):
            s.commit()
        s.rollback()
    events = session.exec(select(AuditEvent).where(AuditEvent.action == "stale.result")).all()
    assert events == []
    assert old.lost and old.cancelled


def test_stale_attempt_files_never_replace_newer_ones(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    old, _ = _stale_and_new_attempt(runtime, session)
    target = tmp_path / "map" / "points.bin"
    write_atomic(target, b"newer attempt")
    with attempt_fence(old), pytest.raises(job_service.StaleAttempt):
        write_atomic(target, b"stale attempt")
    assert target.read_bytes() == b"newer attempt"
    assert [p.name for p in target.parent.iterdir()] == ["points.bin"]  # no temporary left


def test_current_attempt_commits_and_publishes(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    register_test_kinds()
    job_service.enqueue(session, kind="test.sleep", params={}, actor_id=None)
    claimed = job_service.claim_next(session, worker_id="w")
    assert claimed is not None
    short = runtime.settings.model_copy(update={"stale_after_s": 0.2})
    ctx = JobContext(
        job_id=claimed.id,  # type: ignore[arg-type]
        worker_id="w",
        engine=runtime.engine,
        settings=short,
        attempt=claimed.attempts,
    )
    time.sleep(0.15)  # the lease needs a check against the row
    target = tmp_path / "out.bin"
    with attempt_fence(ctx):
        write_atomic(target, b"result")
        with session_scope(runtime.engine) as s:
            audit.record(s, user_id=None, action="fresh.result", object_type="job", object_id=1)
            s.commit()
    assert target.read_bytes() == b"result"
    assert session.exec(select(AuditEvent).where(AuditEvent.action == "fresh.result")).all()
    assert not ctx.lost
