"""Where a sequence's arrays live, and storage errors as domain errors."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from app.models import Sequence
from app.services.errors import InvalidInput, StorageCorrupt
from pipeline.io.arraystore import ArrayIntegrityError, ArrayNotFoundError, ArrayStore

ProgressCallback = Callable[[int, int], None]


def sequence_store(data_dir: Path, sequence: Sequence) -> ArrayStore:
    if not sequence.storage_dir:
        raise InvalidInput(f"sequence {sequence.name!r} has no stored frames (ingest it first)")
    return ArrayStore(data_dir / sequence.storage_dir)


@contextmanager
def storage_errors() -> Iterator[None]:
    """Report corrupt or missing arrays as StorageCorrupt naming the file."""
    try:
        yield
    except ArrayIntegrityError as exc:
        raise StorageCorrupt(str(exc)) from exc
    except ArrayNotFoundError as exc:
        raise StorageCorrupt(f"missing stored array: {exc}") from exc
