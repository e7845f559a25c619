"""The paper's single-frame DBSCAN baseline (:mod:`pipeline.baseline`) as a :class:`Detector`.

The baseline clusters one *dense* stereo frame (it needs a cluster of ``min_cluster_points``,
2,000 by default, to call it a tree, which a sparse 128-line frame rarely has), so hand it the
frame as recorded: an organized (H, W, 3) frame or its (N, 3) points; an (N, 4) cloud's intensity
column is ignored. A detection's trunk is the cluster's axis-aligned box
(:meth:`TreeDetection.from_box`: diameter the mean of its x and y extents) and its score the
cluster's point count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pipeline.baseline import BaselineConfig, detect_frame
from pipeline.detectors.base import TreeDetection

__all__ = ["BaselineDetector"]


@dataclass(frozen=True)
class BaselineDetector:
    """The DBSCAN baseline behind the :class:`~pipeline.detectors.base.Detector` protocol."""

    config: BaselineConfig = field(default_factory=BaselineConfig)
    name: str = "baseline"

    def detect(self, points: npt.ArrayLike) -> tuple[TreeDetection, ...]:
        """Trees in one frame ((H, W, 3), (N, 3) or (N, 4); NaN rows allowed), by decreasing score."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 2 and pts.shape[1] == 4:
            pts = pts[:, :3]
        if pts.shape[-1] != 3 or pts.ndim not in (2, 3):
            raise ValueError(f"points must have shape (H, W, 3), (N, 3) or (N, 4), got {pts.shape}")
        found = detect_frame(pts, self.config)
        trees = [TreeDetection.from_box(d.box, score=float(d.point_count)) for d in found]
        return tuple(sorted(trees, key=lambda t: -t.score))
