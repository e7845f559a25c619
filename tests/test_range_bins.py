"""The paper's per-frame, per-range-bin protocol on toy frames with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.range_bins import FramePair, RangeBinConfig, evaluate_frames


def test_counts_and_errors_per_bin() -> None:
    # Frame 1: a tree at 2.5 m found 0.1 m off with 0.02 m diameter error; a tree at 6.2 m missed;
    # a false detection at 4.4 m; a detection 1.2 m from a tree at 8.0 m: no pair (cutoff 1 m),
    # so one false positive at ~9.2 m and one miss at 8.0 m.
    frame1 = FramePair.of(
        [[2.6, 0.0, 0.32], [4.4, 0.0, 0.2], [9.2, 0.0, 0.3]],
        [[2.5, 0.0, 0.30], [6.2, 0.0, 0.25], [8.0, 0.0, 0.3]],
    )
    # Frame 2: a tree at 20 m (outside 15 m) and a detection next to it: both ignored.
    frame2 = FramePair.of([[20.1, 0.0, 0.3]], [[20.0, 0.0, 0.3]])
    report = evaluate_frames([frame1, frame2])
    assert report.frames == 2
    assert len(report.bins) == 15
    by_bin = {int(b.lo_m): b for b in report.bins}
    assert (by_bin[2].matched, by_bin[2].false_positives, by_bin[2].missed) == (1, 0, 0)
    assert by_bin[2].x_error_m[0] == pytest.approx(0.1)
    assert by_bin[2].position_error_m[0] == pytest.approx(0.1)
    assert by_bin[2].diameter_error_m[0] == pytest.approx(0.02)
    assert by_bin[4].false_positives == 1
    assert by_bin[6].missed == 1
    assert by_bin[8].missed == 1
    assert by_bin[9].false_positives == 1
    assert report.totals() == {"matched": 1, "false_positives": 2, "missed": 2}
    assert math.isnan(by_bin[0].recall)
    assert by_bin[2].f1 == 1.0


def test_assignment_is_global_not_greedy() -> None:
    # Greedy nearest-first would pair det 0 with tree 1 (0.4 m) and leave tree 0 unmatched.
    pair = FramePair.of([[3.0, 0.0, 0.3], [3.8, 0.0, 0.3]], [[2.3, 0.0, 0.3], [3.4, 0.0, 0.3]])
    report = evaluate_frames([pair])
    assert report.totals() == {"matched": 2, "false_positives": 0, "missed": 0}


def test_bins_follow_config_and_validation() -> None:
    cfg = RangeBinConfig(bin_m=2.0, eval_range_m=7.0)
    report = evaluate_frames([FramePair.of(np.zeros((0, 3)), [[6.9, 0.0, 0.2]])], cfg)
    assert [(b.lo_m, b.hi_m) for b in report.bins] == [(0, 2), (2, 4), (4, 6), (6, 7.0)]
    assert report.bins[-1].missed == 1
    with pytest.raises(ValueError, match="bin_m"):
        RangeBinConfig(bin_m=0)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        FramePair.of([[1.0, 2.0]], [])
