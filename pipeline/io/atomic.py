"""Atomic file writing and chunked SHA-256 for :mod:`pipeline.io.arraystore`.

A file is written to a uniquely named hidden temporary file beside its target
(:func:`temp_paths`), flushed and fsynced (:func:`create_synced`), then moved into place with
:func:`os.replace` by the caller; :func:`fsync_dir` then makes the rename itself durable.
:func:`ensure_dir_synced` creates missing directories durably, and :func:`sha256_of` hashes an
open file in :data:`CHUNK_BYTES` chunks. See ``docs/storage.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "CHUNK_BYTES",
    "create_synced",
    "ensure_dir_synced",
    "fsync_dir",
    "sha256_of",
    "temp_paths",
]

CHUNK_BYTES = 1 << 20


def sha256_of(f: BinaryIO) -> str:
    """SHA-256 of an open binary file from its start, read in 1 MiB chunks."""
    f.seek(0)
    h = hashlib.sha256()
    for chunk in iter(lambda: f.read(CHUNK_BYTES), b""):
        h.update(chunk)
    return h.hexdigest()


def fsync_dir(path: Path) -> None:
    """Fsync the directory ``path`` so that renames and unlinks in it survive a crash (POSIX)."""
    if os.name != "posix":
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def ensure_dir_synced(directory: Path) -> None:
    """Create ``directory`` and its missing parents, fsyncing each changed parent."""
    if directory.is_dir():
        return
    ensure_dir_synced(directory.parent)
    with contextlib.suppress(FileExistsError):
        directory.mkdir()
    fsync_dir(directory.parent)


@contextlib.contextmanager
def temp_paths(*targets: Path) -> Iterator[tuple[Path, ...]]:
    """Yield one hidden temporary path beside each target, sharing one unique token.

    The name is ``.<name>.<pid>.<random>.tmp``. On exit, normal or not, every temporary file
    still present (one not yet moved into place with :func:`os.replace`) is removed.
    """
    token = f"{os.getpid()}.{secrets.token_hex(6)}.tmp"
    tmps = tuple(target.with_name(f".{target.name}.{token}") for target in targets)
    try:
        yield tmps
    finally:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def create_synced(path: Path) -> Iterator[BinaryIO]:
    """Create ``path`` exclusively (``"xb"``); after the block succeeds, flush and fsync it."""
    with open(path, "xb") as f:
        yield f
        f.flush()
        os.fsync(f.fileno())
