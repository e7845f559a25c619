"""Moved to :mod:`pipeline.store.arraystore`; this re-export goes in a later release (ADR 0009)."""

from pipeline.store.arraystore import (
    FRAME_PARTS,
    MAP_COLORS_KEY,
    MAP_POINTS_KEY,
    ArrayInfo,
    ArrayIntegrityError,
    ArrayNotFoundError,
    ArrayStore,
    VerifyProblem,
    VerifyReport,
    clusterset_labels_key,
    frame_key,
    verify_array,
)

__all__ = [
    "FRAME_PARTS",
    "MAP_COLORS_KEY",
    "MAP_POINTS_KEY",
    "ArrayInfo",
    "ArrayIntegrityError",
    "ArrayNotFoundError",
    "ArrayStore",
    "VerifyProblem",
    "VerifyReport",
    "clusterset_labels_key",
    "frame_key",
    "verify_array",
]
