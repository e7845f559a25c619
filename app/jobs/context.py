"""What a running job's handler sees: its parameters, progress reporting and cancellation."""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field

from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.services import job_logs
from app.services import jobs as job_service
from app.settings import Settings
from pipeline.types import ProgressCallback

SKIP_COMMIT_FENCE = "arborist.skip_commit_fence"
"""``Session.info`` key: this session's commits are not fenced (it runs the fence itself)."""


class JobCancelled(Exception):
    """Raised inside a handler when its job was cancelled (or taken away from this worker)."""


@dataclass
class JobContext:
    """Handed to a job handler.

    ``progress(fraction, message)`` records progress (rate-limited to one write per
    ``min_interval_s``) and raises :class:`JobCancelled` when cancellation was requested or the job is
    no longer this worker's. ``check_cancelled()`` does only the latter, from the latest heartbeat.
    ``attempt`` is the job row's ``attempts`` at the claim: :meth:`check_fence` (installed by
    ``app.jobs.fencing`` around the handler) refuses to publish files once another attempt may own
    the job.
    """

    job_id: int
    worker_id: str
    engine: Engine
    settings: Settings
    attempt: int = 1
    min_interval_s: float = 0.5
    _stop: threading.Event = field(default_factory=threading.Event)
    _lost: bool = False
    _last_write: float = 0.0
    _confirmed_at: float = field(default_factory=time.monotonic)
    _last_logged: str = ""
    _last_log_time: float = 0.0
    log_every_s: float = 5.0

    def progress(self, fraction: float, message: str | None = None, *, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_write >= self.min_interval_s or fraction >= 1.0:
            self._last_write = now
            with session_scope(self.engine) as session:
                session.info[SKIP_COMMIT_FENCE] = True
                lease = job_service.report_progress(
                    session,
                    job_id=self.job_id,
                    worker_id=self.worker_id,
                    progress=fraction,
                    message=message,
                )
            self.note_lease(owned=lease.owned, cancel_requested=lease.cancel_requested)
            if message:
                self._log_message(fraction, message, now)
        self.check_cancelled()

    def log(self, text: str) -> None:
        """Append a line to the job's log (``<data_dir>/logs/jobs/<id>.log``)."""
        job_logs.append(self.settings.data_dir, self.job_id, text)

    def _log_message(self, fraction: float, message: str, now: float) -> None:
        """Log a progress message when its words change (not only its counts), or every
        ``log_every_s`` seconds, so that a long stage leaves a readable trail."""
        shape = re.sub(r"\d+", "#", message)
        if shape == self._last_logged and now - self._last_log_time < self.log_every_s:
            return
        self._last_logged = shape
        self._last_log_time = now
        self.log(f"{round(100 * min(max(fraction, 0.0), 1.0)):3d} % {message}")

    def note_lease(
        self, *, owned: bool, cancel_requested: bool, checked_at: float | None = None
    ) -> None:
        """Record a lease check; ``checked_at`` (monotonic, taken before the check) renews it."""
        if not owned:
            self._lost = True
        elif checked_at is not None:
            self._confirmed_at = max(self._confirmed_at, checked_at)
        if cancel_requested or not owned:
            self._stop.set()

    def check_fence(self) -> None:
        """Raise :class:`~app.services.jobs.StaleAttempt` unless this attempt still owns the job.

        Called before a file is moved into place. Cheap while the lease is fresh: the job's
        heartbeat was confirmed less than ``stale_after_s / 2`` ago, so no reaper can have re-queued
        it yet; otherwise the job row is checked (and the heartbeat renewed) with
        :func:`app.services.jobs.fence`.
        """
        if self._lost:
            raise job_service.StaleAttempt(
                f"job {self.job_id}: attempt {self.attempt} no longer owns the job; "
                "its files are not published"
            )
        if time.monotonic() - self._confirmed_at < self.settings.stale_after_s / 2:
            return
        checked_at = time.monotonic()
        with session_scope(self.engine) as session:
            session.info[SKIP_COMMIT_FENCE] = True
            try:
                job_service.fence(
                    session, job_id=self.job_id, worker_id=self.worker_id, attempt=self.attempt
                )
            except job_service.StaleAttempt:
                self.note_lease(owned=False, cancel_requested=False)
                raise
            session.commit()
        self.note_lease(owned=True, cancel_requested=False, checked_at=checked_at)

    @property
    def cancelled(self) -> bool:
        return self._stop.is_set()

    @property
    def lost(self) -> bool:
        """True when the job was taken away from this worker (re-queued or finished elsewhere)."""
        return self._lost

    def check_cancelled(self) -> None:
        if self._stop.is_set():
            raise JobCancelled("job lost by this worker" if self._lost else "job cancelled")

    def progress_callback(self, start: float = 0.0, end: float = 1.0) -> ProgressCallback:
        """A ``(done, total)`` callback mapping onto the fraction range ``[start, end]``."""

        def callback(done: int, total: int) -> None:
            fraction = start + (end - start) * (done / total if total else 1.0)
            self.progress(fraction, f"{done}/{total}")

        return callback
