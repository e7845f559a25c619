"""On-disk storage of point data (arrays never go into the database); see ``docs/storage.md``."""

from pipeline.io.arraystore import ArrayStore
from pipeline.io.layout import (
    FRAME_PARTS,
    MAP_COLORS_KEY,
    MAP_POINTS_KEY,
    clusterset_labels_key,
    frame_key,
)
from pipeline.io.records import (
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
