"""Records of a sequence folder: calibration, ground-truth trees, frames, ground truth.

Plain validated values; this module reads and writes no files. The on-disk layout and the meaning
of every field are described in :mod:`pipeline.io.sequence.folder`; the readers and writers, and
:class:`~pipeline.io.sequence.files.SequenceFolder` (an opened folder whose frames load lazily),
live in :mod:`pipeline.io.sequence.files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Calibration:
    """Intrinsics of the camera whose pixels the organized point clouds follow.

    Parameters
    ----------
    fx_px, fy_px : float
        Focal lengths in pixels, > 0.
    cx_px, cy_px : float
        Principal point in pixels.
    image_width_px, image_height_px : int
        Image size in pixels, > 0.
    baseline_m : float
        Stereo baseline in metres, > 0.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    image_width_px: int
    image_height_px: int
    baseline_m: float

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px", "baseline_m"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx_px}, fy={self.fy_px}")
        if self.baseline_m <= 0:
            raise ValueError(f"baseline_m must be > 0, got {self.baseline_m}")
        for name in ("image_width_px", "image_height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")


@dataclass(frozen=True)
class TreeRecord:
    """Ground truth of one tree (one row of ``ground_truth/trees.csv``).

    Parameters
    ----------
    tree_id : int
        Unique id, >= 0; the value in the per-pixel ``instance`` arrays.
    x_m, y_m : float
        Stem base (trunk axis at the ground) in the world frame, metres.
    dbh_m : float
        Diameter at breast height (1.3 m above local ground), metres, > 0.
    height_m : float
        Height of the top above the base, metres, > 0.
    lean_deg : float
        Lean of the trunk axis from vertical, degrees, in [0, 90).
    lean_azimuth_deg : float
        Direction of the lean, degrees counter-clockwise from world +x.
    """

    tree_id: int
    x_m: float
    y_m: float
    dbh_m: float
    height_m: float
    lean_deg: float
    lean_azimuth_deg: float

    def __post_init__(self) -> None:
        if isinstance(self.tree_id, bool) or not isinstance(self.tree_id, int | np.integer):
            raise ValueError(f"tree_id must be an integer, got {self.tree_id!r}")
        if self.tree_id < 0:
            raise ValueError(f"tree_id must be >= 0, got {self.tree_id}")
        values = (self.x_m, self.y_m, self.dbh_m, self.height_m, self.lean_deg)
        if not all(math.isfinite(v) for v in (*values, self.lean_azimuth_deg)):
            raise ValueError(f"tree {self.tree_id}: values must be finite")
        if self.dbh_m <= 0 or self.height_m <= 0:
            raise ValueError(f"tree {self.tree_id}: dbh_m and height_m must be > 0")
        if not 0.0 <= self.lean_deg < 90.0:
            raise ValueError(f"tree {self.tree_id}: lean_deg must be in [0, 90)")


@dataclass(frozen=True, eq=False)
class Frame:
    """One point cloud frame.

    Parameters
    ----------
    points : ndarray of shape (H, W, 3) or (N, 3), float32
        Camera-frame points in metres (x forward, y left, z up), NaN where no depth.
    colors : ndarray of shape points.shape, uint8, optional
        RGB colours.
    instance : ndarray of shape points.shape[:-1], int32, optional
        Ground-truth tree id per point, -1 for none (simulator).
    semantic : ndarray of shape points.shape[:-1], uint8, optional
        Surface class per point (simulator; see :mod:`pipeline.io.sequence.folder`).
    """

    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8] | None = None
    instance: npt.NDArray[np.int32] | None = None
    semantic: npt.NDArray[np.uint8] | None = None

    def __post_init__(self) -> None:
        points = self.points
        if not isinstance(points, np.ndarray) or points.dtype != np.float32:
            dtype = getattr(points, "dtype", type(points).__name__)
            raise ValueError(f"'points' must be a float32 array, got {dtype}")
        if not (points.ndim in (2, 3) and points.shape[-1] == 3):
            raise ValueError(f"'points' must have shape (H, W, 3) or (N, 3), got {points.shape}")
        lead = points.shape[:-1]
        optional = (
            ("colors", self.colors, np.uint8, (*lead, 3)),
            ("instance", self.instance, np.int32, lead),
            ("semantic", self.semantic, np.uint8, lead),
        )
        for name, arr, dtype, shape in optional:
            if arr is None:
                continue
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype:
                got = getattr(arr, "dtype", type(arr).__name__)
                raise ValueError(f"'{name}' must be a {np.dtype(dtype).name} array, got {got}")
            if arr.shape != shape:
                raise ValueError(f"'{name}' must have shape {shape}, got {arr.shape}")

    @property
    def organized(self) -> bool:
        """True for an (H, W, 3) cloud."""
        return self.points.ndim == 3


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Simulator ground truth found in ``ground_truth/`` (each part optional).

    Parameters
    ----------
    trees : tuple of TreeRecord or None
        Content of ``trees.csv``.
    timestamps_s : ndarray of shape (N,) or None
        Timestamps of ``poses_true.txt``, seconds.
    poses_true : ndarray of shape (N, 4, 4), float64, or None
        True camera-to-world poses.
    """

    trees: tuple[TreeRecord, ...] | None
    timestamps_s: npt.NDArray[np.float64] | None
    poses_true: npt.NDArray[np.float64] | None
