"""What the detections layer and the replay show of a sequence, loaded through ``app.services``.

* :func:`detection_run_options`: the sequence's detection runs, for the GUI's dropdown;
* :func:`load_replay`: the camera poses and one detection run (with the latest track run made from
  it, when there is one), every trunk already in the world frame (:mod:`labeler.layers`);
* :func:`frame_points`: one stored frame's points in the world frame, thinned to a budget.

All of it is read-only: nothing here writes to the database or the store.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from sqlalchemy.engine import Engine
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Sequence
from app.services import detection, sequences, tracking
from app.services.errors import InvalidInput
from app.services.storage import sequence_store, storage_errors
from labeler.layers import trunks_to_world
from pipeline.geometry.transforms import apply
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import POSES_KEY, POSES_REFINED_KEY
from pipeline.types import FloatArray

__all__ = [
    "DetectionRunOption",
    "Replay",
    "detection_run_options",
    "frame_points",
    "load_replay",
]

#: Columns of a stored frame-tracks array (``TrackingResult.tracks_array``).
_T_FRAME, _T_ID, _T_CONFIRMED = 0, 1, 2
_T_TRUNK = slice(4, 10)  # x_m y_m z_bottom_m diameter_m height_m score


@dataclass(frozen=True)
class DetectionRunOption:
    """One detection run of the sequence as the dropdown lists it."""

    run_id: int
    detector: str
    kind: str
    frame_count: int
    detection_count: int

    def describe(self) -> str:
        """The dropdown entry: ``#id detector (kind) · N detections``."""
        kind = "" if self.kind == self.detector else f" ({self.kind})"
        return f"#{self.run_id} {self.detector}{kind} · {self.detection_count} detections"


def option_run_id(option: str) -> int | None:
    """The run id of a ``"#3 baseline · 12 detections"`` entry (None for anything else)."""
    head = option.split(" ", 1)[0]
    return int(head[1:]) if head.startswith("#") and head[1:].isdigit() else None


@dataclass(frozen=True, eq=False)
class Replay:
    """A sequence's poses and one detection run (and its track run), world frame throughout.

    Attributes
    ----------
    frame_count : int
        Frames of the sequence (the slider's range is ``0 .. frame_count - 1``).
    poses : ndarray of shape (frame_count, 4, 4)
        Camera-to-world pose of each frame (the refined ones when the map used them).
    run_id : int or None
        The detection run shown (None: the sequence has none).
    detections : mapping of int to ndarray of shape (M, 6)
        Per processed frame: ``x y z_bottom diameter height score``, world frame, metres.
    track_run_id : int or None
        The latest track run made from ``run_id`` (None: not tracked).
    tracks : mapping of int to ndarray of shape (K, 7)
        Per frame, the confirmed tracks: ``track_id x y z_bottom diameter height score`` (world).
    tree_map : ndarray of shape (T, 6)
        The confirmed tree map: ``id x y z_bottom diameter height`` (world). The stored map has no
        heights: each tree's are the medians of its track's rows (of all tracks when it has none).
    """

    frame_count: int
    poses: FloatArray
    run_id: int | None
    detections: Mapping[int, FloatArray] = field(default_factory=dict)
    track_run_id: int | None = None
    tracks: Mapping[int, FloatArray] = field(default_factory=dict)
    tree_map: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))

    def all_detections(self) -> FloatArray:
        """Every detection of the run, (M, 6), world frame."""
        parts = [rows for rows in self.detections.values() if len(rows)]
        return np.concatenate(parts) if parts else np.zeros((0, 6))


def detection_run_options(engine: Engine, *, sequence_id: int) -> list[DetectionRunOption]:
    """The sequence's detection runs, newest first."""
    with session_scope(engine) as session:
        runs = detection.list_detection_runs(session, sequence_id=sequence_id)
        return [
            DetectionRunOption(
                run_id=int(r.id or 0),
                detector=str(r.detector),
                kind=str(r.kind),
                frame_count=len(r.frames),
                detection_count=int(r.detection_count),
            )
            for r in reversed(runs)
        ]


def detections_by_frame_world(
    by_frame: Mapping[int, npt.ArrayLike], poses: FloatArray
) -> dict[int, FloatArray]:
    """Per frame ``x y z_bottom diameter height score`` rows moved into the world frame.

    Raises ``ValueError`` for a frame without a pose.
    """
    out: dict[int, FloatArray] = {}
    for index, rows in by_frame.items():
        if not 0 <= index < len(poses) or not np.all(np.isfinite(poses[index])):
            raise ValueError(f"frame {index} has no camera pose")
        out[int(index)] = trunks_to_world(
            np.asarray(rows, dtype=np.float64).reshape(-1, 6), poses[index]
        )
    return out


def tracks_by_frame_world(tracks: npt.ArrayLike, poses: FloatArray) -> dict[int, FloatArray]:
    """Confirmed rows of a stored tracks array (K, 10) per frame, as (k, 7) world rows
    ``track_id x y z_bottom diameter height score``."""
    arr = np.asarray(tracks, dtype=np.float64).reshape(-1, 10)
    arr = arr[arr[:, _T_CONFIRMED] > 0]
    out: dict[int, FloatArray] = {}
    for index in np.unique(arr[:, _T_FRAME]).astype(np.int64):
        if not 0 <= index < len(poses) or not np.all(np.isfinite(poses[index])):
            raise ValueError(f"frame {index} has no camera pose")
        rows = arr[arr[:, _T_FRAME] == index]
        world = trunks_to_world(rows[:, _T_TRUNK], poses[index])
        out[int(index)] = np.column_stack([rows[:, _T_ID], world])
    return out


def tree_map_world(tree_map: npt.ArrayLike, tracks: Mapping[int, FloatArray]) -> FloatArray:
    """The stored tree map (T, 8: ``id x y diameter ...``) as (T, 6) ``id x y z_bottom diameter
    height`` rows, each tree's bottom and height the medians of its track's world rows."""
    rows = np.asarray(tree_map, dtype=np.float64).reshape(-1, 8)
    seen = [t for t in tracks.values() if len(t)]
    every = np.concatenate(seen) if seen else np.zeros((0, 7))
    default = (
        (float(np.median(every[:, 3])), float(np.median(every[:, 5]))) if len(every) else (0.0, 2.0)
    )
    out = np.zeros((len(rows), 6))
    out[:, 0:3] = rows[:, 0:3]
    out[:, 4] = rows[:, 3]
    for i, tree_id in enumerate(rows[:, 0]):
        own = every[every[:, 0] == tree_id]
        out[i, 3], out[i, 5] = (
            (float(np.median(own[:, 3])), float(np.median(own[:, 5]))) if len(own) else default
        )
    return out


def _poses(session: Session, data_dir: Path, sequence: Sequence) -> FloatArray:
    """(frame_count, 4, 4) camera-to-world poses: the stored ones (refined when the map used them),
    else the frames' rows (NaN where a frame has none), as the trajectory is found."""
    if sequence.storage_dir:
        store = sequence_store(data_dir, sequence)
        if store.exists(POSES_REFINED_KEY) or store.exists(POSES_KEY):
            return tracking.camera_poses(data_dir=data_dir, sequence=sequence)
    count = int(sequence.frame_count)
    poses = np.full((count, 4, 4), np.nan)
    frames = sequences.list_frames(session, sequence_id=sequence.id or 0, limit=max(count, 1))
    for f in frames:
        if 0 <= f.index < count and len(f.pose) == 16:
            poses[f.index] = np.asarray(f.pose, dtype=np.float64).reshape(4, 4)
    return poses


def load_replay(engine: Engine, data_dir: Path, *, sequence_id: int, run_id: int | None) -> Replay:
    """Poses, the detection run ``run_id`` and the latest track run made from it.

    A frame without a pose (no stored poses, no pose row) has a NaN pose; a run with detections
    on such a frame is refused.

    ``run_id`` None: the poses only. Raises :class:`~app.services.errors.InvalidInput` for a run
    of another sequence or frames without poses, ``NotFound`` for an unknown run.
    """
    with session_scope(engine) as session:
        sequence = sequences.get_sequence(session, sequence_id=sequence_id)
        poses = _poses(session, data_dir, sequence)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise InvalidInput(f"sequence {sequence.name!r}: camera poses of shape {poses.shape}")
        count = min(int(sequence.frame_count), len(poses))
        if run_id is None:
            return Replay(frame_count=count, poses=poses, run_id=None)
        run = detection.get_detection_run(session, run_id=run_id)
        if run.sequence_id != sequence_id:
            raise InvalidInput(f"detection run {run_id} belongs to another sequence")
        found = detection.read_detections(data_dir=data_dir, sequence=sequence, run=run)
        track_runs = [
            t for t in tracking.list_track_runs(session, sequence_id=sequence_id)
            if t.detection_run_id == run_id
        ]  # fmt: skip
        tracks_array = tree_rows = None
        track_run_id = None
        if track_runs:
            latest = track_runs[-1]
            track_run_id = latest.id
            store = sequence_store(data_dir, sequence)
            with storage_errors():
                tracks_array = np.asarray(store.read(latest.tracks_key), dtype=np.float64)
                tree_rows = np.asarray(store.read(latest.tree_map_key), dtype=np.float64)
    by_frame = {
        i: np.array(
            [[d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m, d.score] for d in rows]
        ).reshape(-1, 6)
        for i, rows in found.items()
    }
    try:
        dets = detections_by_frame_world(by_frame, poses)
        tracks = {} if tracks_array is None else tracks_by_frame_world(tracks_array, poses)
        tree_map = np.zeros((0, 6)) if tree_rows is None else tree_map_world(tree_rows, tracks)
    except ValueError as exc:
        raise InvalidInput(f"detection run {run_id}: {exc}") from exc
    return Replay(
        frame_count=count,
        poses=poses,
        run_id=run_id,
        detections=dets,
        track_run_id=track_run_id,
        tracks=tracks,
        tree_map=tree_map,
    )


def frame_points(
    engine: Engine, data_dir: Path, *, sequence_id: int, index: int, pose: FloatArray, budget: int
) -> FloatArray:
    """Frame ``index``'s stored points (camera frame) in the world frame, at most ``budget`` of
    them (every k-th point in the stored, image order: a voxel grid costs a second per 1280 x 720
    frame on this machine, too slow for Play), then the non-finite ones (no depth) dropped."""
    with session_scope(engine) as session:
        sequence = sequences.get_sequence(session, sequence_id=sequence_id)
        if not 0 <= index < sequence.frame_count:
            raise InvalidInput(f"frame {index} is not in 0..{sequence.frame_count - 1}")
        root = str(sequence_store(data_dir, sequence).root)
    with storage_errors():
        points = np.asarray(StoredFrames(root).points(index), dtype=np.float32).reshape(-1, 3)
    if len(points) > budget:  # every k-th point of the image order: even over the image, O(budget)
        points = points[:: math.ceil(len(points) / budget)]
    points = points[np.all(np.isfinite(points), axis=1)]
    return np.asarray(apply(pose, points.astype(np.float64)), dtype=np.float64)
