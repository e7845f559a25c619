"""Single-frame tree detectors behind one interface (the paper's baseline, BEV, PointRCNN).

Every detector takes one camera-frame cloud (x forward, y left, z up, metres) and returns
:class:`~pipeline.detectors.base.TreeDetection` rows; see :mod:`pipeline.detectors.base`.
"""

from pipeline.detectors.base import (
    DETECTION_COLUMNS,
    Detector,
    TreeDetection,
    detections_from_array,
    detections_to_array,
)

__all__ = [
    "DETECTION_COLUMNS",
    "Detector",
    "TreeDetection",
    "detections_from_array",
    "detections_to_array",
]
