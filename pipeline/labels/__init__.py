"""Per-frame box labels from the clustered global map (paper section III-A, label generation).

:mod:`pipeline.labels.frame` labels one frame (the method, in its docstring),
:mod:`pipeline.labels.sequence` every frame of a sequence, frame-parallel, and
:mod:`pipeline.labels.arrays` stores the labels as one array. Every public name is importable from
here.
"""

from pipeline.labels.arrays import LABEL_COLUMNS, labels_from_array, labels_to_array
from pipeline.labels.frame import (
    FrameLabel,
    LabelConfig,
    check_feet,
    cluster_boxes,
    frame_labels,
    prepare_clusters,
)
from pipeline.labels.sequence import clusters_in_reach, label_sequence

__all__ = [
    "LABEL_COLUMNS",
    "FrameLabel",
    "LabelConfig",
    "check_feet",
    "cluster_boxes",
    "clusters_in_reach",
    "frame_labels",
    "label_sequence",
    "labels_from_array",
    "labels_to_array",
    "prepare_clusters",
]
