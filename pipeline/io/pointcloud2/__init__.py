"""Moved to :mod:`pipeline.io.formats.pointcloud2`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.formats.pointcloud2 import (
    decode_pointcloud2,
)

__all__ = [
    "decode_pointcloud2",
]
