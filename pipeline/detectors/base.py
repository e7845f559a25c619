"""The contract every single-frame tree detector keeps.

A tree is a vertical trunk: its centre ``(x_m, y_m)`` on the ground, the ground height under it
``z_bottom_m``, its diameter and its height, all in the frame of the cloud it was found in (our
camera frame: x forward, y left, z up, metres), plus a confidence ``score`` (higher is surer; the
baseline uses its cluster's point count). As a :class:`~pipeline.geometry.boxes.Box3D` it is the
upright box ``dx = dy = diameter``, ``dz = height``, yaw 0, standing on ``z_bottom_m``.

Stored detection runs are float64 arrays with the columns of :data:`DETECTION_COLUMNS`, one row a
detection, rows grouped by frame in increasing frame order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import Box3D

__all__ = [
    "DETECTION_COLUMNS",
    "Detector",
    "TreeDetection",
    "detections_from_array",
    "detections_to_array",
]

#: Columns of a stored detection array, shape (M, 7).
DETECTION_COLUMNS: tuple[str, ...] = (
    "frame", "x_m", "y_m", "z_bottom_m", "diameter_m", "height_m", "score",
)  # fmt: skip


@dataclass(frozen=True)
class TreeDetection:
    """One detected trunk in the frame of its cloud (metres; ``score`` unitless, higher = surer)."""

    x_m: float
    y_m: float
    z_bottom_m: float
    diameter_m: float
    height_m: float
    score: float = 1.0

    def __post_init__(self) -> None:
        values = (self.x_m, self.y_m, self.z_bottom_m, self.diameter_m, self.height_m, self.score)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"detection values must be finite, got {values}")
        if self.diameter_m < 0 or self.height_m < 0:
            raise ValueError(
                f"diameter_m and height_m must be >= 0, got {self.diameter_m}, {self.height_m}"
            )

    @property
    def range_m(self) -> float:
        """Horizontal distance from the frame's origin (the camera), metres."""
        return math.hypot(self.x_m, self.y_m)

    def to_box(self) -> Box3D:
        """The upright box of the trunk (yaw 0)."""
        return Box3D(
            self.x_m, self.y_m, self.z_bottom_m + self.height_m / 2,
            self.diameter_m, self.diameter_m, self.height_m, 0.0,
        )  # fmt: skip

    @classmethod
    def from_box(cls, box: Box3D, score: float = 1.0) -> TreeDetection:
        """A trunk from an upright box: diameter is the mean of its two horizontal sizes."""
        return cls(box.x, box.y, box.z - box.dz / 2, (box.dx + box.dy) / 2, box.dz, float(score))


@runtime_checkable
class Detector(Protocol):
    """A single-frame detector.

    ``name`` identifies the kind (``"baseline"``, ``"bev"``, ``"pointrcnn"``).
    ``detect(points)`` takes one cloud of shape (N, 3) or (N, 4) (x y z [intensity]) or an
    organized (H, W, 3) frame, camera frame, NaN rows allowed, and returns the trees found in it,
    by decreasing score.
    """

    name: str

    def detect(self, points: npt.ArrayLike) -> tuple[TreeDetection, ...]: ...


def detections_to_array(
    frame_indices: Sequence[int], detections: Sequence[Sequence[TreeDetection]]
) -> npt.NDArray[np.float64]:
    """Rows of :data:`DETECTION_COLUMNS`, shape (M, 7), frames in the given order."""
    rows = [
        [float(frame), d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m, d.score]
        for frame, found in zip(frame_indices, detections, strict=True)
        for d in found
    ]
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(DETECTION_COLUMNS))


def detections_from_array(array: npt.ArrayLike) -> dict[int, tuple[TreeDetection, ...]]:
    """Frame index -> its detections, from an array written by :func:`detections_to_array`."""
    arr = np.asarray(array, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(DETECTION_COLUMNS):
        raise ValueError(
            f"a detection array has shape (M, {len(DETECTION_COLUMNS)}), got {arr.shape}"
        )
    out: dict[int, list[TreeDetection]] = {}
    for row in arr:
        out.setdefault(int(row[0]), []).append(TreeDetection(*(float(v) for v in row[1:])))
    return {frame: tuple(found) for frame, found in out.items()}
