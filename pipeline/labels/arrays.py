"""Per-frame labels as one array (for the :class:`~pipeline.store.arraystore.ArrayStore`) and back."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import Box3D
from pipeline.labels.frame import FloatArray, FrameLabel, is_int

__all__ = ["LABEL_COLUMNS", "labels_from_array", "labels_to_array"]

#: Columns of :func:`labels_to_array`.
LABEL_COLUMNS = (
    "frame_index", "cluster_id", "x", "y", "z", "dx", "dy", "dz", "yaw", "points_inside",
)  # fmt: skip


def labels_to_array(per_frame: Sequence[Sequence[FrameLabel]]) -> FloatArray:
    """Flatten per-frame labels into one array for the :class:`ArrayStore`.

    Parameters
    ----------
    per_frame : sequence of sequences of FrameLabel
        Labels of frame 0, 1, ... (as from :func:`label_sequence`).

    Returns
    -------
    ndarray of shape (M, 10), float64
        One row per label, columns :data:`LABEL_COLUMNS`: ``frame_index, cluster_id, x, y, z,
        dx, dy, dz, yaw, points_inside`` (m, rad), in frame order then the given order.
    """
    rows = [
        [float(k), float(label.cluster_id), *label.box.as_array(), float(label.points_inside)]
        for k, labels in enumerate(per_frame)
        for label in labels
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, len(LABEL_COLUMNS))


def labels_from_array(
    array: npt.ArrayLike, n_frames: int | None = None
) -> tuple[tuple[FrameLabel, ...], ...]:
    """Inverse of :func:`labels_to_array`.

    Parameters
    ----------
    array : array-like of shape (M, 10)
        Rows as written by :func:`labels_to_array`.
    n_frames : int, optional
        Number of frames; default ``max(frame_index) + 1`` (0 for no rows). Give it to keep
        trailing frames without labels.

    Returns
    -------
    tuple of n_frames tuples of FrameLabel, each frame's rows in array order
    """
    arr = np.asarray(array, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(LABEL_COLUMNS):
        raise ValueError(f"label array must have shape (M, {len(LABEL_COLUMNS)}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("label array contains NaN or inf")
    for col in (0, 1, 9):
        if np.any(arr[:, col] != np.round(arr[:, col])):
            raise ValueError(f"label array column {LABEL_COLUMNS[col]} must hold integers")
    if np.any(arr[:, 0] < 0):
        raise ValueError("label array frame_index must be >= 0")
    needed = int(arr[:, 0].max()) + 1 if len(arr) else 0
    count = needed if n_frames is None else n_frames
    if not is_int(count) or count < needed:
        raise ValueError(f"n_frames must be an integer >= {needed}, got {n_frames!r}")
    frames: list[list[FrameLabel]] = [[] for _ in range(count)]
    for row in arr:
        box = Box3D.from_array(row[2:9])
        frames[int(row[0])].append(FrameLabel(int(row[1]), box, int(row[9])))
    return tuple(tuple(f) for f in frames)
