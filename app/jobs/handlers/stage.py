"""What every frame-parallel job handler opens (the settings' executor, a session, its progress),
and the handler of a declared stage without a service of its own."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlmodel import Session

from app.db.engine import session_scope
from app.jobs.context import JobContext
from app.jobs.executors import executor_scope
from app.services import stage_runs
from app.services.stage_runs import DeclaredStageParams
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


def run_declared(ctx: JobContext, params: DeclaredStageParams) -> dict[str, Any]:
    """A declared stage without a service of its own (:mod:`app.services.stage_runs`)."""
    ctx.progress(0.05, f"running stage {params.stage.name}", force=True)
    with session_scope(ctx.engine) as session:
        return stage_runs.run_declared_stage(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            stage=params.stage,
            config=getattr(params, "config", None),
            actor_id=None,
        )
