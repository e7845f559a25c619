"""The tree map: one row per confirmed track, in the world frame of the sequence."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["TREE_MAP_COLUMNS", "TreeMap"]

#: The columns of the tree map's CSV, in order.
TREE_MAP_COLUMNS = (
    "id", "x", "y", "diameter_m", "diameter_sd_m", "observations", "first_frame", "last_frame",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class TreeMap:
    """Confirmed tracks as mapped trees (all arrays of shape (T,), by increasing id).

    Attributes
    ----------
    ids : int64
        Track ids.
    x_m, y_m : float64
        Trunk centre in the world frame, metres (the filter's state).
    diameter_m, diameter_sd_m : float64
        Diameter estimate and its standard deviation (``sqrt(P[2, 2])``), metres.
    observations : int64
        Detections associated with the track.
    first_frame, last_frame : int64
        Frames of the first and the last associated detection.
    z_bottom_m, height_m : float64
        Mean world height of the detections' bottoms and mean detected height, metres (for
        drawing the trees as cylinders).
    """

    ids: npt.NDArray[np.int64]
    x_m: npt.NDArray[np.float64]
    y_m: npt.NDArray[np.float64]
    diameter_m: npt.NDArray[np.float64]
    diameter_sd_m: npt.NDArray[np.float64]
    observations: npt.NDArray[np.int64]
    first_frame: npt.NDArray[np.int64]
    last_frame: npt.NDArray[np.int64]
    z_bottom_m: npt.NDArray[np.float64]
    height_m: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        n = len(self.ids)
        for name in self.__dataclass_fields__:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.shape != (n,):
                raise ValueError(f"TreeMap: {name} must be an array of shape ({n},)")
        if len(np.unique(self.ids)) != n:
            raise ValueError("TreeMap: ids must be unique")

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def xy(self) -> npt.NDArray[np.float64]:
        """Positions, shape (T, 2), metres."""
        return np.column_stack([self.x_m, self.y_m]).reshape(-1, 2)

    def as_array(self) -> npt.NDArray[np.float64]:
        """Rows of :data:`TREE_MAP_COLUMNS`, shape (T, 8), float64 (ids and counts exact)."""
        return np.column_stack(
            [self.ids, self.x_m, self.y_m, self.diameter_m, self.diameter_sd_m,
             self.observations, self.first_frame, self.last_frame]
        ).astype(np.float64).reshape(-1, len(TREE_MAP_COLUMNS))  # fmt: skip

    @classmethod
    def empty(cls) -> TreeMap:
        f, i = np.zeros(0), np.zeros(0, dtype=np.int64)
        return cls(i, f, f, f, f, i, i, i, f, f)
