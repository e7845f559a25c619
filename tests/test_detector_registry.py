"""Detector registry: families by kind, trained detectors from checkpoints, the baseline, devices."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.baseline import BaselineConfig
from pipeline.detectors.base import Detector
from pipeline.detectors.device import DeviceUnavailable, resolve_device
from pipeline.detectors.registry import (
    FAMILIES,
    FamilyUnavailable,
    baseline_detector,
    get_family,
    load_detector,
)
from pipeline.detectors.training import TrainConfig, load_split, train
from pipeline.sparsify import sparsify
from tests.test_training_data import GROUND_Z_M, make_export

TINY = {"x_max_m": 9.6, "y_half_width_m": 3.2, "channels": [8, 16, 32], "score_threshold": 0.05}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("registry")
    config = TrainConfig(epochs=2, batch_size=2, learning_rate=0.01, device="cpu",
                         family_config=TINY)  # fmt: skip
    train([make_export(root)], root / "run", config)
    return root


def test_resolve_device() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device must be one of"):
        resolve_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceUnavailable, match="no usable CUDA device"):
            resolve_device("cuda")


def test_get_family_and_unavailable_kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    assert FAMILIES["pointrcnn"] == "pipeline.detectors.pointrcnn.family:FAMILY"
    assert get_family("bev").kind == "bev"
    with pytest.raises(ValueError, match="unknown detector kind 'yolo'"):
        get_family("yolo")
    monkeypatch.setitem(FAMILIES, "pointrcnn", "pipeline.detectors.no_such_module:FAMILY")
    with pytest.raises(FamilyUnavailable, match="'pointrcnn' is not available"):
        get_family("pointrcnn")


def test_load_detector_detects_like_the_family(run: Path) -> None:
    detector = load_detector(run / "run" / "checkpoint_best.pt")
    assert isinstance(detector, Detector) and detector.name == "bev"
    assert not detector.model.training
    frame = load_split([run / "export"], "val")[0]
    found = detector.detect(frame.points)
    want = detector.family.detect(detector.model, frame.points, detector.config, detector.stats)
    assert found == want
    assert found == detector.detect(frame.points[:, :3])  # intensity is not used by default
    assert list(found) == sorted(found, key=lambda d: -d.score)


def test_dense_frames_are_sparsified_as_in_training(run: Path) -> None:
    detector = load_detector(run / "run" / "checkpoint_best.pt")
    # An organized 720p-like frame on the camera's rays: a wall 6 m ahead, ground below.
    h, w = 72, 128
    fx, fy, cx, cy = detector.intrinsics
    fx, fy, cx, cy = fx / 10, fy / 10, cx / 10, cy / 10
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    ray = np.stack([np.ones_like(u), (cx - u) / fx, (cy - v) / fy], axis=-1)
    depth = np.where(ray[..., 2] < GROUND_Z_M / 6, GROUND_Z_M / ray[..., 2], 6.0)
    dense = (ray * depth[..., None]).astype(np.float32)
    small = load_detector(run / "run" / "checkpoint_best.pt", intrinsics=(fx, fy, cx, cy))
    sparse = sparsify(dense, config=small.preparation.sparsify, fx_px=fx, fy_px=fy, cx_px=cx,
                      cy_px=cy)  # fmt: skip
    np.testing.assert_array_equal(small.sparse_input(dense), sparse)
    assert small.detect(dense) == small.detect(sparse)


def test_load_detector_errors(run: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes((run / "run" / "checkpoint_best.pt").read_bytes()[:64])
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        load_detector(bad)
    with pytest.raises(ValueError, match="does not exist"):
        load_detector(tmp_path / "missing.pt")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceUnavailable):
            load_detector(run / "run" / "checkpoint_best.pt", device="cuda")


def test_baseline_detector_finds_a_dense_trunk() -> None:
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(1, 8, 4000), rng.uniform(-3, 3, 4000),
                              np.full(4000, GROUND_Z_M)])  # fmt: skip
    ang = rng.uniform(math.pi / 2, 3 * math.pi / 2, 3000)
    z = rng.uniform(GROUND_Z_M + 0.6, 2.0, 3000)
    trunk = np.column_stack([4.0 + 0.2 * np.cos(ang), 1.0 + 0.2 * np.sin(ang), z])
    detector = baseline_detector(BaselineConfig(min_cluster_points=500))
    assert isinstance(detector, Detector) and detector.name == "baseline"
    found = detector.detect(np.vstack([ground, trunk]))
    assert len(found) == 1
    t = found[0]
    assert t.x_m == pytest.approx(3.9, abs=0.02) and t.y_m == pytest.approx(1.0, abs=0.02)
    assert t.diameter_m == pytest.approx(0.3, abs=0.02) and t.score == 3000
    with pytest.raises(ValueError, match="points must have shape"):
        detector.detect(np.zeros((5, 2)))
