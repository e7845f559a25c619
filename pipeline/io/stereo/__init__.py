"""Moved to :mod:`pipeline.io.formats.stereo`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.stereo import (
    KITTI_CALIB_FILE,
    StereoFolderSource,
    StereoFrameTask,
    StereoParams,
    compute_stereo_frame,
    disparity_sgbm,
    disparity_to_points,
    open_stereo_folder,
    read_kitti_left_extrinsic,
    read_kitti_stereo_calib,
)

__all__ = [
    "KITTI_CALIB_FILE",
    "StereoFolderSource",
    "StereoFrameTask",
    "StereoParams",
    "compute_stereo_frame",
    "disparity_sgbm",
    "disparity_to_points",
    "open_stereo_folder",
    "read_kitti_left_extrinsic",
    "read_kitti_stereo_calib",
]
