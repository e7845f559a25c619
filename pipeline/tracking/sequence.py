"""Track a whole sequence of per-frame detections: the frames' tracks and the tree map."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.detectors.base import TreeDetection
from pipeline.tracking.config import FieldOfView, TrackerConfig
from pipeline.tracking.tracker import FrameTracks, TreeTracker
from pipeline.tracking.tree_map import TreeMap

__all__ = ["TrackingResult", "track_sequence"]

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class TrackingResult:
    """What :func:`track_sequence` found.

    Attributes
    ----------
    frames : tuple of FrameTracks
        The live tracks after each frame, in frame order (camera frame of that frame).
    tree_map : TreeMap
        Every confirmed track (world frame).
    config : TrackerConfig
    fov : FieldOfView
    """

    frames: tuple[FrameTracks, ...]
    tree_map: TreeMap
    config: TrackerConfig
    fov: FieldOfView

    def by_frame(self) -> dict[int, FrameTracks]:
        return {f.frame: f for f in self.frames}

    def tracks_array(self) -> npt.NDArray[np.float64]:
        """Every frame's live tracks as one array, shape (K, 10): the frame index, then the
        columns of :data:`~pipeline.tracking.tracker.FRAME_TRACK_COLUMNS`."""
        parts = [
            np.column_stack([np.full(len(f), float(f.frame)), f.rows]).reshape(-1, 10)
            for f in self.frames
        ]
        return np.concatenate(parts) if parts else np.zeros((0, 10))


def track_sequence(
    detections_by_frame: Mapping[int, Sequence[TreeDetection] | npt.ArrayLike],
    camera_to_world: Mapping[int, npt.ArrayLike] | npt.ArrayLike,
    config: TrackerConfig | None = None,
    *,
    fov: FieldOfView | None = None,
    on_progress: ProgressCallback | None = None,
) -> TrackingResult:
    """Run the tracker over every frame that has a pose, in increasing frame order.

    Parameters
    ----------
    detections_by_frame : mapping of int to detections
        Frame index -> its detections in the camera frame (a sequence of
        :class:`~pipeline.detectors.base.TreeDetection` or an (M, 6) array, see
        :meth:`TreeTracker.step`). A frame with a pose but no entry has no detections.
    camera_to_world : mapping of int to (4, 4) array, or array of shape (N, 4, 4)
        The poses; an array gives frames ``0 .. N-1``.
    config : TrackerConfig, optional
    fov : FieldOfView, optional
        Default :class:`FieldOfView` ``()``; take :meth:`FieldOfView.from_intrinsics` of the
        recording's calibration.
    on_progress : callable of (done, total), optional
        Called every 100 frames and after the last.

    Raises
    ------
    ValueError
        For detections of a frame without a pose, malformed detections or poses.
    """
    if isinstance(camera_to_world, Mapping):
        poses = {int(k): v for k, v in camera_to_world.items()}
    else:
        arr = np.asarray(camera_to_world, dtype=np.float64)
        if arr.ndim != 3 or arr.shape[1:] != (4, 4):
            raise ValueError(f"camera_to_world must have shape (N, 4, 4), got {arr.shape}")
        poses = dict(enumerate(arr))
    orphans = sorted(set(int(k) for k in detections_by_frame) - set(poses))
    if orphans:
        raise ValueError(f"detections of frames without a pose: {orphans[:5]}")
    tracker = TreeTracker(config, fov)
    frames = sorted(poses)
    out = []
    empty = np.zeros((0, 6))
    for done, frame in enumerate(frames, start=1):
        out.append(tracker.step(frame, detections_by_frame.get(frame, empty), poses[frame]))
        if on_progress is not None and (done % 100 == 0 or done == len(frames)):
            on_progress(done, len(frames))
    return TrackingResult(tuple(out), tracker.tree_map(), tracker.config, tracker.fov)
