"""Moved to :mod:`pipeline.io.sequence.records`; this re-export goes in a later release (ADR 0009)."""

from pipeline.io.sequence.records import (
    Calibration,
    Frame,
    GroundTruth,
    TreeRecord,
)

__all__ = [
    "Calibration",
    "Frame",
    "GroundTruth",
    "TreeRecord",
]
