"""The executor chosen by settings (``ARBORIST_EXECUTOR``, ``ARBORIST_RAY_ADDRESS``)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from app.settings import ExecutorKind, Settings
from pipeline.executor import Executor, ProcessPoolExecutor, RayExecutor, SerialExecutor


def make_executor(settings: Settings) -> Executor:
    if settings.executor == ExecutorKind.serial:
        return SerialExecutor()
    if settings.executor == ExecutorKind.local:
        return ProcessPoolExecutor(settings.executor_workers)
    if settings.executor == ExecutorKind.ray:
        return RayExecutor(settings.ray_address, num_cpus=settings.executor_workers)
    raise ValueError(f"unknown executor {settings.executor!r}; use 'local', 'serial' or 'ray'")


@contextmanager
def executor_scope(settings: Settings) -> Iterator[Executor]:
    """The settings' executor, closed (its pool shut down) on exit."""
    executor = make_executor(settings)
    try:
        yield executor
    finally:
        executor.close()
