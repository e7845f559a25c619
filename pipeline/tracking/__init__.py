"""The paper's tree tracker (section III-C): Kalman filters in the world frame, GNN association,
the tree map and its writers.

* :mod:`pipeline.tracking.config`: :class:`TrackerConfig`, :class:`FieldOfView`;
* :mod:`pipeline.tracking.kalman`: the batched filter; :mod:`pipeline.tracking.associate`: the
  gated Hungarian assignment;
* :mod:`pipeline.tracking.tracker`: :class:`TreeTracker` (one frame at a time), whose per-frame
  work is compiled with numba in :mod:`pipeline.tracking.kernels`;
* :mod:`pipeline.tracking.sequence`: :func:`track_sequence` over a whole sequence;
* :mod:`pipeline.tracking.tree_map`, :mod:`pipeline.tracking.writers`: the map and its files.
"""

from pipeline.tracking.associate import Assignment, associate
from pipeline.tracking.config import FieldOfView, TrackerConfig
from pipeline.tracking.sequence import TrackingResult, track_sequence
from pipeline.tracking.tracker import FRAME_TRACK_COLUMNS, FrameTracks, TreeTracker
from pipeline.tracking.tree_map import TREE_MAP_COLUMNS, TreeMap
from pipeline.tracking.writers import (
    write_kitti_tracking,
    write_tree_map_csv,
    write_tree_map_geojson,
    write_tree_map_ply,
)

__all__ = [
    "FRAME_TRACK_COLUMNS",
    "TREE_MAP_COLUMNS",
    "Assignment",
    "FieldOfView",
    "FrameTracks",
    "TrackerConfig",
    "TrackingResult",
    "TreeMap",
    "TreeTracker",
    "associate",
    "track_sequence",
    "write_kitti_tracking",
    "write_tree_map_csv",
    "write_tree_map_geojson",
    "write_tree_map_ply",
]
