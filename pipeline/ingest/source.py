"""The one interface every recording format is read through.

A :class:`SequenceSource` knows its frame count, timestamps, camera-to-world poses and (where known)
the camera calibration up front, and loads frames one at a time, so that ingest streams with bounded
memory. Every source reports malformed input as ``ValueError`` naming the file and the problem.

Conventions: camera frame x forward, y left, z up (metres); world frame z up; poses are
``T_world_camera`` (4 x 4, float64). Formats that use the optical convention (x right, y down,
z forward: KITTI, TUM, OpenCV) convert with :func:`optical_points_to_camera` and
:func:`optical_pose_to_camera`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import CAM_TO_KITTI
from pipeline.io.sequence.folder import Calibration, Frame

__all__ = [
    "Calibration",
    "Frame",
    "SequenceSource",
    "optical_points_to_camera",
    "optical_pose_to_camera",
]

# Points in the optical frame (x right, y down, z fwd) -> our camera frame: p_cam = OPT_TO_CAM @ p_opt.
OPT_TO_CAM = CAM_TO_KITTI.T


class SequenceSource(Protocol):
    """A recording opened for ingest.

    Attributes are read-only (plain attributes of a frozen dataclass satisfy them).

    Attributes
    ----------
    format : str
        Short name of the format (``"folder"``, ``"stereo"``, ``"depth"``, ``"ply"``, ``"rosbag"``...).
    root : Path
        The file or folder it was opened from.
    calibration : Calibration or None
        Intrinsics of the camera whose pixels organized frames follow; None for unorganized data.
    timestamps_s : ndarray of shape (N,), float64
        Strictly increasing, seconds.
    poses : ndarray of shape (N, 4, 4), float64
        Camera-to-world transforms in our conventions.
    """

    @property
    def format(self) -> str: ...

    @property
    def root(self) -> Path: ...

    @property
    def calibration(self) -> Calibration | None: ...

    @property
    def timestamps_s(self) -> npt.NDArray[np.float64]: ...

    @property
    def poses(self) -> npt.NDArray[np.float64]: ...

    def __len__(self) -> int: ...

    def load_frame(self, index: int) -> Frame:
        """Frame ``index`` in the camera frame (float32 points, NaN where no depth)."""
        ...


def optical_points_to_camera(points: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """(..., 3) optical-frame points (x right, y down, z fwd) to our camera frame (x fwd, y left, z up)."""
    p = np.asarray(points, dtype=np.float32)
    return np.stack([p[..., 2], -p[..., 0], -p[..., 1]], axis=-1)


def optical_pose_to_camera(pose_world_optical: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Convert ``T_wo_o`` (optical camera in an optical world, as KITTI and TUM give) to our ``T_w_c``.

    ``T_w_c = W @ T_wo_o @ C`` with ``C`` mapping our camera axes to optical ones and ``W`` mapping the
    optical world (y down) to a z-up world. Works on (4, 4) or (N, 4, 4).
    """
    t = np.asarray(pose_world_optical, dtype=np.float64)
    w = np.eye(4)
    w[:3, :3] = OPT_TO_CAM
    c = np.eye(4)
    c[:3, :3] = CAM_TO_KITTI
    return w @ t @ c
