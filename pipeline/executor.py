"""Frame-parallel execution behind one interface.

Pipeline stages that work frame by frame take an :class:`Executor` and call :meth:`Executor.map`.
``SerialExecutor`` runs in the calling process; ``ProcessPoolExecutor`` runs on a local pool of
processes. A Ray implementation can be added behind the same interface (chosen by settings in ``app``).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures import ProcessPoolExecutor as _Pool
from typing import Protocol, TypeVar

from pipeline.process_guard import die_with_parent
from pipeline.types import ProgressCallback as ProgressCallback  # re-exported for callers

FORKSERVER_PRELOAD = "pipeline._forkserver_preload"

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Maps a picklable function over items, returning results in input order.

    ``on_progress(done, total)`` is called in the calling process after each item; if it raises, the
    remaining items are cancelled and the exception propagates (this is how job cancellation stops
    frame-parallel work).
    """

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_progress: ProgressCallback | None = None,
    ) -> list[R]: ...

    def close(self) -> None: ...


class SerialExecutor:
    """Runs every item in the calling process, in order."""

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_progress: ProgressCallback | None = None,
    ) -> list[R]:
        results: list[R] = []
        total = len(items)
        for i, item in enumerate(items):
            results.append(fn(item))
            if on_progress is not None:
                on_progress(i + 1, total)
        return results

    def close(self) -> None:
        return None


class ProcessPoolExecutor:
    """A local pool of worker processes (``forkserver`` start method, safe beside threads).

    Every pool process dies with its parent (:func:`pipeline.process_guard.die_with_parent`).

    Parameters
    ----------
    max_workers : int, default=0
        Number of processes; 0 means ``os.cpu_count()``.
    max_in_flight : int, default=0
        Items submitted ahead of completion; 0 means ``2 * max_workers``. Bounds memory when results
        are large.
    """

    def __init__(self, max_workers: int = 0, *, max_in_flight: int = 0) -> None:
        if max_workers < 0:
            raise ValueError(f"max_workers must be >= 0, got {max_workers}")
        if max_in_flight < 0:
            raise ValueError(f"max_in_flight must be >= 0, got {max_in_flight}")
        self.max_workers = max_workers or os.cpu_count() or 1
        self.max_in_flight = max_in_flight or 2 * self.max_workers
        self._pool: _Pool | None = None

    def _get_pool(self) -> _Pool:
        if self._pool is None:
            method = (
                "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else None
            )
            context = multiprocessing.get_context(method)
            if method == "forkserver":
                # Takes effect when the forkserver (one per process) starts.
                context.set_forkserver_preload(["__main__", FORKSERVER_PRELOAD])
            # Pool processes die with their parent (the forkserver, which exits with this
            # process): a SIGKILLed worker leaves no pool behind (pipeline.process_guard).
            self._pool = _Pool(
                max_workers=self.max_workers, mp_context=context, initializer=die_with_parent
            )
        return self._pool

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_progress: ProgressCallback | None = None,
    ) -> list[R]:
        total = len(items)
        if total == 0:
            return []
        pool = self._get_pool()
        results: list[R | None] = [None] * total
        pending: dict[Future[R], int] = {}
        queue: Iterable[tuple[int, T]] = iter(enumerate(items))
        done_count = 0
        try:
            for index, item in queue:
                pending[pool.submit(fn, item)] = index
                if len(pending) >= self.max_in_flight:
                    done_count = self._drain(pending, results, done_count, total, on_progress)
            while pending:
                done_count = self._drain(pending, results, done_count, total, on_progress)
        except BaseException:
            for future in pending:
                future.cancel()
            # Items already running cannot be cancelled: wait for them, so that nothing writes
            # after map() returns (the caller may be removing a staging folder they write into).
            wait([f for f in pending if not f.cancelled()])
            raise
        return results  # type: ignore[return-value]

    @staticmethod
    def _drain(
        pending: dict[Future[R], int],
        results: list[R | None],
        done_count: int,
        total: int,
        on_progress: ProgressCallback | None,
    ) -> int:
        finished, _ = wait(pending, return_when=FIRST_COMPLETED)
        for future in finished:
            index = pending.pop(future)
            results[index] = future.result()
            done_count += 1
            if on_progress is not None:
                on_progress(done_count, total)
        return done_count

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> ProcessPoolExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
