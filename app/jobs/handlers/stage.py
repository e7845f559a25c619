"""What every frame-parallel job handler opens: the settings' executor, a session, its progress."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlmodel import Session

from app.db.engine import session_scope
from app.jobs.context import JobContext
from app.jobs.executors import executor_scope
from pipeline.executor import Executor
from pipeline.types import ProgressCallback


@contextmanager
def stage(
    ctx: JobContext, end: float = 0.95, *, message: str
) -> Iterator[tuple[Session, Executor, ProgressCallback]]:
    """The executor (closed afterwards), a session, and a progress callback onto ``[0, end]``.

    ``message`` is reported (at 0 %) before anything else, so that a job says what it does from
    its first second (starting a process pool, reading the first frame, can take a while).
    """
    ctx.progress(0.0, message, force=True)
    with executor_scope(ctx.settings) as executor, session_scope(ctx.engine) as session:
        yield session, executor, ctx.progress_callback(0.0, end)
