"""The array store: verified arrays on disk (never in the database), their key layout, atomic files.

* :mod:`~pipeline.store.arraystore`: :class:`ArrayStore` (write, read, verify, delete);
* :mod:`~pipeline.store.records`: its errors and result records;
* :mod:`~pipeline.store.layout`: every store key (frames, map, cluster runs, label patches);
* :mod:`~pipeline.store.atomic`: ``write_atomic`` and the fsync helpers every writer uses;
* :mod:`~pipeline.store.frames`: picklable loaders of a stored sequence's frames.

See ``docs/storage.md``.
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
