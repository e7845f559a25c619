"""The clustering benchmark's comparators and maps (the benchmark itself is run by hand)."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest

from benchmarks import clustering, maps


def test_missing_comparator_stops_the_benchmark(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = (("open3d", "open3d"), ("no_such_comparator_xyz", "no-such-comparator-xyz"))
    monkeypatch.setattr(clustering, "COMPARATORS", missing)
    with pytest.raises(SystemExit) as stopped:
        clustering.comparator_versions()
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert "no-such-comparator-xyz is not installed: pip install -e '.[bench]'" in err


def test_installed_comparators_are_named_with_their_versions() -> None:
    pytest.importorskip("dbscan")
    versions = clustering.comparator_versions()
    assert versions == {
        "open3d": importlib.metadata.version("open3d"),
        "dbscan": importlib.metadata.version("dbscan"),
    }


def test_dense_forest_is_seeded_and_exactly_sized() -> None:
    first = maps.dense_forest(20_000, seed=3)
    assert first.shape == (20_000, 3)
    assert first.dtype == np.float32
    np.testing.assert_array_equal(first, maps.dense_forest(20_000, seed=3))
    assert not np.array_equal(first, maps.dense_forest(20_000, seed=4))
    assert np.all(np.isfinite(first))
