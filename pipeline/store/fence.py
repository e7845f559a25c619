"""A fence on publishing files: the check, made just before a file is moved into place, that the
work writing it is still wanted.

A job's attempt may outlive its lease (its worker was paused or cut off from the database, the job was
re-queued and a newer attempt runs). Every place that moves a finished file or folder into its final
place (:func:`pipeline.store.atomic.write_atomic`, :meth:`pipeline.store.arraystore.ArrayStore.write`, the
KITTI export's rename, the ingest's rename) calls :func:`check_fence` first; the application installs
its check with :func:`fenced` around a job's handler, and the check raises when the attempt is stale,
so a stale attempt's file never replaces a newer attempt's. Outside :func:`fenced` (library use,
tests, pool processes writing into a private staging folder) :func:`check_fence` does nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar

__all__ = ["check_fence", "fenced"]

_GUARD: ContextVar[Callable[[], None] | None] = ContextVar("arborist_publish_fence", default=None)


def check_fence() -> None:
    """Run the installed check (which raises when the work is stale); no-op when none is installed."""
    guard = _GUARD.get()
    if guard is not None:
        guard()


@contextmanager
def fenced(guard: Callable[[], None]) -> Iterator[None]:
    """Install ``guard`` as the fence of this thread (context) for the duration of the block."""
    token = _GUARD.set(guard)
    try:
        yield
    finally:
        _GUARD.reset(token)
