"""The tree tracker: Kalman steps, gating and association, birth / confirm / delete rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.detectors.base import TreeDetection
from pipeline.tracking import (
    FieldOfView,
    TrackerConfig,
    TreeTracker,
    associate,
    track_sequence,
)
from pipeline.tracking.kalman import (
    inverse_innovation,
    mahalanobis_sq,
    pack,
    predict,
    unpack,
    update,
)


def _pose(yaw_deg: float = 0.0, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = t
    return pose


def _det(x: float, y: float, w: float = 0.3, score: float = 1.0) -> np.ndarray:
    return np.array([[x, y, -1.3, w, 4.0, score]])


NONE = np.zeros((0, 6))
WIDE = FieldOfView(horizontal_fov_deg=120.0, max_range_m=20.0)


# -- the filter -----------------------------------------------------------------------------
def test_predict_and_update_diagonal_by_hand() -> None:
    x = np.array([[0.0], [0.0], [0.2]])
    p = np.array([[0.04], [0.0], [0.04], [0.01]])
    x1, p1 = predict(x, p, np.array([0.01, 0.0, 0.01, 0.0025]))
    np.testing.assert_allclose(x1, x)
    np.testing.assert_allclose(p1[:, 0], [0.05, 0.0, 0.05, 0.0125])
    r = np.array([0.05, 0.0, 0.05, 0.0125])
    s_inv = inverse_innovation(p1, r)
    np.testing.assert_allclose(s_inv[:, 0], [10.0, 0.0, 10.0, 40.0])
    z = np.array([[1.0], [0.5], [0.3]])
    # d2 = 1 / 0.1 + 0.25 / 0.1 + 0.01 / 0.025
    assert mahalanobis_sq(x1, s_inv, z)[0, 0] == pytest.approx(12.9)
    x2, p2 = update(x1, p1, z, s_inv)  # K = 1/2 everywhere
    np.testing.assert_allclose(x2[:, 0], [0.5, 0.25, 0.25])
    np.testing.assert_allclose(p2[:, 0], [0.025, 0.0, 0.025, 0.00625])


def test_update_with_correlated_position_by_hand() -> None:
    # P = [[2, 1], [1, 2]], R = I: S = [[3, 1], [1, 3]], S^-1 = [[3, -1], [-1, 3]] / 8,
    # K = P S^-1 = [[5, 1], [1, 5]] / 8, y = (8, 0): x += (5, 1); P - K P = [[5, 1], [1, 5]] / 8
    x = np.zeros((3, 1))
    p = pack(np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]]))[:, None]
    s_inv = inverse_innovation(p, np.array([1.0, 0.0, 1.0, 1.0]))
    np.testing.assert_allclose(s_inv[:, 0], [3 / 8, -1 / 8, 3 / 8, 0.5])
    z = np.array([[8.0], [0.0], [2.0]])
    assert mahalanobis_sq(x, s_inv, z)[0, 0] == pytest.approx(24.0 + 2.0)
    x1, p1 = update(x, p, z, s_inv)
    np.testing.assert_allclose(x1[:, 0], [5.0, 1.0, 1.0])
    np.testing.assert_allclose(
        unpack(p1[:, 0]), [[5 / 8, 1 / 8, 0], [1 / 8, 5 / 8, 0], [0, 0, 0.5]]
    )


def test_textbook_update_agrees_with_the_packed_one() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 2, 2))
    full = np.zeros((5, 3, 3))
    full[:, :2, :2] = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    full[:, 2, 2] = rng.uniform(0.01, 0.1, 5)
    r = np.diag([0.02, 0.03, 0.01])
    r[0, 1] = r[1, 0] = 0.005
    x, z = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    s = full + r
    k = full @ np.linalg.inv(s)  # K = P H^T S^-1, H = I
    want_x = x + np.einsum("nij,nj->ni", k, z - x)
    want_p = (np.eye(3) - k) @ full
    s_inv = inverse_innovation(pack(full), pack(r))
    got_x, got_p = update(x.T, pack(full), z.T, s_inv)
    np.testing.assert_allclose(got_x.T, want_x, atol=1e-12)
    np.testing.assert_allclose(unpack(got_p), want_p, atol=1e-12)
    d2 = np.einsum("ni,nij,nj->n", z - x, np.linalg.inv(s), z - x)
    np.testing.assert_allclose(np.diag(mahalanobis_sq(x.T, s_inv, z.T)), d2)


def test_pack_rejects_position_diameter_coupling() -> None:
    bad = np.eye(3)
    bad[0, 2] = bad[2, 0] = 0.1
    with pytest.raises(ValueError, match="block diagonal"):
        pack(bad)


# -- association ----------------------------------------------------------------------------
def test_associate_takes_every_gated_pair_without_conflicts() -> None:
    d2 = np.array([[0.5, 50.0, 9.0], [40.0, 30.0, 1.0]])
    a = associate(d2, 7.8)
    assert a.tracks.tolist() == [0, 1] and a.detections.tolist() == [0, 2]
    assert a.unmatched_tracks.tolist() == [] and a.unmatched_detections.tolist() == [1]


def test_associate_hungarian_on_conflicts_and_gate() -> None:
    # greedy would give track 0 detection 0 (1.0) and leave track 1 with nothing gated;
    # the assignment pairs both: 0-1 (2.0) and 1-0 (1.5)
    d2 = np.array([[1.0, 2.0], [1.5, 99.0]])
    a = associate(d2, 7.8)
    assert list(zip(a.tracks.tolist(), a.detections.tolist(), strict=True)) == [(0, 1), (1, 0)]
    # outside the gate nothing is paired, even when it is the only candidate
    none = associate(np.array([[8.0]]), 7.8)
    assert len(none.tracks) == 0 and none.unmatched_detections.tolist() == [0]
    # the penalty makes confirmed row 1 win detection 0 over tentative row 0
    d2 = np.array([[0.5, 99.0], [1.0, 99.0]])
    assert associate(d2, 7.8).tracks.tolist() == [0]
    assert associate(d2, 7.8, row_penalty=[7.8, 0.0]).tracks.tolist() == [1]


def test_gate_is_the_chi_square_quantile() -> None:
    assert TrackerConfig().gate == pytest.approx(7.814727903251178)
    assert TrackerConfig(gate_probability=0.99, gate_dof=2).gate == pytest.approx(9.21034037)


# -- the rules on scripted scenes -----------------------------------------------------------
def test_birth_confirm_and_world_frame() -> None:
    tracker = TreeTracker(TrackerConfig(min_hits=3), WIDE)
    pose = _pose(90.0, (1.0, 2.0, 1.5))  # looking along world +y
    out = [tracker.step(k, _det(4.0, 1.0), pose) for k in range(3)]
    assert [f.confirmed.tolist() for f in out] == [[False], [False], [True]]
    assert all(f.track_ids.tolist() == [0] for f in out)
    # camera (4, 1) -> world: x = 1 - 1, y = 2 + 4; the bottom at 1.5 - 1.3
    np.testing.assert_allclose(tracker.x, [[0.0, 6.0, 0.3]], atol=1e-12)
    np.testing.assert_allclose(out[2].rows[0, 3:9], [4.0, 1.0, -1.3, 0.3, 4.0, 1.0], atol=1e-12)
    tree_map = tracker.tree_map()
    assert tree_map.ids.tolist() == [0] and tree_map.observations.tolist() == [3]
    assert tree_map.first_frame.tolist() == [0] and tree_map.last_frame.tolist() == [2]
    assert tree_map.diameter_sd_m[0] == pytest.approx(math.sqrt(tracker.P[0, 2, 2]))
    assert tree_map.z_bottom_m[0] == pytest.approx(0.2)


def test_measurement_noise_is_rotated_into_the_world_frame() -> None:
    cfg = TrackerConfig(measurement_sd_m=(0.3, 0.1, 0.05))
    tracker = TreeTracker(cfg, WIDE)
    tracker.step(0, _det(5.0, 0.0), _pose(90.0))
    # the camera's x (0.3 m) lies along world y
    np.testing.assert_allclose(tracker.P[0], np.diag([0.01, 0.09, 0.0025]), atol=1e-15)


def test_gating_starts_a_new_track_for_a_far_detection() -> None:
    tracker = TreeTracker(TrackerConfig(), WIDE)
    tracker.step(0, _det(5.0, 0.0), _pose())
    out = tracker.step(1, _det(5.0, 1.5), _pose())
    assert out.track_ids.tolist() == [0, 1]
    assert out.matched.tolist() == [False, True]


def test_max_age_deletes_a_confirmed_track_inside_the_view() -> None:
    cfg = TrackerConfig(min_hits=2, max_age_frames=4)
    tracker = TreeTracker(cfg, WIDE)
    for k in range(2):
        tracker.step(k, _det(5.0, 0.0), _pose())
    alive = [len(tracker.step(k, NONE, _pose())) for k in range(2, 7)]
    assert alive == [1, 1, 1, 0, 0]  # deleted at the 4th frame without a detection
    assert tracker.tree_map().ids.tolist() == [0]  # still in the map


def test_tentative_tracks_die_after_their_own_max_age() -> None:
    cfg = TrackerConfig(min_hits=3, tentative_max_age_frames=2)
    tracker = TreeTracker(cfg, WIDE)
    tracker.step(0, _det(5.0, 0.0), _pose())
    assert [len(tracker.step(k, NONE, _pose())) for k in (1, 2)] == [1, 0]
    assert len(tracker.tree_map()) == 0


def test_leaving_the_field_of_view_deletes_and_occlusion_keeps() -> None:
    cfg = TrackerConfig(min_hits=2, max_age_frames=100)
    fov = FieldOfView(horizontal_fov_deg=90.0, max_range_m=20.0)
    tracker = TreeTracker(cfg, fov)
    # tree A at world (6, 2), tree B at (10, 0.5) behind tree C at (4, 0.2) from the camera
    for k in range(3):
        pose = _pose(0.0, (0.0, 0.0, 0.0))
        tracker.step(k, np.vstack([_det(6.0, 2.0), _det(10.0, 0.5), _det(4.0, 0.2)]), pose)
    assert tracker.confirmed.tolist() == [True, True, True]
    # B is occluded (no detections) for 50 frames while the camera stands still: kept
    for k in range(3, 53):
        out = tracker.step(k, np.vstack([_det(6.0, 2.0), _det(4.0, 0.2)]), _pose())
    assert out.track_ids.tolist() == [0, 1, 2]
    assert out.matched.tolist() == [True, False, True]
    # it reappears and keeps its id
    out = tracker.step(53, np.vstack([_det(6.0, 2.0), _det(10.0, 0.5), _det(4.0, 0.2)]), _pose())
    assert out.track_ids.tolist() == [0, 1, 2] and out.matched.all()
    # the camera walks to x = 5: A at (1, 2) in the camera frame is 63 deg off the axis,
    # outside the 45 deg half view (plus its radius), C is behind: both go at once
    out = tracker.step(54, _det(5.0, 0.5), _pose(0.0, (5.0, 0.0, 0.0)))
    assert out.track_ids.tolist() == [1]
    assert sorted(tracker.tree_map().ids.tolist()) == [0, 1, 2]


def test_detections_outside_the_view_are_ignored() -> None:
    fov = FieldOfView(horizontal_fov_deg=60.0, max_range_m=10.0)
    tracker = TreeTracker(TrackerConfig(min_score=0.5), fov)
    dets = np.vstack(
        [_det(12.0, 0.0), _det(-1.0, 0.0), _det(2.0, 3.0), _det(5.0, 0.0, score=0.2),
         _det(5.0, 1.0)]
    )  # fmt: skip
    out = tracker.step(0, dets, _pose())
    np.testing.assert_allclose(out.rows[:, 3:5], [[5.0, 1.0]])


def test_field_of_view_from_intrinsics_and_contains() -> None:
    fov = FieldOfView.from_intrinsics(528.0, 1280, max_range_m=15.0)
    assert fov.horizontal_fov_deg == pytest.approx(math.degrees(2 * math.atan(640 / 528)))
    inside = fov.contains([5.0, 5.0, -1.0, 16.0], [0.0, 6.5, 0.0, 0.0], [0.2, 0.2, 0.2, 0.2])
    assert inside.tolist() == [True, False, False, False]
    # the trunk's edge counts: centre just outside the half angle, its radius inside
    half = math.radians(fov.horizontal_fov_deg / 2)
    x, y = 5 * math.cos(half + 0.01), 5 * math.sin(half + 0.01)
    assert fov.contains([x], [y], [0.2]).tolist() == [True]
    assert fov.contains([x], [y], [0.0]).tolist() == [False]
    tracker = TreeTracker(fov=fov)
    assert tracker._in_view(np.array([x]), np.array([y]), np.array([0.2])).tolist() == [True]


def test_track_sequence_takes_tree_detections_and_checks_inputs() -> None:
    dets = {k: (TreeDetection(5.0, 0.0, -1.3, 0.3, 4.0, 0.9),) for k in range(4)}
    result = track_sequence(dets, np.repeat(np.eye(4)[None], 5, axis=0), fov=WIDE)
    assert [f.frame for f in result.frames] == [0, 1, 2, 3, 4]
    assert len(result.tree_map) == 1 and result.tree_map.observations.tolist() == [4]
    assert result.frames[3].detections()[0] == TreeDetection(5.0, 0.0, -1.3, 0.3, 4.0, 0.9)
    assert result.tracks_array().shape == (5, 10)
    with pytest.raises(ValueError, match="without a pose"):
        track_sequence({7: ()}, np.repeat(np.eye(4)[None], 2, axis=0))
    tracker = TreeTracker()
    tracker.step(3, NONE, _pose())
    with pytest.raises(ValueError, match="frames must increase"):
        tracker.step(3, NONE, _pose())
    with pytest.raises(ValueError, match=r"\(M, 6\)"):
        tracker.step(4, np.zeros((2, 3)), _pose())
    with pytest.raises(ValueError, match="4, 4"):
        tracker.step(5, NONE, np.eye(3))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"measurement_sd_m": (0.1, 0.0, 0.1)}, "measurement_sd_m"),
        ({"process_sd_m": (0.1, -1.0, 0.1)}, "process_sd_m"),
        ({"gate_probability": 1.0}, "gate_probability"),
        ({"min_hits": 0}, "min_hits"),
        ({"max_age_frames": 2.5}, "max_age_frames"),
        ({"min_score": math.nan}, "min_score"),
    ],
)
def test_config_validation(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TrackerConfig(**kwargs)  # type: ignore[arg-type]


def test_field_of_view_validation() -> None:
    with pytest.raises(ValueError, match="horizontal_fov_deg"):
        FieldOfView(horizontal_fov_deg=180.0)
    with pytest.raises(ValueError, match="max_range_m"):
        FieldOfView(max_range_m=0.0)
