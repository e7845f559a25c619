"""Moved to :mod:`pipeline.io.formats.depth`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.depth import (
    IMAGE_SUFFIXES,
    DepthFolderSource,
    compute_depth_frame,
    depth_to_points,
    list_image_files,
    open_depth_folder,
    read_color_image,
    read_depth_png,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "DepthFolderSource",
    "compute_depth_frame",
    "depth_to_points",
    "list_image_files",
    "open_depth_folder",
    "read_color_image",
    "read_depth_png",
]
