"""The compiled DBSCAN's internals: thread counts, parts of the connectivity step, the border
step's two paths, the exact squared-distance bound and the grid's limits."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from pipeline.cluster import dbscan as module
from pipeline.cluster.dbscan import dbscan, dbscan_memory_bytes
from pipeline.cluster.dbscan_grid import build_grid, eps_squared_bound
from tests.test_dbscan import _assert_same_clustering


def _forest_like(seed: int) -> np.ndarray:
    """Clumps, chains and a sheet spread along x, so that clusters cross many parts."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 6, 1500)
    chain = np.column_stack([t, 0.3 * np.sin(3 * t), 0.1 * t]) + rng.normal(0, 0.015, (1500, 3))
    clumps = [rng.normal([x, 1.0, 0.5], 0.04, size=(150, 3)) for x in np.arange(0, 6, 0.4)]
    sheet = np.column_stack([rng.uniform(0, 6, 1500), rng.uniform(-1, 0, 1500), np.zeros(1500)])
    noise = rng.uniform([0, -1, -0.5], [6, 1.5, 1.5], size=(800, 3))
    return np.vstack([chain, *clumps, sheet, noise])


def test_same_labels_for_any_thread_count_and_parts(monkeypatch: pytest.MonkeyPatch) -> None:
    points = _forest_like(20)
    expected = dbscan(points, eps_m=0.1, min_samples=6)
    threads = numba.get_num_threads()
    monkeypatch.setattr(module, "_MIN_PART_COLUMNS", 1)
    monkeypatch.setattr(module, "_PARALLEL_MIN_POINTS", 0)
    try:
        for n_threads in sorted({1, threads}):
            numba.set_num_threads(n_threads)
            for parts in (1, 3, 50):
                monkeypatch.setattr(module, "_PARTS_PER_THREAD", parts)
                got = dbscan(points, eps_m=0.1, min_samples=6)
                np.testing.assert_array_equal(got.labels, expected.labels)
                np.testing.assert_array_equal(got.core, expected.core)
    finally:
        numba.set_num_threads(threads)
    _assert_same_clustering(points, 0.1, 6)


@pytest.mark.parametrize("kept", [0, 2])
def test_border_points_found_by_walking_the_grid(
    monkeypatch: pytest.MonkeyPatch, kept: int
) -> None:
    """With few (or no) neighbours kept, border points walk their block again: same labels."""
    points = _forest_like(21)
    expected = dbscan(points, eps_m=0.1, min_samples=8)
    monkeypatch.setattr(module, "_KEPT_NEIGHBOURS", kept)
    walked = dbscan(points, eps_m=0.1, min_samples=8)
    np.testing.assert_array_equal(walked.labels, expected.labels)
    np.testing.assert_array_equal(walked.core, expected.core)
    _assert_same_clustering(points, 0.1, 8)


def test_border_tie_goes_to_the_lowest_input_index() -> None:
    """A border point exactly between two core points of different clusters joins the cluster of
    the one that comes first in the input."""
    left = np.array([[-1.0, 0, 0], [-2.0, 0, 0], [-1.5, 0.5, 0]])
    right = -left
    middle = np.zeros((1, 3))
    for first, second, expected_side in ((left, right, 0), (right, left, 0)):
        points = np.vstack([first, second, middle])
        result = dbscan(points, eps_m=1.0, min_samples=4)
        assert not result.core[-1]
        assert result.labels[-1] == result.labels[expected_side] == 0
        assert result.n_clusters == 2


@pytest.mark.parametrize("eps", [0.1, 0.3, 1.0, 1e-3, 7.25, math.pi])
def test_eps_squared_bound_is_exact(eps: float) -> None:
    t = eps_squared_bound(eps)
    assert math.sqrt(t) <= eps
    assert math.sqrt(math.nextafter(t, math.inf)) > eps


def test_too_many_cells_is_a_clear_error() -> None:
    points = np.array([[0.0, 0.0, 0.0], [1e7, 1e7, 1e7]])
    with pytest.raises(ValueError, match="too many cells"):
        dbscan(points, eps_m=1e-3, min_samples=2)


def test_memory_bound_covers_the_grid() -> None:
    points = _forest_like(22)
    grid = build_grid(points, 0.1)
    bound = dbscan_memory_bytes(len(points), grid.n_cells, 10)
    assert grid.nbytes < bound
    assert bound < 200 * len(points) + 100 * grid.n_cells


def test_small_inputs_run_on_one_thread_and_restore_the_count() -> None:
    threads = numba.get_num_threads()
    points = _forest_like(23)
    assert len(points) < module._PARALLEL_MIN_POINTS
    small = dbscan(points, eps_m=0.1, min_samples=6)
    assert numba.get_num_threads() == threads
    _assert_same_clustering(points, 0.1, 6)
    assert small.n_clusters > 1
