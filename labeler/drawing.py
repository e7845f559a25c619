"""Drawing missed trees in the review view: the draw box and rectangle selection, as plain state.

:class:`DrawTool` holds one session's box being drawn and its last rectangle selection; its
methods and the functions here are pure geometry that return boxes and point indices. Showing
them and committing the new cluster through the services is the session's work
(:class:`labeler.session.ReviewSession`). The box lives in world coordinates (what the "Box x" ...
"Box dz" inputs show and the service stores); the gizmo reports view coordinates, which the
session converts back in float64 (:class:`labeler.geometry.ViewFrame`) before handing them here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from labeler.geometry import CameraView
from pipeline.geometry.boxes import Box3D
from pipeline.types import BoolArray, FloatArray, IntArray

RECT_NODE = "/selection/points"
DEFAULT_DRAW_SIZE_M = (1.0, 1.0, 3.0)
BOX_FIELDS = ("x", "y", "z", "dx", "dy", "dz")
"""The draw box's number inputs: centre and size, world frame, metres."""


def default_box(centre: npt.ArrayLike) -> Box3D:
    """A new draw box of :data:`DEFAULT_DRAW_SIZE_M` centred on ``centre`` (3,), world, metres."""
    x, y, z = (float(v) for v in np.asarray(centre, dtype=np.float64)[:3])
    dx, dy, dz = DEFAULT_DRAW_SIZE_M
    return Box3D(x, y, z, dx, dy, dz)


def check_box_fields(values: Mapping[str, float]) -> None:
    """``ValueError`` naming the keys of ``values`` that are not in :data:`BOX_FIELDS`."""
    unknown = set(values) - set(BOX_FIELDS)
    if unknown:
        raise ValueError(f"unknown box fields {sorted(unknown)}")


def edited_box(box: Box3D, values: Mapping[str, float]) -> Box3D:
    """``box`` with some of its :data:`BOX_FIELDS` replaced (world, metres); the yaw is kept.

    Raises ``ValueError`` for an unknown field or values that make no valid box (e.g. a negative
    size).
    """
    check_box_fields(values)
    fields = {"x": box.x, "y": box.y, "z": box.z, "dx": box.dx, "dy": box.dy, "dz": box.dz}
    fields.update({k: float(v) for k, v in values.items()})
    return Box3D(**fields, yaw=box.yaw)


def moved_box(box: Box3D, centre_world: npt.ArrayLike) -> Box3D:
    """``box`` re-centred on ``centre_world`` (3,), world, metres; size and yaw kept."""
    x, y, z = (float(v) for v in np.asarray(centre_world, dtype=np.float64)[:3])
    return Box3D(x, y, z, box.dx, box.dy, box.dz, box.yaw)


def free_points_in_rectangle(
    points: FloatArray | npt.NDArray[np.float32],
    ground: BoolArray,
    labels: npt.NDArray[np.integer],
    camera: CameraView,
    lo: tuple[float, float],
    hi: tuple[float, float],
) -> IntArray:
    """Indices of the free non-ground points whose projection lies in a screen rectangle.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        Map points in the camera's (view) coordinates.
    ground : ndarray of shape (N,), bool
        Ground mask.
    labels : ndarray of shape (N,), int
        Cluster label per point; ``< 0`` is free (in no cluster).
    camera : CameraView
        The client's camera.
    lo, hi : tuple of float
        Opposite corners of the rectangle in normalised screen coordinates.

    Returns
    -------
    ndarray of shape (K,), int64
        Increasing point indices.
    """
    free = np.flatnonzero(~ground & (labels < 0))
    return free[camera.in_rectangle(points[free], lo, hi)].astype(np.int64, copy=False)


@dataclass
class DrawTool:
    """One session's draw box and rectangle selection (plain state, guarded by the session's lock).

    Attributes
    ----------
    box : Box3D or None
        The box being drawn, world coordinates.
    rect : ndarray of shape (K,), int64, or None
        Map indices of the free points of the last rectangle selection (None: no selection).
    """

    box: Box3D | None = None
    rect: IntArray | None = None

    def start(self, centre_world: npt.ArrayLike) -> Box3D:
        """Begin a new box of the default size at ``centre_world``; returns it."""
        self.box = default_box(centre_world)
        return self.box

    def edit(self, values: Mapping[str, float]) -> Box3D:
        """Replace some fields of the box (it must exist); ``ValueError`` leaves it unchanged."""
        if self.box is None:
            raise ValueError("no box is being drawn")
        self.box = edited_box(self.box, values)
        return self.box

    def move(self, centre_world: npt.ArrayLike) -> Box3D | None:
        """Re-centre the box; None (and nothing changes) when no box is being drawn."""
        if self.box is None:
            return None
        self.box = moved_box(self.box, centre_world)
        return self.box

    def select(self, indices: IntArray) -> IntArray | None:
        """Keep ``indices`` as the rectangle selection (None when empty); returns what is kept."""
        self.rect = indices if len(indices) else None
        return self.rect

    def reset(self) -> None:
        """Drop the box and the selection."""
        self.box, self.rect = None, None
