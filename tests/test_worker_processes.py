"""Several worker processes on one SQLite database: no job runs twice; a killed worker's job recovers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import JobStatus
from app.runtime import Runtime
from app.services import jobs as job_service
from app.settings import Settings
from tests.support.jobkinds import register_test_kinds

ROOT = Path(__file__).resolve().parents[1]


def _env(settings: Settings, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        {
            "ARBORIST_DATA_DIR": str(settings.data_dir),
            "ARBORIST_HEARTBEAT_S": str(settings.heartbeat_s),
            "ARBORIST_STALE_AFTER_S": str(settings.stale_after_s),
            "ARBORIST_WORKER_POLL_S": "0.02",
            "ARBORIST_EXECUTOR": "serial",
            "PYTHONPATH": str(ROOT),
        }
    )
    env.update(extra)
    return env


def _spawn(settings: Settings, idle_exit_s: float = 3.0) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.support.worker_proc", "--idle-exit", str(idle_exit_s)],
        cwd=ROOT,
        env=_env(settings),
    )


def _read_log(log_dir: Path) -> list[dict[str, object]]:
    events = []
    for path in sorted(log_dir.glob("*.jsonl")):
        events.extend(json.loads(line) for line in path.read_text().splitlines() if line)
    return events


def _wait(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_four_workers_never_run_a_job_twice(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    register_test_kinds()
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    job_ids = [
        job_service.enqueue(
            session,
            kind="test.sleep",
            params={"seconds": 0.02, "log_dir": str(log_dir)},
            actor_id=None,
        ).id
        for _ in range(60)
    ]
    workers = [_spawn(runtime.settings, idle_exit_s=1.5) for _ in range(4)]
    for proc in workers:
        assert proc.wait(timeout=120) == 0

    events = _read_log(log_dir)
    starts: dict[object, list[dict[str, object]]] = defaultdict(list)
    for event in events:
        if event["event"] == "start":
            starts[event["job"]].append(event)
    assert sorted(starts) == sorted(job_ids)
    assert all(len(v) == 1 for v in starts.values()), "a job started more than once"
    # Work was really shared between processes.
    assert len({e["worker"] for e in events}) >= 2
    jobs = job_service.list_jobs(session, limit=100)
    assert {j.status for j in jobs} == {JobStatus.succeeded}
    assert all(j.attempts == 1 for j in jobs)


@pytest.mark.slow
def test_sigkilled_worker_job_is_requeued_and_finished(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    register_test_kinds()
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    job = job_service.enqueue(
        session,
        kind="test.sleep",
        params={"seconds": 60, "steps": 600, "log_dir": str(log_dir)},
        actor_id=None,
    )
    assert job.id is not None
    victim = _spawn(runtime.settings, idle_exit_s=60)

    def running() -> bool:
        with session_scope(runtime.engine) as s:
            row = job_service.get_job(s, job_id=job.id)  # type: ignore[arg-type]
            return row.status == JobStatus.running and row.progress > 0

    assert _wait(running, 30), "the job never started"
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=10)

    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=job.id)
        assert row.status == JobStatus.running  # nobody has noticed yet
        dead_worker = row.worker_id

    # Make the second attempt short, then let a fresh worker reap and run it.
    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=job.id)
        row.params = {**row.params, "seconds": 0.1, "steps": 2}
        s.add(row)
        s.commit()
    rescuer = _spawn(runtime.settings, idle_exit_s=2 * runtime.settings.stale_after_s + 2)
    assert rescuer.wait(timeout=60) == 0

    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=job.id)
        assert row.status == JobStatus.succeeded
        assert row.attempts == 2
        assert row.worker_id != dead_worker


@pytest.mark.slow
def test_job_fails_clearly_when_workers_keep_dying(runtime: Runtime, session: Session) -> None:
    register_test_kinds()
    job = job_service.enqueue(
        session,
        kind="test.sleep",
        params={"seconds": 60, "steps": 600},
        actor_id=None,
        max_attempts=2,
    )
    assert job.id is not None
    for attempt in (1, 2):
        proc = _spawn(runtime.settings, idle_exit_s=60)

        def claimed(n: int = attempt) -> bool:
            with session_scope(runtime.engine) as s:
                row = job_service.get_job(s, job_id=job.id)  # type: ignore[arg-type]
                return row.status == JobStatus.running and row.attempts == n

        assert _wait(claimed, 4 * runtime.settings.stale_after_s + 30)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    def failed() -> bool:
        with session_scope(runtime.engine) as s:
            job_service.requeue_stale(s, stale_after_s=runtime.settings.stale_after_s)
            row = job_service.get_job(s, job_id=job.id)  # type: ignore[arg-type]
            return row.status == JobStatus.failed

    assert _wait(failed, 4 * runtime.settings.stale_after_s + 10)
    with session_scope(runtime.engine) as s:
        row = job_service.get_job(s, job_id=job.id)
        assert row.error is not None
        assert "stopped sending heartbeats" in row.error and "2 attempt(s)" in row.error
