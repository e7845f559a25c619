"""The evaluation report: detectors and a tracker on toy frames with known counts; its files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.detectors.base import TreeDetection
from pipeline.evaluation.report import build_report, write_report
from pipeline.evaluation.truth import FrameTruth, TruthTrees
from pipeline.tracking import FieldOfView, TrackerConfig, track_sequence

# Two trees seen from a camera at the world origin looking along +x (camera = world frame).
TREES = np.array([[3.5, 0.2, 0.3], [7.5, -1.0, 0.4]])


def _truth(n_frames: int) -> dict[int, FrameTruth]:
    return {
        k: FrameTruth(np.array([1, 2]), TREES.copy(), np.array([100, 100]), "labels")
        for k in range(n_frames)
    }


def _world() -> TruthTrees:
    return TruthTrees(
        ids=np.array([1, 2]), x_m=TREES[:, 0].copy(), y_m=TREES[:, 1].copy(),
        diameter_m=TREES[:, 2].copy(), height_m=np.full(2, 10.0),
    )  # fmt: skip


def _det(x: float, y: float, d: float) -> TreeDetection:
    return TreeDetection(x, y, -1.3, d, 4.0, 1.0)


def _report(n_frames: int = 4):  # type: ignore[no-untyped-def]
    exact = {k: (_det(3.5, 0.2, 0.3), _det(7.5, -1.0, 0.4)) for k in range(n_frames)}
    # "noisy": tree 1 off by 0.1 m in x (matched), tree 2 missed, a false tree at 12.2 m
    noisy = {k: (_det(3.6, 0.2, 0.5), _det(12.2, 0.0, 0.2)) for k in range(n_frames)}
    noisy.pop(0)  # frame 0 has no entry: nothing found there
    tracks = track_sequence(
        exact, np.repeat(np.eye(4)[None], n_frames, axis=0), TrackerConfig(min_hits=2),
        fov=FieldOfView(90.0, 15.0),
    )  # fmt: skip
    return build_report(
        truth=_truth(n_frames),
        detections={"exact": exact, "noisy": noisy},
        tracking={"tracker": tracks},
        world_truth=_world(),
        path_xy=[[0.0, 0.0], [1.0, 0.0]],
        title="toy",
        metadata={"sequence": "toy"},
    )


def test_counts_per_bin_and_errors() -> None:
    report = _report()
    assert report.frames == (0, 1, 2, 3)
    exact, noisy, tracker = report.methods
    assert exact.bins.totals() == {"matched": 8, "false_positives": 0, "missed": 0}
    assert exact.bins.bins[3].matched == 4 and exact.bins.bins[7].matched == 4
    # noisy: frame 0 empty (2 missed); frames 1-3: 1 matched, 1 missed, 1 false each
    assert noisy.bins.totals() == {"matched": 3, "false_positives": 3, "missed": 5}
    assert noisy.bins.bins[12].false_positives == 3
    assert noisy.bins.bins[3].x_error_m[0] == pytest.approx(0.1)
    assert noisy.bins.bins[3].diameter_error_m[0] == pytest.approx(0.2)
    # tracker: confirmed from frame 1 (min_hits 2): frame 0 misses both
    assert tracker.kind == "tracker"
    assert tracker.bins.totals() == {"matched": 6, "false_positives": 0, "missed": 2}
    assert tracker.tracking is not None
    assert tracker.tracking.clear.id_switches == 0
    assert tracker.tracking.clear.mota == pytest.approx(6 / 8)
    assert tracker.tracking.identity.idf1 == pytest.approx(2 * 6 / (2 * 6 + 0 + 2))
    ev = tracker.tree_map_eval
    assert ev is not None and ev.all_trees.found == 2 and ev.all_trees.false == 0
    assert ev.near_path is not None and ev.near_path.truth_trees == 2
    np.testing.assert_allclose(ev.position_error_m, [0.0, 0.0], atol=1e-12)


def test_write_report_files(tmp_path: Path) -> None:
    files = write_report(tmp_path / "out", _report())
    assert sorted(files) == sorted(
        ["report.json", "range_bins.csv", "totals.csv", "tracking_metrics.csv",
         "tree_map_scores.csv", "tree_map_pairs.csv", "tree_map.png", "counts_per_range.png",
         "errors_per_range.png"]
    )  # fmt: skip
    doc = json.loads(files["report.json"].read_text())
    assert doc["title"] == "toy" and doc["frames"] == 4 and doc["truth_trees"] == 2
    assert doc["protocol"] == {
        "bin_m": 1.0, "eval_range_m": 15.0, "match_distance_m": 1.0, "near_path_m": 7.0,
    }  # fmt: skip
    names = [m["name"] for m in doc["methods"]]
    assert names == ["exact", "noisy", "tracker"]
    assert doc["methods"][1]["totals"] == {"matched": 3, "false_positives": 3, "missed": 5}
    assert doc["methods"][0]["bins"][0]["median_x_error_m"] is None  # NaN -> null
    assert doc["methods"][2]["tree_map"]["near_path"]["found"] == 2
    rows = list(csv.DictReader(files["range_bins.csv"].read_text().splitlines()))
    assert len(rows) == 3 * 15 and rows[0]["method"] == "exact"
    totals = list(csv.DictReader(files["totals.csv"].read_text().splitlines()))
    assert [r["false_positives"] for r in totals] == ["0", "3", "0"]
    for name in ("tree_map.png", "counts_per_range.png", "errors_per_range.png"):
        assert files[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_build_report_validates() -> None:
    with pytest.raises(ValueError, match="at least one detector"):
        build_report(truth=_truth(1))
    with pytest.raises(ValueError, match="truth"):
        build_report(truth={}, detections={"a": {}})
    with pytest.raises(ValueError, match="TreeDetection"):
        build_report(truth=_truth(1), detections={"a": {0: [(1.0, 2.0)]}})
    rows = build_report(
        truth=_truth(1), detections={"a": {0: np.array([[3.5, 0.2, -1.3, 0.3, 4.0, 1.0]])}},
        world_truth=TREES,
    )  # fmt: skip
    assert rows.methods[0].bins.totals()["matched"] == 1
    assert rows.world_truth is not None and rows.world_truth.ids.tolist() == [0, 1]
