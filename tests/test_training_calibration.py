"""What training measures for the detector's users: the calibrated score threshold, the validation
errors as the tracker's measurement noise, and the CPU thread setting (exact toy cases)."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.device import THREADS_ENV, resolve_threads, torch_threads
from pipeline.detectors.family import TrainingFrame
from pipeline.detectors.training import TrainConfig
from pipeline.detectors.training.metrics import (
    MIN_PAIRS_FOR_SD,
    EpochMetrics,
    calibrate_score_threshold,
    measurement_sd,
)


def frame(trees: list[tuple[float, float, float]]) -> TrainingFrame:
    import numpy as np

    labels = tuple(TreeDetection(x, y, -1.0, d, 5.0) for x, y, d in trees)
    return TrainingFrame("s", "000000", np.zeros((0, 4), np.float32), labels)


def det(x: float, y: float, d: float, score: float) -> TreeDetection:
    return TreeDetection(x, y, -1.0, d, 5.0, score)


def test_calibrated_threshold_drops_the_low_scoring_false_trees() -> None:
    f = frame([(3.0, 0.0, 0.3), (5.0, 1.0, 0.3)])
    found = [(det(3.0, 0.0, 0.3, 0.9), det(5.0, 1.0, 0.3, 0.6), det(4.0, -2.0, 0.3, 0.2))]
    # Below 0.2 the false tree counts (F1 = 4/5); from 0.25 to 0.6 both trees and nothing else
    # (F1 = 1); above 0.6 one tree is lost. Ties go to the lowest threshold.
    t, f1 = calibrate_score_threshold([f], found, floor=0.1)
    assert t == pytest.approx(0.25)
    assert f1 == pytest.approx(1.0)


def test_calibration_ignores_trees_beyond_its_range_and_keeps_the_floor_without_labels() -> None:
    far = frame([(12.0, 0.0, 0.3)])
    t, f1 = calibrate_score_threshold([far], [(det(12.0, 0.0, 0.3, 0.9),)], floor=0.1)
    assert t == pytest.approx(0.1) and math.isnan(f1)


def test_measurement_sd_is_the_robust_spread_of_the_signed_errors() -> None:
    frames, found = [], []
    for k in range(MIN_PAIRS_FOR_SD):
        sign = 1 if k % 2 else -1
        frames.append(frame([(4.0, 1.0, 0.30)]))
        found.append((det(4.0 + sign * 0.2, 1.0 + 0.1, 0.30 + sign * 0.04, 1.0),))
    sd = measurement_sd(frames, found)
    assert sd is not None
    # |errors| are 0.2, 0.1 (a bias counts) and 0.04 in every pair: sd = 1.4826 * those.
    assert sd == pytest.approx((1.4826 * 0.2, 1.4826 * 0.1, 1.4826 * 0.04))


def test_measurement_sd_needs_enough_pairs_and_has_a_floor() -> None:
    frames = [frame([(4.0, 1.0, 0.3)])] * (MIN_PAIRS_FOR_SD - 1)
    assert measurement_sd(frames, [(det(4.0, 1.0, 0.3, 1.0),)] * len(frames)) is None
    frames = [frame([(4.0, 1.0, 0.3)])] * MIN_PAIRS_FOR_SD
    assert measurement_sd(frames, [(det(4.0, 1.0, 0.3, 1.0),)] * len(frames)) == (0.01,) * 3


def test_epoch_metrics_round_trip_the_new_fields_and_read_old_records() -> None:
    m = EpochMetrics(1, 2.0, 2.0, 0.001, {"total": 1.0}, {"total": 1.5}, (), True,
                     (0.1, 0.2, 0.03), 0.35)  # fmt: skip
    back = EpochMetrics.from_dict(m.as_dict())
    assert back.measurement_sd_m == (0.1, 0.2, 0.03) and back.score_threshold == 0.35
    old = {k: v for k, v in m.as_dict().items() if k not in ("measurement_sd_m", "score_threshold")}
    legacy = EpochMetrics.from_dict(old)
    assert legacy.measurement_sd_m is None and legacy.score_threshold is None


def test_threads_come_from_the_argument_then_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert resolve_threads(None) is None
    assert resolve_threads(3) == 3
    monkeypatch.setenv(THREADS_ENV, "2")
    assert resolve_threads(None) == 2
    assert resolve_threads(1) == 1
    monkeypatch.setenv(THREADS_ENV, "two")
    with pytest.raises(ValueError, match=THREADS_ENV):
        resolve_threads(None)
    with pytest.raises(ValueError, match="num_threads"):
        resolve_threads(0)


def test_torch_threads_sets_and_restores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    before = torch.get_num_threads()
    with torch_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(None) as n:
        assert n == before


def test_train_config_checks_num_threads() -> None:
    assert TrainConfig(num_threads=1).as_dict()["num_threads"] == 1
    assert TrainConfig.from_dict(TrainConfig().as_dict()).num_threads is None
    with pytest.raises(ValueError, match="num_threads"):
        TrainConfig(num_threads=0)


def test_range_bias_is_fitted_along_the_ray_and_removed() -> None:
    from pipeline.detectors.training.metrics import fit_range_bias, remove_range_bias

    k = -0.005  # detections 0.005 r^2 nearer the camera than the trees (0.32 m at 8 m)
    frames, found = [], []
    for i in range(MIN_PAIRS_FOR_SD):
        x, y = 2.0 + 0.6 * i, 0.5 * (-1) ** i
        r = math.hypot(x, y)
        frames.append(frame([(x, y, 0.3)]))
        scale = (r + k * r * r) / r
        found.append((det(x * scale, y * scale, 0.3, 1.0),))
    fitted = fit_range_bias(frames, found)
    # Fitted against the detection's own range (what a loaded model knows): slightly larger.
    assert fitted is not None and fitted == pytest.approx(k, rel=0.1)
    moved = [remove_range_bias(f, fitted) for f in found]
    for f, m in zip(frames, moved, strict=True):
        t = f.trees[0]
        assert math.hypot(m[0].x_m - t.x_m, m[0].y_m - t.y_m) < 0.02
    assert fit_range_bias(frames[:3], found[:3]) is None


def test_epoch_metrics_round_trip_the_range_bias() -> None:
    m = EpochMetrics(1, 2.0, 2.0, 0.001, {"total": 1.0}, {"total": 1.5}, (), True,
                     None, None, -0.004)  # fmt: skip
    assert EpochMetrics.from_dict(m.as_dict()).range_bias_per_m == -0.004
