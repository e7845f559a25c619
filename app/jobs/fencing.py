"""Attempt fencing: a job attempt that lost its job never commits or publishes its results.

A worker may outlive its lease: paused, cut off from the database, or killed while its pool children
kept running. Once the job was re-queued, a newer attempt runs, and the old one must not overwrite
its results. :func:`attempt_fence` wraps a job's handler (``app.jobs.worker``) and installs two checks
for the handler's thread:

* every commit of a session (any session the handler opens) first runs
  :func:`app.services.jobs.fence` in the same transaction: the job row must still hold this attempt's
  number and worker; otherwise the commit raises :class:`~app.services.jobs.StaleAttempt` and
  nothing is written. The fence locks the row until the commit, so a re-queue cannot slip between
  the check and the commit.
* every file or folder moved into its final place (:func:`pipeline.store.fence.check_fence`) first
  runs :meth:`app.jobs.context.JobContext.check_fence`: a stale attempt's files never replace a newer
  attempt's.

Pool processes write only into private staging folders that the handler publishes (fenced) itself;
they die with their worker (``pipeline.process_guard``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

from sqlalchemy import event
from sqlalchemy.orm import Session
from sqlmodel import Session as SQLModelSession

from app.jobs.context import SKIP_COMMIT_FENCE, JobContext
from app.services import jobs as job_service
from pipeline.store.fence import fenced

_CURRENT: ContextVar[JobContext | None] = ContextVar("arborist_job_attempt", default=None)


def _fence_commit(session: Session) -> None:
    ctx = _CURRENT.get()
    if ctx is None or session.info.get(SKIP_COMMIT_FENCE):
        return
    if not isinstance(session, SQLModelSession):  # every application session is one
        raise TypeError(f"unexpected session type {type(session).__name__} inside a job")
    try:
        job_service.fence(session, job_id=ctx.job_id, worker_id=ctx.worker_id, attempt=ctx.attempt)
    except job_service.StaleAttempt:
        ctx.note_lease(owned=False, cancel_requested=False)
        raise


def install_commit_fence() -> None:
    """Listen to every session's commits (idempotent; once per process is enough)."""
    if not event.contains(Session, "before_commit", _fence_commit):
        event.listen(Session, "before_commit", _fence_commit)


@contextmanager
def attempt_fence(ctx: JobContext) -> Iterator[None]:
    """Fence the commits and published files of this thread with ``ctx``'s attempt."""
    install_commit_fence()
    token = _CURRENT.set(ctx)
    try:
        with fenced(ctx.check_fence):
            yield
    finally:
        _CURRENT.reset(token)
