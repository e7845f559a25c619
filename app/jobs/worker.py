"""The worker loop: claim a job, run its handler with a heartbeat, record the outcome.

Several workers (threads in ``arborist serve`` or processes from ``arborist worker``) may share one
database: claims are atomic (``app.services.jobs.claim_next``). Each loop also re-queues jobs whose
worker died, so a worker killed mid-job never leaves its job ``running`` forever. A handler runs inside
``app.jobs.fencing.attempt_fence``: once its attempt lost the job, its commits and published files are
refused.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
import traceback
import uuid

from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.jobs.context import JobCancelled, JobContext
from app.jobs.fencing import attempt_fence
from app.models import Job
from app.services import job_logs
from app.services import jobs as job_service
from app.services.errors import DomainError
from app.services.job_kinds import get_kind
from app.settings import Settings

log = logging.getLogger(__name__)


def new_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


class Worker:
    """One job at a time. ``run_forever`` until ``stop()``; ``run_once`` for tests and scripts."""

    def __init__(self, *, engine: Engine, settings: Settings, worker_id: str | None = None) -> None:
        self.engine = engine
        self.settings = settings
        self.worker_id = worker_id or new_worker_id()
        self._stop = threading.Event()
        self._last_reap = 0.0

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def reap(self) -> None:
        with session_scope(self.engine) as session:
            for item in job_service.requeue_stale(
                session, stale_after_s=self.settings.stale_after_s
            ):
                log.warning("job %s: %s", item.job_id, item.message)

    def run_once(self) -> Job | None:
        """Reap stale jobs (at most every ``heartbeat_s``), then claim and run one job, if any."""
        now = time.monotonic()
        if now - self._last_reap >= self.settings.heartbeat_s:
            self._last_reap = now
            self.reap()
        with session_scope(self.engine) as session:
            job = job_service.claim_next(session, worker_id=self.worker_id)
        if job is None:
            return None
        self._run(job)
        return job

    def run_forever(self) -> None:
        log.info("worker %s started", self.worker_id)
        while not self._stop.is_set():
            try:
                job = self.run_once()
            except Exception:  # the loop must survive a database hiccup
                log.exception("worker %s: loop error", self.worker_id)
                job = None
            if job is None:
                self._stop.wait(self.settings.worker_poll_s)
        log.info("worker %s stopped", self.worker_id)

    # --- one job ------------------------------------------------------------------------------

    def _run(self, job: Job) -> None:
        if job.id is None:
            raise RuntimeError("job row without id")
        ctx = JobContext(
            job_id=job.id,
            worker_id=self.worker_id,
            engine=self.engine,
            settings=self.settings,
            attempt=job.attempts,
        )
        beat_stop = threading.Event()
        beat = threading.Thread(
            target=self._heartbeat, args=(ctx, beat_stop), name=f"heartbeat-{job.id}", daemon=True
        )
        beat.start()
        ctx.log(
            f"started {job.kind} (attempt {job.attempts} of {job.max_attempts}) on {self.worker_id}"
        )
        records = job_logs.ThreadLogHandler(data_dir=self.settings.data_dir, job_id=job.id)
        logging.getLogger().addHandler(records)
        try:
            outcome = self._call_handler(job, ctx)
        finally:
            logging.getLogger().removeHandler(records)
            beat_stop.set()
            beat.join()
        ctx.log(_outcome_line(*outcome))
        with session_scope(self.engine) as session:
            kind, payload = outcome
            if kind == "succeeded":
                done = job_service.complete(
                    session,
                    job_id=job.id,
                    worker_id=self.worker_id,
                    result=payload if isinstance(payload, dict) else {},
                )
            elif kind == "cancelled":
                done = job_service.mark_cancelled(session, job_id=job.id, worker_id=self.worker_id)
            else:
                done = job_service.fail(
                    session, job_id=job.id, worker_id=self.worker_id, error=str(payload)
                )
        if not done:
            log.warning("job %s: outcome %s discarded, job no longer owned", job.id, kind)

    def _call_handler(self, job: Job, ctx: JobContext) -> tuple[str, object]:
        try:
            spec = get_kind(job.kind)
            params = spec.params_model.model_validate(job.params)
            handler = spec.resolve_handler()
            with attempt_fence(ctx):
                result = handler(ctx, params)
        except JobCancelled:
            return "cancelled", None
        except job_service.StaleAttempt as exc:
            log.warning("job %s: %s", job.id, exc.detail)
            return "failed", exc.detail
        except DomainError as exc:
            return "failed", exc.detail
        except Exception as exc:
            log.exception("job %s (%s) failed", job.id, job.kind)
            tb = traceback.format_exc(limit=8)
            return "failed", f"{type(exc).__name__}: {exc}\n\n{tb}"
        if ctx.cancelled:
            return "cancelled", None
        return "succeeded", result if isinstance(result, dict) else {}

    def _heartbeat(self, ctx: JobContext, stop: threading.Event) -> None:
        while not stop.wait(self.settings.heartbeat_s):
            checked_at = time.monotonic()
            try:
                with session_scope(self.engine) as session:
                    lease = job_service.heartbeat(
                        session, job_id=ctx.job_id, worker_id=self.worker_id
                    )
            except Exception:
                log.exception("job %s: heartbeat failed", ctx.job_id)
                continue
            ctx.note_lease(
                owned=lease.owned, cancel_requested=lease.cancel_requested, checked_at=checked_at
            )


class WorkerThread:
    """A worker on a daemon thread (the in-process worker of ``arborist serve``)."""

    def __init__(self, worker: Worker) -> None:
        self.worker = worker
        self._thread = threading.Thread(
            target=worker.run_forever, name="arborist-worker", daemon=True
        )

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        self.worker.stop()
        self._thread.join(timeout_s)


def _outcome_line(kind: str, payload: object) -> str:
    """The job log's last line: how the job ended (its summary, or the error's first line)."""
    if kind == "cancelled":
        return "cancelled"
    if kind != "succeeded":
        text = str(payload).strip()
        return f"failed: {text.splitlines()[0] if text else 'error'}"
    if not isinstance(payload, dict):
        return "succeeded"
    summary = payload.get("summary")
    if isinstance(summary, str) and summary:
        return f"succeeded: {summary}"
    shown = {k: v for k, v in payload.items() if isinstance(v, int | float | str)}
    return f"succeeded: {json.dumps(shown)}" if shown else "succeeded"
