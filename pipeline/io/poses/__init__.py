"""Moved to :mod:`pipeline.io.formats.poses`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.poses import (
    detect_pose_format,
    read_folder_poses,
    read_kitti_odometry,
    read_kitti_times,
    read_poses_any,
    read_tum,
)

__all__ = [
    "detect_pose_format",
    "read_folder_poses",
    "read_kitti_odometry",
    "read_kitti_times",
    "read_poses_any",
    "read_tum",
]
