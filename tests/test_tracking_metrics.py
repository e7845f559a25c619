"""CLEAR MOT and IDF1 on toy sequences with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.tracking_metrics import (
    TrackingFrame,
    clear_mot,
    frames_from_tracks,
    identity_scores,
    tracking_metrics,
)


def _f(truth: dict[int, tuple[float, float]], tracks: dict[int, tuple[float, float]]):  # type: ignore[no-untyped-def]
    return TrackingFrame.of(list(truth), list(truth.values()), list(tracks), list(tracks.values()))


def test_perfect_tracking() -> None:
    frames = [_f({1: (0, 0), 2: (5, 0)}, {10: (0.1, 0), 20: (5, 0.3)}) for _ in range(4)]
    m = tracking_metrics(frames)
    assert m.clear.mota == 1.0 and m.clear.id_switches == 0
    assert m.clear.motp_m == pytest.approx(0.2)
    assert (m.clear.true_positives, m.clear.false_positives, m.clear.false_negatives) == (8, 0, 0)
    assert m.identity.idf1 == 1.0 and m.identity.idtp == 8


def test_id_switch_miss_false_positive() -> None:
    frames = [
        _f({1: (0, 0)}, {10: (0, 0)}),
        _f({1: (0, 0)}, {11: (0, 0)}),  # switch 10 -> 11
        _f({1: (0, 0)}, {}),  # miss
        _f({1: (0, 0)}, {11: (0, 0), 12: (3, 3)}),  # 11 again (no new switch), one FP
        _f({1: (0, 0)}, {10: (0.5, 0)}),  # back to 10: a second switch
    ]
    c = clear_mot(frames)
    assert (c.true_positives, c.false_negatives, c.false_positives) == (4, 1, 1)
    assert c.id_switches == 2
    assert c.mota == pytest.approx(1 - (1 + 1 + 2) / 5)
    assert c.motp_m == pytest.approx(0.5 / 4)
    i = identity_scores(frames)
    # tree 1 goes with track 11 (2 frames) or 10 (2 frames): IDTP 2 of 5 truth, 5 track instances
    assert (i.idtp, i.idfn, i.idfp) == (2, 3, 3)
    assert i.idf1 == pytest.approx(4 / 10)


def test_previous_pair_is_kept_over_a_closer_track() -> None:
    frames = [
        _f({1: (0, 0)}, {10: (0.0, 0)}),
        _f({1: (0, 0)}, {10: (0.9, 0), 11: (0.1, 0)}),  # 10 still within 1 m: kept, no switch
    ]
    c = clear_mot(frames)
    assert c.id_switches == 0 and c.false_positives == 1
    assert c.motp_m == pytest.approx(0.9 / 2)


def test_match_distance_and_empty_inputs() -> None:
    frames = [_f({1: (0, 0)}, {10: (1.5, 0)})]
    assert clear_mot(frames).true_positives == 0
    assert clear_mot(frames, match_distance_m=2.0).true_positives == 1
    empty = clear_mot([])
    assert math.isnan(empty.mota) and empty.frames == 0
    only_tracks = tracking_metrics([_f({}, {5: (1, 1)})])
    assert only_tracks.clear.false_positives == 1 and math.isnan(only_tracks.clear.mota)
    assert only_tracks.identity.idfp == 1 and only_tracks.identity.idf1 == 0.0
    with pytest.raises(ValueError, match="match_distance_m"):
        clear_mot(frames, match_distance_m=0.0)


def test_frames_from_tracks_filters_range_and_validates() -> None:
    truth = {0: ([1, 2], [[3.0, 0.0], [16.0, 0.0]]), 1: ([1], [[2.0, 0.0]])}
    tracks = {0: ([7, 8], [[3.1, 0.0], [0.0, 15.5]])}
    frames = frames_from_tracks(tracks, truth, eval_range_m=15.0)
    assert [f.truth_ids.tolist() for f in frames] == [[1], [1]]
    assert [f.track_ids.tolist() for f in frames] == [[7], []]
    with pytest.raises(ValueError, match="unique"):
        TrackingFrame.of([1, 1], [[0, 0], [1, 1]], [], [])
    with pytest.raises(ValueError, match="shape"):
        TrackingFrame.of([1], [[0, 0, 0]], [], [])
    assert np.asarray(tracking_metrics(frames).as_dict()["true_positives"]) == 1
