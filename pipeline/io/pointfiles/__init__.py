"""Moved to :mod:`pipeline.io.formats.pointfiles`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.pointfiles import (
    MAP_FILE,
    POINT_FILE_EXTENSIONS,
    PointFileFolderSource,
    cloud_header_point_count,
    natural_key,
    read_cloud_file,
    read_map_ply,
    read_point_file,
)

__all__ = [
    "MAP_FILE",
    "POINT_FILE_EXTENSIONS",
    "PointFileFolderSource",
    "cloud_header_point_count",
    "natural_key",
    "read_cloud_file",
    "read_map_ply",
    "read_point_file",
]
