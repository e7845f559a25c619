"""Moved to :mod:`pipeline.io.formats.kitti`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.kitti import (
    CALIB_KEYS,
    KittiCalib,
    KittiLabel,
    calib_from_intrinsics,
    format_label_line,
    label_from_box,
    parse_label_line,
    read_calib_file,
    read_label_file,
    read_velodyne,
    write_calib_file,
    write_label_file,
    write_velodyne,
)

__all__ = [
    "CALIB_KEYS",
    "KittiCalib",
    "KittiLabel",
    "calib_from_intrinsics",
    "format_label_line",
    "label_from_box",
    "parse_label_line",
    "read_calib_file",
    "read_label_file",
    "read_velodyne",
    "write_calib_file",
    "write_label_file",
    "write_velodyne",
]
