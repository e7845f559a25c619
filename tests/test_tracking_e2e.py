"""End to end on a tiny simulated walk: baseline per frame -> tracker -> evaluation report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.baseline import BaselineConfig, detect_frame
from pipeline.detectors.base import TreeDetection
from pipeline.evaluation.report import build_report, write_report
from pipeline.evaluation.truth import frame_truth, world_trees
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence
from pipeline.tracking import FieldOfView, TrackerConfig, track_sequence, write_tree_map_csv

SIM = SimConfig(
    seed=4,
    scene=SceneConfig(layout="rows", plot_size_m=16.0, row_tree_spacing_m=3.0, row_spacing_m=4.0),
    camera=CameraIntrinsics().resized(160, 90),
    n_frames=160,
    frame_stride=8,
    drift=None,
)


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("walk") / "seq"
    generate_sequence(root, SIM)
    return root


def test_baseline_tracker_evaluation(walk: Path, tmp_path: Path) -> None:
    seq = read_sequence_folder(walk)
    cfg = BaselineConfig(min_cluster_points=50)  # 160 x 90 frames: small clusters
    detections = {
        i: tuple(
            TreeDetection.from_box(d.box, d.point_count)
            for d in detect_frame(seq.load_frame(i).points, cfg)
        )
        for i in range(len(seq))
    }
    assert sum(len(d) for d in detections.values()) > 0
    cal = seq.calibration
    fov = FieldOfView.from_intrinsics(cal.fx_px, cal.image_width_px, max_range_m=15.0)
    # the baseline's boxes are off by tens of centimetres: a wider R than the default
    tracker_cfg = TrackerConfig(measurement_sd_m=(0.3, 0.2, 0.2))
    result = track_sequence(detections, seq.poses, tracker_cfg, fov=fov)
    assert [f.frame for f in result.frames] == list(range(len(seq)))
    # every live track is inside the view of its frame
    for f in result.frames:
        assert np.all(fov.contains(f.rows[:, 3], f.rows[:, 4], f.rows[:, 6]))
    assert len(result.tree_map) >= 1

    truth = frame_truth(walk)
    report = build_report(
        truth=truth,
        detections={"baseline": detections},
        tracking={"tracker": result},
        world_truth=world_trees(walk),
        path_xy=seq.poses[:, :2, 3],
        title="tiny walk",
    )
    baseline, tracker = report.methods
    assert baseline.bins.totals()["matched"] > 0
    assert tracker.bins.totals()["matched"] > 0
    assert tracker.tracking is not None and tracker.tracking.clear.true_positives > 0
    ev = tracker.tree_map_eval
    assert ev is not None and ev.all_trees.found >= 1
    assert ev.all_trees.position_error_m[0] < 1.0
    files = write_report(tmp_path / "report", report)
    doc = json.loads(files["report.json"].read_text())
    assert [m["name"] for m in doc["methods"]] == ["baseline", "tracker"]
    assert doc["frames"] == len(seq)
    csv_text = write_tree_map_csv(tmp_path / "tree_map.csv", result.tree_map).read_text()
    assert len(csv_text.splitlines()) == len(result.tree_map) + 1
