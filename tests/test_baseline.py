"""The single-frame DBSCAN baseline detector."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.baseline import BaselineConfig, detect_frame, detect_sequence, detections_to_array


def _frame(rng: np.random.Generator, trunk_x: float, noise_m: float) -> np.ndarray:
    ground = np.column_stack(
        [rng.uniform(0.5, 12, 20000), rng.uniform(-6, 6, 20000), np.full(20000, -1.4)]
    )
    angle = rng.uniform(np.pi / 2, 3 * np.pi / 2, 4000)  # the side facing the camera
    z = rng.uniform(-1.4, 2.0, 4000)
    trunk = np.column_stack([trunk_x + 0.15 * np.cos(angle), 1.0 + 0.15 * np.sin(angle), z])
    trunk[:, 0] += rng.normal(0, noise_m, len(trunk))
    return np.vstack([ground, trunk, np.full((50, 3), np.nan)])


def test_near_trunk_detected_with_its_box() -> None:
    rng = np.random.default_rng(0)
    found = detect_frame(_frame(rng, 3.0, 0.005), BaselineConfig(min_cluster_points=1000))
    assert len(found) == 1
    box = found[0].box
    assert box.x == pytest.approx(2.92, abs=0.05)
    assert box.y == pytest.approx(1.0, abs=0.05)
    assert box.dz == pytest.approx(2.9, abs=0.2)  # the bottom 0.5 m go with the ground plane
    assert found[0].point_count > 1000


def test_size_threshold_and_range_limit() -> None:
    rng = np.random.default_rng(1)
    frame = _frame(rng, 9.0, 0.005)
    assert len(detect_frame(frame, BaselineConfig(min_cluster_points=1000))) == 1
    assert detect_frame(frame, BaselineConfig(min_cluster_points=5000)) == ()
    assert detect_frame(frame, BaselineConfig(min_cluster_points=1000, max_range_m=8.0)) == ()


def test_sequence_and_array() -> None:
    rng = np.random.default_rng(2)
    frames = [_frame(rng, 3.0, 0.005), np.full((10, 3), np.nan)]
    cfg = BaselineConfig(min_cluster_points=1000)
    per_frame = detect_sequence(frames.__getitem__, [0, 1], config=cfg)
    assert [len(f) for f in per_frame] == [1, 0]
    arr = detections_to_array([0, 1], per_frame)
    assert arr.shape == (1, 9)
    assert arr[0, 0] == 0
    with pytest.raises(ValueError, match="max_range_m"):
        BaselineConfig(max_range_m=0)
