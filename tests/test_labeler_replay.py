"""What the detections layer and the replay load through the services, on a scripted sequence.

The camera walks along world +y (its x axis, yaw 90 deg) from (10, 20, 1.5); two trees stand at
world (9, 24) and (12, 26). Every frame's detection run sees both exactly, so every world answer
is known.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session, select

from app.models import DetectionRun, Frame, Sequence, SequenceStatus
from app.runtime import Runtime
from app.services import tracking as tracking_service
from app.services.errors import InvalidInput, NotFound
from labeler.replay import (
    detection_run_options,
    frame_points,
    load_replay,
    option_run_id,
    tracks_by_frame_world,
    tree_map_world,
)
from pipeline.detectors.base import TreeDetection, detections_to_array
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import POSES_KEY, detection_run_key, frame_key

WORLD = ((9.0, 24.0, 0.30), (12.0, 26.0, 0.45))  # x, y, diameter (m)
GROUND_Z = 0.0
FRAMES = 6
STEP_M = 0.25
CALIBRATION = {"fx": 200.0, "fy": 200.0, "cx": 160.0, "cy": 90.0, "image_width": 320,
               "image_height": 180, "baseline": 0.12}  # fmt: skip


def pose(k: int) -> np.ndarray:
    p = np.eye(4)
    p[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # camera x -> world y, camera y -> world -x
    p[:3, 3] = (10.0, 20.0 + k * STEP_M, 1.5)
    return p


def camera_rows(k: int) -> list[TreeDetection]:
    inverse = np.linalg.inv(pose(k))
    out = []
    for x, y, d in WORLD:
        cx, cy, cz, _ = inverse @ np.array([x, y, GROUND_Z, 1.0])
        out.append(TreeDetection(float(cx), float(cy), float(cz), d, 5.0, score=0.9))
    return out


def scripted(session: Session, data_dir: Path, name: str = "walk", folder: str = "7") -> Sequence:
    sequence = Sequence(
        name=name, status=SequenceStatus.ready, frame_count=FRAMES,
        storage_dir=f"sequences/{folder}", calibration=CALIBRATION,
    )  # fmt: skip
    session.add(sequence)
    session.commit()
    store = ArrayStore(data_dir / f"sequences/{folder}")
    store.write(POSES_KEY, np.stack([pose(k) for k in range(FRAMES)]))
    for k in range(FRAMES):  # a 3-point frame, one point NaN (no depth)
        points = np.array([[2.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [4.0, 1.0, -1.5]], np.float32)
        store.write(frame_key("frames", k, "points"), points)
    run = DetectionRun(
        sequence_id=sequence.id or 0, detector="baseline", kind="baseline",
        frames=list(range(FRAMES)), array_key="", detection_count=2 * FRAMES,
    )  # fmt: skip
    session.add(run)
    session.flush()
    run.array_key = detection_run_key(run.id or 0)
    store.write(
        run.array_key,
        detections_to_array(list(range(FRAMES)), [tuple(camera_rows(k)) for k in range(FRAMES)]),
    )
    session.commit()
    return sequence


def _run_id(session: Session, sequence: Sequence) -> int:
    run = session.exec(select(DetectionRun).where(DetectionRun.sequence_id == sequence.id)).one()
    return int(run.id or 0)


def test_options_list_the_runs(runtime: Runtime, session: Session) -> None:
    sequence = scripted(session, runtime.settings.data_dir)
    options = detection_run_options(runtime.engine, sequence_id=sequence.id or 0)
    assert len(options) == 1
    o = options[0]
    assert (o.detector, o.frame_count, o.detection_count) == ("baseline", FRAMES, 2 * FRAMES)
    assert o.describe() == f"#{o.run_id} baseline · {2 * FRAMES} detections"
    assert option_run_id(o.describe()) == o.run_id
    assert option_run_id("(no detection runs)") is None


def test_detections_reach_the_world_frame(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    run_id = _run_id(session, sequence)
    replay = load_replay(runtime.engine, data_dir, sequence_id=sequence.id or 0, run_id=run_id)
    assert replay.frame_count == FRAMES and replay.poses.shape == (FRAMES, 4, 4)
    assert replay.track_run_id is None and replay.tracks == {} and len(replay.tree_map) == 0
    assert sorted(replay.detections) == list(range(FRAMES))
    for k in range(FRAMES):
        rows = replay.detections[k]
        np.testing.assert_allclose(rows[:, [0, 1, 3]], WORLD, atol=1e-9)
        np.testing.assert_allclose(rows[:, 2], GROUND_Z, atol=1e-9)
        np.testing.assert_allclose(rows[:, [4, 5]], [[5.0, 0.9]] * 2)
    assert replay.all_detections().shape == (2 * FRAMES, 6)


def test_tracks_and_tree_map_of_the_run(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    run_id = _run_id(session, sequence)
    track_run = tracking_service.track(
        session, data_dir=data_dir, sequence_id=sequence.id or 0, model="baseline", actor_id=None
    )
    assert track_run.detection_run_id == run_id
    replay = load_replay(runtime.engine, data_dir, sequence_id=sequence.id or 0, run_id=run_id)
    assert replay.track_run_id == track_run.id
    # confirmed from the third detection (min_hits 3): frames 2.. list both trees
    assert sorted(replay.tracks) == list(range(2, FRAMES))
    for k in range(2, FRAMES):
        tracks = replay.tracks[k]
        assert tracks.shape == (2, 7) and len(set(tracks[:, 0])) == 2
        got = sorted(map(tuple, tracks[:, [1, 2, 4]]))
        np.testing.assert_allclose(got, sorted(WORLD), atol=1e-6)
        np.testing.assert_allclose(tracks[:, 3], GROUND_Z, atol=1e-9)
    trees = replay.tree_map
    assert trees.shape == (2, 6)
    np.testing.assert_allclose(sorted(map(tuple, trees[:, [1, 2, 4]])), sorted(WORLD), atol=1e-6)
    np.testing.assert_allclose(trees[:, [3, 5]], [[GROUND_Z, 5.0]] * 2, atol=1e-9)


def test_frame_points_in_the_world_frame_thinned(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    sid = sequence.id or 0
    pts = frame_points(runtime.engine, data_dir, sequence_id=sid, index=2, pose=pose(2), budget=10)
    np.testing.assert_allclose(pts, [[10.0, 22.5, 1.5], [9.0, 24.5, 0.0]], atol=1e-6)
    # budget 2: every 2nd stored point (0 and 2); budget 1: every 3rd (point 0 only)
    two = frame_points(runtime.engine, data_dir, sequence_id=sid, index=2, pose=pose(2), budget=2)
    np.testing.assert_allclose(two, [[10.0, 22.5, 1.5], [9.0, 24.5, 0.0]], atol=1e-6)
    one = frame_points(runtime.engine, data_dir, sequence_id=sid, index=2, pose=pose(2), budget=1)
    np.testing.assert_allclose(one, [[10.0, 22.5, 1.5]], atol=1e-6)
    with pytest.raises(InvalidInput, match="frame 6"):
        frame_points(runtime.engine, data_dir, sequence_id=sid, index=6, pose=pose(0), budget=10)


def test_bad_runs_are_refused(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    first = scripted(session, data_dir)
    other = scripted(session, data_dir, name="other", folder="8")
    run_id = _run_id(session, first)
    with pytest.raises(InvalidInput, match="another sequence"):
        load_replay(runtime.engine, data_dir, sequence_id=other.id or 0, run_id=run_id)
    with pytest.raises(NotFound):
        load_replay(runtime.engine, data_dir, sequence_id=first.id or 0, run_id=9999)
    bare = load_replay(runtime.engine, data_dir, sequence_id=first.id or 0, run_id=None)
    assert bare.run_id is None and bare.frame_count == FRAMES and bare.detections == {}


def test_pure_track_and_tree_map_rows() -> None:
    poses = np.stack([pose(0), pose(1)])
    # frame, id, confirmed, matched, x y z_bottom diameter height score (camera frame)
    tracks = np.array([
        [0, 1, 1, 1, 4.0, 1.0, -1.5, 0.3, 5.0, 0.9],
        [0, 2, 0, 1, 6.0, -2.0, -1.5, 0.45, 5.0, 0.9],  # tentative: not shown
        [1, 1, 1, 1, 3.75, 1.0, -1.4, 0.3, 4.0, 0.8],
    ])  # fmt: skip
    by_frame = tracks_by_frame_world(tracks, poses)
    assert sorted(by_frame) == [0, 1]
    np.testing.assert_allclose(by_frame[0], [[1, 9.0, 24.0, 0.0, 0.3, 5.0, 0.9]], atol=1e-12)
    np.testing.assert_allclose(by_frame[1], [[1, 9.0, 24.0, 0.1, 0.3, 4.0, 0.8]], atol=1e-12)
    tree_rows = np.array([[1, 9.0, 24.0, 0.3, 0.01, 2, 0, 1], [7, 1.0, 2.0, 0.2, 0.0, 3, 0, 1]])
    trees = tree_map_world(tree_rows, by_frame)
    np.testing.assert_allclose(trees[0], [1, 9.0, 24.0, 0.05, 0.3, 4.5], atol=1e-12)
    np.testing.assert_allclose(trees[1], [7, 1.0, 2.0, 0.05, 0.2, 4.5], atol=1e-12)  # no track
    with pytest.raises(ValueError, match="no camera pose"):
        tracks_by_frame_world(np.array([[5, 1, 1, 1, 0, 0, 0, 0.3, 5, 1]]), poses)


def test_poses_from_the_frame_rows_when_the_store_has_none(
    runtime: Runtime, session: Session
) -> None:
    """As the trajectory: without stored poses, the frames' pose rows; NaN for a frame with none."""
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    ArrayStore(data_dir / "sequences/7").delete(POSES_KEY)
    for k in range(FRAMES - 1):  # the last frame has no row
        session.add(
            Frame(sequence_id=sequence.id or 0, index=k, timestamp_s=0.1 * k,
                  pose=pose(k).reshape(-1).tolist())
        )  # fmt: skip
    session.commit()
    bare = load_replay(runtime.engine, data_dir, sequence_id=sequence.id or 0, run_id=None)
    np.testing.assert_allclose(bare.poses[: FRAMES - 1], [pose(k) for k in range(FRAMES - 1)])
    assert np.all(np.isnan(bare.poses[FRAMES - 1]))
    # the run has detections on the unposed frame: refused, nothing half shown
    with pytest.raises(
        InvalidInput, match=f"detection run .*: frame {FRAMES - 1} has no camera pose"
    ):
        load_replay(
            runtime.engine, data_dir, sequence_id=sequence.id or 0,
            run_id=_run_id(session, sequence),
        )  # fmt: skip
