"""Pose refinement by frame-to-model ICP (pipeline.mapping.refine) and its fuse option."""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation
from sqlmodel import Session

from app.runtime import Runtime
from app.services import ingest, mapping
from app.services.errors import InvalidInput
from app.services.storage import sequence_store
from pipeline.geometry.transforms import apply, invert
from pipeline.mapping.refine import RefineConfig, RefineResult, refine_poses
from pipeline.sim import DriftConfig, generate_sequence
from pipeline.store.layout import POSES_KEY, POSES_REFINED_KEY
from tests.support.pipeline import SMALL_SIM

N_FRAMES = 24
CONFIG = RefineConfig(max_range_m=6.0)
Frames = list[npt.NDArray[np.float32]]


def _scene() -> npt.NDArray[np.float64]:
    """Gently undulating ground (5 cm grid) and eight vertical trunks (3 cm sampling)."""
    xy = np.mgrid[-10:8:0.05, -6:6:0.05].reshape(2, -1).T
    z = 0.1 * np.sin(0.7 * xy[:, 0]) + 0.05 * np.cos(1.3 * xy[:, 1])
    parts = [np.column_stack([xy, z])]
    trunks = [(-6, 3, 0.2), (-3, -2.5, 0.15), (0, 2.8, 0.3), (3, -3, 0.2), (6, 2.5, 0.25),
              (-8, -3, 0.25), (1.5, -4, 0.18), (-4.5, 4.0, 0.22)]  # fmt: skip
    for x, y, r in trunks:
        theta, h = np.meshgrid(np.arange(0, 2 * np.pi, 0.03 / r), np.arange(0, 3, 0.03))
        parts.append(
            np.column_stack(
                [x + r * np.cos(theta.ravel()), y + r * np.sin(theta.ravel()), h.ravel()]
            )
        )
    return np.concatenate(parts)


def _true_poses(n: int) -> npt.NDArray[np.float64]:
    """A camera 1.3 m up walking +x at 0.4 m per frame, swaying and pitched down."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    k = np.arange(n)
    euler = np.column_stack([0.1 * np.sin(k / 6), np.full(n, 0.08), 0.02 * np.sin(k)])
    poses[:, :3, :3] = Rotation.from_euler("zyx", euler).as_matrix()
    poses[:, :3, 3] = np.column_stack([-8 + 0.4 * k, 0.3 * np.sin(k / 5), np.full(n, 1.3)])
    return poses


def _views(world: npt.NDArray[np.float64], poses: npt.NDArray[np.float64]) -> Frames:
    """Camera-frame points within 7 m and a 100 degree field of view, with 5 mm noise."""
    rng = np.random.default_rng(0)
    frames = []
    for pose in poses:
        cam = apply(invert(pose), world)
        seen = (cam[:, 0] > 0.3) & (np.abs(cam[:, 1]) < 1.2 * cam[:, 0])
        cam = cam[seen & (np.hypot(cam[:, 0], cam[:, 1]) < 7.0)]
        frames.append((cam + rng.normal(0.0, 0.005, cam.shape)).astype(np.float32))
    return frames


def _drift(poses: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Smooth world-frame drift growing to 3 degrees of yaw and about 0.4 m."""
    t = np.linspace(0.0, 1.0, len(poses))
    drift = np.tile(np.eye(4), (len(poses), 1, 1))
    drift[:, :3, :3] = Rotation.from_euler("z", (np.radians(3.0) * t**2)[:, None]).as_matrix()
    drift[:, :3, 3] = np.column_stack([0.3 * t**1.5, -0.25 * t**2, 0.1 * t])
    return drift @ poses


def _load(frames: Frames, index: int) -> tuple[npt.NDArray[np.float32], None]:
    return frames[index], None


def _error(poses: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]) -> npt.NDArray:
    return np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)


@pytest.fixture(scope="module")
def walk() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], Frames]:
    truth = _true_poses(N_FRAMES)
    return truth, _drift(truth), _views(_scene(), truth)


@pytest.fixture(scope="module")
def refined(walk: tuple[npt.NDArray, npt.NDArray, Frames]) -> RefineResult:
    _, drifted, frames = walk
    return refine_poses(partial(_load, frames), drifted, CONFIG)


def test_refinement_removes_most_of_the_drift(
    walk: tuple[npt.NDArray, npt.NDArray, Frames], refined: RefineResult
) -> None:
    truth, drifted, _ = walk
    before, after = _error(drifted, truth), _error(refined.poses, truth)
    assert before[-1] > 0.35
    assert after[-1] < before[-1] / 2
    assert np.sqrt(np.mean(after**2)) < np.sqrt(np.mean(before**2)) / 2
    assert not refined.rejected.any()
    assert np.isnan(refined.fitness[0]) and np.all(refined.fitness[1:] > CONFIG.min_fitness)
    assert refined.mean_fitness is not None and refined.mean_fitness > 0.9
    assert np.all(refined.rmse[1:] < CONFIG.max_correspondence_m)
    np.testing.assert_allclose(refined.corrections[0], np.eye(4))
    np.testing.assert_allclose(refined.corrections @ drifted, refined.poses, atol=1e-9)
    rot = refined.poses[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.tile(np.eye(3), (N_FRAMES, 1, 1)),
                               atol=1e-9)  # fmt: skip


def test_refinement_is_deterministic(
    walk: tuple[npt.NDArray, npt.NDArray, Frames], refined: RefineResult
) -> None:
    _, drifted, frames = walk
    progress: list[tuple[int, int]] = []
    again = refine_poses(
        partial(_load, frames), drifted, CONFIG, on_progress=lambda *a: progress.append(a)
    )
    np.testing.assert_array_equal(again.poses, refined.poses)
    np.testing.assert_array_equal(again.fitness, refined.fitness)
    np.testing.assert_array_equal(again.rejected, refined.rejected)
    assert progress == [(k, N_FRAMES) for k in range(1, N_FRAMES + 1)]


def test_true_poses_stay_put(walk: tuple[npt.NDArray, npt.NDArray, Frames]) -> None:
    truth, _, frames = walk
    result = refine_poses(partial(_load, frames), truth[:10], CONFIG)
    assert _error(result.poses, truth[:10]).max() < 0.03


def test_bad_frames_are_rejected_and_keep_the_prediction(
    walk: tuple[npt.NDArray, npt.NDArray, Frames],
) -> None:
    truth, drifted, frames = walk
    n = 8
    bad = list(frames[:n])
    rng = np.random.default_rng(1)
    bad[4] = rng.uniform([0.5, -5.0, 2.0], [6.0, 5.0, 6.0], (3000, 3)).astype(np.float32)  # clutter
    bad[6] = np.full((20, 30, 3), np.nan, np.float32)  # no depth at all
    result = refine_poses(partial(_load, bad), drifted[:n], CONFIG)
    assert result.rejected.tolist() == [False, False, False, False, True, False, True, False]
    assert result.fitness[4] < CONFIG.min_fitness and result.fitness[6] == 0.0
    for k in (4, 6):
        np.testing.assert_allclose(result.poses[k], result.corrections[k - 1] @ drifted[k])
    assert _error(result.poses, truth[:n])[-1] < 0.05


def test_a_single_frame_is_its_own_anchor(walk: tuple[npt.NDArray, npt.NDArray, Frames]) -> None:
    _, drifted, frames = walk
    result = refine_poses(partial(_load, frames), drifted[:1])
    np.testing.assert_array_equal(result.poses, drifted[:1])
    assert result.mean_fitness is None and result.rejected.tolist() == [False]


def _offset(yaw_deg: float, shift_m: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """A world-frame rigid offset: yaw about the camera of frame 1 of the walk, then a shift."""
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    offset[:3, 3] = shift_m
    return offset


@pytest.mark.parametrize("gain", [1.0, 0.5])
def test_a_known_offset_is_recovered_and_the_gain_takes_its_fraction(
    walk: tuple[npt.NDArray, npt.NDArray, Frames], gain: float
) -> None:
    truth, _, frames = walk
    # Frame 1 is reported 8 cm, -4 cm, 2 cm and 1.5 degrees off its true pose about its camera.
    centre = np.eye(4)
    centre[:3, 3] = truth[1, :3, 3]
    turned = centre @ _offset(1.5, (0.08, -0.04, 0.02)) @ invert(centre)
    odometry = truth[:2].copy()
    odometry[1] = turned @ truth[1]
    result = refine_poses(partial(_load, frames), odometry, replace(CONFIG, correction_gain=gain))
    assert result.rejected.tolist() == [False, False]
    # The refined pose lies `gain` of the way from the reported to the true pose.
    moved = result.poses[1, :3, 3] - odometry[1, :3, 3]
    np.testing.assert_allclose(moved, gain * (truth[1, :3, 3] - odometry[1, :3, 3]), atol=0.006)
    left = Rotation.from_matrix(result.poses[1, :3, :3] @ truth[1, :3, :3].T).magnitude()
    assert np.degrees(left) == pytest.approx((1.0 - gain) * 1.5, abs=0.1)


def test_an_empty_first_frame_does_not_stop_the_refinement(
    walk: tuple[npt.NDArray, npt.NDArray, Frames],
) -> None:
    truth, drifted, frames = walk
    n = 8
    blind = [np.full((4, 5, 3), np.nan, np.float32), *frames[1:n]]
    result = refine_poses(partial(_load, blind), drifted[:n], CONFIG)
    # Frame 1 finds no map, keeps its prediction and starts the map; the rest register to it.
    assert result.rejected.tolist() == [False, True] + [False] * (n - 2)
    np.testing.assert_array_equal(result.poses[1], drifted[1])
    assert np.all(result.fitness[2:] > 0.6)
    relative = invert(result.poses[1]) @ result.poses[n - 1]
    expected = invert(truth[1]) @ truth[n - 1]
    np.testing.assert_allclose(relative[:3, 3], expected[:3, 3], atol=0.03)


def test_frames_of_the_wrong_shape_raise_naming_the_frame(
    walk: tuple[npt.NDArray, npt.NDArray, Frames],
) -> None:
    _, drifted, frames = walk
    bad = [frames[0], frames[1], frames[2][:, :2]]
    with pytest.raises(ValueError, match=r"frame 2: points must have shape \(\.\.\., 3\)"):
        refine_poses(partial(_load, bad), drifted[:3], CONFIG)


def _no_frames(index: int) -> tuple[npt.NDArray[np.float32], None]:
    raise AssertionError("poses are checked before any frame is loaded")


@pytest.mark.parametrize(
    ("poses", "match"),
    [
        (np.zeros((0, 4, 4)), "shape"),
        (np.tile(np.eye(4), (3, 1, 1))[:, :3], "shape"),
        (np.eye(4), "shape"),
        (np.where(np.arange(16).reshape(1, 4, 4) == 5, np.nan, np.eye(4)), "NaN"),
        (np.tile(np.diag([2.0, 1.0, 1.0, 1.0]), (2, 1, 1)), r"poses\[0\] rotation"),
        (np.tile(np.diag([1.0, 1.0, -1.0, 1.0]), (2, 1, 1)), "rotation"),
        (np.tile(np.eye(4) + np.eye(4, k=-3), (2, 1, 1)), "bottom row"),
    ],
)
def test_bad_poses_raise(poses: npt.NDArray[np.float64], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        refine_poses(_no_frames, poses)


@pytest.mark.parametrize(
    "changes",
    [
        {"voxel_m": 0.0},
        {"max_correspondence_m": float("nan")},
        {"iterations": 0},
        {"keyframe_every": 1.5},
        {"method": "generalized"},
        {"min_fitness": 1.5},
        {"max_range_m": 20.0},  # not below local_map_radius_m
        {"source_margin_m": 8.0},
        {"max_update_deg": -1.0},
        {"correction_gain": 0.0},
        {"correction_gain": 1.5},
        {"min_fitness": "high"},
        {"source_margin_m": True},
    ],
)
def test_bad_config_raises(changes: dict[str, object]) -> None:
    with pytest.raises(ValueError, match=next(iter(changes))):
        RefineConfig(**changes)  # type: ignore[arg-type]


def test_fuse_service_refines_and_records_it(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    out = tmp_path / "sim"
    generate_sequence(out, replace(SMALL_SIM, drift=DriftConfig(), n_frames=120))
    sequence = ingest.ingest_sequence(
        session, sequences_dir=runtime.settings.sequences_dir, data_dir=data_dir, path=out,
        name="drifted", actor_id=None,
    )  # fmt: skip
    sid = sequence.id or 0
    poses_before = np.asarray(sequence_store(data_dir, sequence).read(POSES_KEY)).tobytes()
    progress: list[tuple[int, int]] = []
    params = mapping.FuseParams(max_range_m=6.0, refine_poses=True)
    sequence = mapping.fuse_sequence(
        session,
        data_dir=data_dir,
        sequence_id=sid,
        params=params,
        actor_id=None,
        on_progress=lambda *a: progress.append(a),
    )
    store = sequence_store(data_dir, sequence)
    refined = np.asarray(store.read(POSES_REFINED_KEY))
    assert refined.shape == (sequence.frame_count, 4, 4)
    assert sequence.map_params["refined"] is True
    assert sequence.map_params["refine"]["voxel_m"] == RefineConfig().voxel_m
    assert np.asarray(store.read(POSES_KEY)).tobytes() == poses_before
    assert 0.0 < sequence.map_params["refine_mean_fitness"] <= 1.0
    assert 0 <= sequence.map_params["refine_rejected_frames"] < sequence.frame_count
    assert progress[-1] == (2 * sequence.frame_count, 2 * sequence.frame_count)
    assert [d for d, _ in progress] == sorted(d for d, _ in progress)

    plain = mapping.FuseParams(max_range_m=6.0)
    sequence = mapping.fuse_sequence(session, data_dir=data_dir, sequence_id=sid, params=plain,
                                     actor_id=None)  # fmt: skip
    assert "refined" not in sequence.map_params
    assert not store.exists(POSES_REFINED_KEY)
    assert sequence.map_params["refine"] == mapping.RefineParams().model_dump()
    inconsistent = mapping.FuseParams(
        refine_poses=True, refine=mapping.RefineParams(max_range_m=20.0)
    )  # local_map_radius_m (15 m) must exceed it
    with pytest.raises(InvalidInput, match="local_map_radius_m"):
        mapping.fuse_sequence(session, data_dir=data_dir, sequence_id=sid, params=inconsistent,
                              actor_id=None)  # fmt: skip
    both = mapping.FuseParams(refine_poses=True, use_provided_map=True)
    with pytest.raises(InvalidInput, match="use_provided_map"):
        mapping.fuse_sequence(session, data_dir=data_dir, sequence_id=sid, params=both,
                              actor_id=None)  # fmt: skip
