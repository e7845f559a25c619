"""The frame-parallel executor interface."""

from __future__ import annotations

import os

import pytest

from pipeline.executor import ProcessPoolExecutor, SerialExecutor


def square(x: int) -> int:
    return x * x


def pid_of(_: int) -> int:
    return os.getpid()


class Stop(Exception):
    pass


@pytest.mark.parametrize("make", [SerialExecutor, lambda: ProcessPoolExecutor(2)])
def test_map_keeps_order_and_reports_progress(make: object) -> None:
    executor = make()  # type: ignore[operator]
    seen: list[tuple[int, int]] = []
    try:
        out = executor.map(square, list(range(25)), on_progress=lambda d, t: seen.append((d, t)))
    finally:
        executor.close()
    assert out == [x * x for x in range(25)]
    assert [d for d, _ in seen] == list(range(1, 26))
    assert {t for _, t in seen} == {25}


def test_pool_uses_other_processes() -> None:
    with ProcessPoolExecutor(2) as executor:
        pids = set(executor.map(pid_of, list(range(8))))
    assert os.getpid() not in pids


def test_progress_exception_stops_the_map() -> None:
    calls = 0

    def stop_after_three(done: int, total: int) -> None:
        nonlocal calls
        calls += 1
        if done == 3:
            raise Stop

    with ProcessPoolExecutor(2, max_in_flight=2) as executor, pytest.raises(Stop):
        executor.map(square, list(range(100)), on_progress=stop_after_three)
    assert calls == 3


def test_empty_and_bad_arguments() -> None:
    assert SerialExecutor().map(square, []) == []
    with ProcessPoolExecutor(1) as executor:
        assert executor.map(square, []) == []
    with pytest.raises(ValueError, match="max_workers must be >= 0"):
        ProcessPoolExecutor(-1)
    with pytest.raises(ValueError, match="max_in_flight"):
        ProcessPoolExecutor(1, max_in_flight=-2)
