"""Pure geometry of the review view's extra layers: model detections, tracks, the camera, the map.

Every function takes plain arrays and returns the arrays the viser scene is given, so that all of
it is tested without a browser. Trunks (detections, tracks, the tree map) are drawn as upright
wire cylinders, ALL of a layer in one line-segments primitive (like the clusters' boxes in
:mod:`labeler.scene`): a ring at the bottom, one at the top and :data:`CYLINDER_VERTICALS`
vertical edges, ``2 * sides + verticals`` segments per trunk.

A detection (and a frame's track) is stored in the camera frame of its frame (the columns
``x_m y_m z_bottom_m diameter_m height_m`` of :data:`pipeline.detectors.base.DETECTION_COLUMNS`).
It reaches the world frame as the tracker moves it (:mod:`pipeline.tracking.tracker`): its bottom
centre goes through the frame's camera-to-world pose (:func:`pipeline.geometry.transforms.apply`),
its diameter and height are kept and it stays upright in the (z-up) world.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline.geometry.transforms import apply
from pipeline.types import FloatArray

__all__ = [
    "CYLINDER_SIDES",
    "CYLINDER_VERTICALS",
    "DETECTION_COLOR",
    "TRACK_PALETTE",
    "TREE_MAP_COLOR",
    "cylinder_segments",
    "frustum_segments",
    "segment_colors",
    "track_colors",
    "trunks_to_world",
]

DETECTION_COLOR = (150, 0, 255)
"""Violet: unlike every cluster status, the trajectory, the draw box and the selection."""
TREE_MAP_COLOR = (0, 110, 100)
"""Dark teal: the confirmed tree map."""
CAMERA_COLOR = (20, 20, 20)
CYLINDER_SIDES = 12
CYLINDER_VERTICALS = 4
TRACK_PALETTE: npt.NDArray[np.uint8] = np.array(
    [
        [230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180],
        [70, 240, 240], [240, 50, 230], [128, 128, 0], [0, 128, 128], [170, 110, 40],
        [128, 0, 0], [0, 0, 128],
    ],
    dtype=np.uint8,
)  # fmt: skip
"""Track colours by ``id % 12``: consecutive ids (how the tracker numbers births) always differ."""


def trunks_to_world(rows: npt.ArrayLike, camera_to_world: npt.ArrayLike) -> FloatArray:
    """Trunks of one frame moved from its camera frame into the world frame.

    Parameters
    ----------
    rows : array-like of shape (M, 5) or more columns
        ``x_m y_m z_bottom_m diameter_m height_m`` (camera frame, metres); further columns
        (e.g. the score) are kept as they are.
    camera_to_world : array-like of shape (4, 4)
        The frame's pose.

    Returns
    -------
    ndarray of shape (M, C), float64
        The same rows with the bottom centre ``x_m y_m z_bottom_m`` in the world frame.
    """
    arr = np.array(rows, dtype=np.float64, ndmin=2)
    if arr.size == 0:
        return np.zeros((0, max(arr.shape[-1], 5)), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 5:
        raise ValueError(f"trunk rows must have shape (M, >=5), got {arr.shape}")
    pose = np.asarray(camera_to_world, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"camera_to_world must be a finite (4, 4) matrix, got shape {pose.shape}")
    out = arr.copy()
    out[:, 0:3] = apply(pose, arr[:, 0:3])
    return out


def cylinder_segments(
    rows: npt.ArrayLike,
    *,
    sides: int = CYLINDER_SIDES,
    verticals: int = CYLINDER_VERTICALS,
) -> npt.NDArray[np.float32]:
    """Upright wire cylinders of trunks, as one segment array.

    Parameters
    ----------
    rows : array-like of shape (M, 5) or more columns
        ``x y z_bottom diameter height`` (any one frame, metres).
    sides : int, default 12
        Segments of each ring (>= 3).
    verticals : int, default 4
        Vertical edges per cylinder, evenly spaced (0 .. ``sides``; must divide ``sides``).

    Returns
    -------
    ndarray of shape (M * (2 * sides + verticals), 2, 3), float32
        Per trunk: the bottom ring, the top ring, then the verticals.
    """
    if sides < 3:
        raise ValueError(f"sides must be >= 3, got {sides}")
    if not 0 <= verticals <= sides or (verticals and sides % verticals):
        raise ValueError(f"verticals must divide sides ({sides}), got {verticals}")
    arr = np.array(rows, dtype=np.float64, ndmin=2)
    per = 2 * sides + verticals
    if arr.size == 0:
        return np.zeros((0, 2, 3), dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] < 5:
        raise ValueError(f"trunk rows must have shape (M, >=5), got {arr.shape}")
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (S, 2)
    radius = arr[:, 3] / 2.0
    ring_xy = arr[:, None, 0:2] + radius[:, None, None] * unit[None]  # (M, S, 2)
    m = len(arr)
    bottom = np.concatenate([ring_xy, np.broadcast_to(arr[:, None, 2:3], (m, sides, 1))], axis=2)
    top = bottom.copy()
    top[..., 2] += arr[:, None, 4]
    nxt = np.roll(np.arange(sides), -1)
    parts = [np.stack([bottom, bottom[:, nxt]], axis=2), np.stack([top, top[:, nxt]], axis=2)]
    if verticals:
        pick = np.arange(0, sides, sides // verticals)
        parts.append(np.stack([bottom[:, pick], top[:, pick]], axis=2))
    segments = np.concatenate(parts, axis=1)  # (M, per, 2, 3)
    return segments.reshape(m * per, 2, 3).astype(np.float32)


def segment_colors(
    colors: npt.ArrayLike, trunks: int, segments_per_trunk: int
) -> npt.NDArray[np.uint8]:
    """Per-vertex colours (trunks * P, 2, 3) of ``segments_per_trunk`` (P) segments per trunk.

    ``colors`` is one RGB colour (3,) for all the trunks, or one per trunk (trunks, 3).
    """
    arr = np.asarray(colors, dtype=np.uint8)
    if arr.shape == (3,):
        arr = np.broadcast_to(arr, (trunks, 3))
    if arr.shape != (trunks, 3):
        raise ValueError(f"colours must have shape (3,) or ({trunks}, 3), got {arr.shape}")
    return np.repeat(arr, segments_per_trunk * 2, axis=0).reshape(-1, 2, 3)


def track_colors(track_ids: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """One colour (K, 3) per track id: :data:`TRACK_PALETTE` by ``id % 12`` (ids >= 0)."""
    ids = np.asarray(track_ids, dtype=np.int64).reshape(-1)
    if np.any(ids < 0):
        raise ValueError("track ids must be >= 0")
    return TRACK_PALETTE[ids % len(TRACK_PALETTE)]


def frustum_segments(
    camera_to_world: npt.ArrayLike,
    *,
    depth_m: float = 1.0,
    half_width: float = 0.6,
    half_height: float = 0.35,
) -> npt.NDArray[np.float64]:
    """The camera of one frame as a wire pyramid (8 segments, world frame).

    Our camera frame looks along +x (y left, z up): the apex is the camera's centre, the base a
    rectangle ``depth_m`` ahead, ``2 * half_width * depth_m`` wide and ``2 * half_height *
    depth_m`` high.

    Returns
    -------
    ndarray of shape (8, 2, 3), float64
        Four edges from the apex to the base's corners, then the base's four edges.
    """
    if depth_m <= 0 or half_width <= 0 or half_height <= 0:
        raise ValueError("the frustum's depth and half sizes must be > 0")
    w, h = half_width * depth_m, half_height * depth_m
    local = np.array(
        [[0, 0, 0], [depth_m, w, h], [depth_m, -w, h], [depth_m, -w, -h], [depth_m, w, -h]],
        dtype=np.float64,
    )
    pts = apply(np.asarray(camera_to_world, dtype=np.float64), local)
    edges = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]])
    return pts[edges]
