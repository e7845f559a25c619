"""Frame-parallel execution behind one interface.

Pipeline stages that work frame by frame take an :class:`Executor` and call :meth:`Executor.map`.
``SerialExecutor`` runs in the calling process; ``ProcessPoolExecutor`` runs on a local pool of
processes; ``RayExecutor`` runs the items as tasks of a Ray cluster (the optional ``ray`` extra). The
settings in ``app`` choose one (``ARBORIST_EXECUTOR``). Every implementation returns the results in
input order and raises the item's own exception (type and message), so outputs and errors do not
depend on where the work ran.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures import ProcessPoolExecutor as _Pool
from typing import Any, Protocol, TypeVar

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


def _call_item(fn: Callable[[T], R], item: T) -> R:
    """The body of one Ray task (module level, so that workers import it by name)."""
    return fn(item)


class RayExecutor:
    """Items as tasks on a Ray cluster: a local instance, or the cluster at ``address``.

    Ray is imported on first use; ``pip install -e '.[ray]'`` installs it. When Ray is not yet
    initialized in this process, the first :meth:`map` calls ``ray.init`` (connecting to
    ``address``, or starting a local instance with ``num_cpus`` CPUs); an already initialized Ray
    (a test's ``ray.init(num_cpus=2)``, a driver's own) is used as it is. The connection lives as
    long as the process (Ray disconnects at exit); :meth:`close` only forgets the remote function.

    Each item is one task; at most ``max_in_flight`` run or wait at once, which bounds the memory
    of results, as the local pool does. The function is put into the object store once per map.
    A task's exception is raised as the item's own exception (not Ray's wrapper), so messages are
    the same as with the other executors. When ``on_progress`` raises (job cancellation), the
    pending tasks are cancelled and waited for, so that nothing writes after ``map`` returns.

    Workers must import this project (the same version) and see the data directory at the same
    path: see docs/scale-out.md.

    Parameters
    ----------
    address : str or None, default=None
        A Ray cluster address (``"ray://head:10001"``, ``"head:6379"`` or ``"auto"``); None starts
        a local instance (or uses ``RAY_ADDRESS`` when that is set, as ``ray.init`` does).
    num_cpus : int, default=0
        CPUs of a local instance that this executor starts; 0 means ``os.cpu_count()``. Ignored
        when connecting to a cluster.
    max_in_flight : int, default=0
        Tasks submitted ahead of completion; 0 means twice the cluster's CPUs.
    """

    def __init__(
        self, address: str | None = None, *, num_cpus: int = 0, max_in_flight: int = 0
    ) -> None:
        if num_cpus < 0:
            raise ValueError(f"num_cpus must be >= 0, got {num_cpus}")
        if max_in_flight < 0:
            raise ValueError(f"max_in_flight must be >= 0, got {max_in_flight}")
        self.address = address or None
        self.num_cpus = num_cpus
        self.max_in_flight = max_in_flight
        self._remote: Any = None

    def _ray(self) -> Any:
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError(
                "ARBORIST_EXECUTOR=ray needs Ray, which is not installed: pip install -e '.[ray]'"
            ) from exc
        if not ray.is_initialized():
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address is None:
                options["num_cpus"] = self.num_cpus or os.cpu_count() or 1
            ray.init(address=self.address, **options)
        if self._remote is None:
            self._remote = ray.remote(_call_item)
        return ray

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
        ray = self._ray()
        limit = self.max_in_flight or max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        fn_ref = ray.put(fn)
        results: list[R | None] = [None] * total
        pending: dict[Any, int] = {}
        done_count = 0
        try:
            for index, item in enumerate(items):
                pending[self._remote.remote(fn_ref, item)] = index
                if len(pending) >= limit:
                    done_count = self._drain(ray, pending, results, done_count, total, on_progress)
            while pending:
                done_count = self._drain(ray, pending, results, done_count, total, on_progress)
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            for ref in pending:  # wait for running tasks: nothing may write after map() returns
                try:
                    ray.get(ref)
                except Exception:  # cancelled or failed: the first error is the one raised
                    continue
            raise
        return results  # type: ignore[return-value]

    @staticmethod
    def _drain(
        ray: Any,
        pending: dict[Any, int],
        results: list[R | None],
        done_count: int,
        total: int,
        on_progress: ProgressCallback | None,
    ) -> int:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            index = pending.pop(ref)
            try:
                results[index] = ray.get(ref)
            except ray.exceptions.RayTaskError as err:
                cause = err.cause
                if isinstance(cause, BaseException):
                    raise cause from None
                raise
            done_count += 1
            if on_progress is not None:
                on_progress(done_count, total)
        return done_count

    def close(self) -> None:
        self._remote = None

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
