"""Files in and out: the sequence folder format (:mod:`pipeline.io.sequence`) and foreign formats
(:mod:`pipeline.io.formats`).

The array store moved to :mod:`pipeline.store`; its names stay importable from here. The modules
at the old paths (``pipeline.io.arraystore``, ``pipeline.io.sequence_folder``, ...) only re-export
their new homes and go in a later release (ADR 0009).
"""

from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import (
    FRAME_PARTS,
    MAP_COLORS_KEY,
    MAP_POINTS_KEY,
    clusterset_labels_key,
    frame_key,
)
from pipeline.store.records import (
    ArrayInfo,
    ArrayIntegrityError,
    ArrayNotFoundError,
    VerifyProblem,
    VerifyReport,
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
]
