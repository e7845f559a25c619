"""Picklable loaders of a stored sequence's frames, for frame-parallel stages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import frame_key


@dataclass(frozen=True)
class StoredFrames:
    """Loads frame ``i`` of the store at ``root`` as ``(points, colors or None)``.

    ``kind="frames"`` gives the camera-frame clouds, ``kind="sparse"`` the sparsified (N, 4) frames.
    Arrays are verified and memory-mapped by :class:`~pipeline.store.arraystore.ArrayStore`.
    """

    root: str
    kind: str = "frames"

    def __call__(self, index: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None]:
        store = ArrayStore(self.root)
        points = np.asarray(store.read(frame_key(self.kind, index, "points")))
        colors = None
        if self.kind == "frames":
            key = frame_key("frames", index, "colors")
            if store.exists(key):
                colors = np.asarray(store.read(key))
        return points, colors

    def points(self, index: int) -> npt.NDArray[np.float32]:
        """Only the points of frame ``index`` (the colours are neither read nor verified)."""
        return np.asarray(ArrayStore(self.root).read(frame_key(self.kind, index, "points")))
