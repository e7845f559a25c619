"""Moved to :mod:`pipeline.io.formats.rosbag`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.rosbag import (
    CLOUD_TYPE,
    POSE_TYPES,
    RosbagSource,
    decode_pointcloud2,
    list_topics,
)

__all__ = [
    "CLOUD_TYPE",
    "POSE_TYPES",
    "RosbagSource",
    "decode_pointcloud2",
    "list_topics",
]
