"""Job kinds used only by the tests (registered by the tests and the worker subprocesses)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from app.jobs.context import JobContext
from app.jobs.registry import JobKind, register
from app.models import Role


class SleepParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    seconds: float = 0.0
    steps: int = 1
    log_dir: str | None = None
    fail: bool = False


def sleep_handler(ctx: JobContext, params: SleepParams) -> dict[str, object]:
    """Sleeps in ``steps`` steps, reporting progress; logs start and end to ``log_dir``."""
    started = time.time()
    if params.log_dir:
        _log(params.log_dir, ctx, "start", started)
    for step in range(params.steps):
        time.sleep(params.seconds / max(params.steps, 1))
        ctx.progress((step + 1) / params.steps, f"step {step + 1}/{params.steps}", force=True)
    if params.fail:
        raise RuntimeError("asked to fail")
    ended = time.time()
    if params.log_dir:
        _log(params.log_dir, ctx, "end", ended)
    return {"pid": os.getpid(), "started": started, "ended": ended}


def _log(log_dir: str, ctx: JobContext, event: str, when: float) -> None:
    line = json.dumps({"job": ctx.job_id, "worker": ctx.worker_id, "event": event, "t": when})
    path = Path(log_dir) / f"{os.getpid()}.jsonl"
    with path.open("a") as handle:
        handle.write(line + "\n")
        handle.flush()
        os.fsync(handle.fileno())


class PoolSleepParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    items: int = 2
    seconds: float = 60.0
    log_dir: str


def pool_item(args: tuple[str, float]) -> int:
    """One pool item: records its process id in ``log_dir/pool-<pid>``, then sleeps."""
    log_dir, seconds = args
    (Path(log_dir) / f"pool-{os.getpid()}").write_text(str(os.getppid()))
    time.sleep(seconds)
    return os.getpid()


def pool_sleep_handler(ctx: JobContext, params: PoolSleepParams) -> dict[str, object]:
    """Sleeps in the settings' executor (the local process pool), one item per pool process."""
    from app.jobs.executors import executor_scope

    with executor_scope(ctx.settings) as executor:
        pids = executor.map(
            pool_item,
            [(params.log_dir, params.seconds)] * params.items,
            on_progress=ctx.progress_callback(),
        )
    return {"pids": pids}


def register_test_kinds() -> None:
    register(
        JobKind(
            name="test.pool_sleep",
            params_model=PoolSleepParams,
            handler="tests.support.jobkinds:pool_sleep_handler",
            required_role=Role.lead,
            description="test only",
        ),
        replace=True,
    )
    register(
        JobKind(
            name="test.sleep",
            params_model=SleepParams,
            handler="tests.support.jobkinds:sleep_handler",
            required_role=Role.lead,
            description="test only",
        ),
        replace=True,
    )
