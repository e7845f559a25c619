"""Atomic, durable file writing (the one implementation) and chunked SHA-256.

:func:`write_atomic` writes one whole file: a uniquely named hidden temporary file beside the
target (:func:`temp_paths`), written, flushed and fsynced (:func:`create_synced`), moved into
place with :func:`os.replace`, then the directory fsynced (:func:`fsync_dir`) so that the rename
itself survives a crash. A reader sees the old file or the new one, never a part; on an exception
the target is untouched and no temporary file is left. :mod:`pipeline.store.arraystore` uses the
same pieces for its multi-file commits. :func:`ensure_dir_synced` creates missing directories
durably, and :func:`sha256_of` hashes an open file in :data:`CHUNK_BYTES` chunks. See
``docs/storage.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from pipeline.store.fence import check_fence

__all__ = [
    "CHUNK_BYTES",
    "create_synced",
    "ensure_dir_synced",
    "fsync_dir",
    "sha256_of",
    "sync_tree",
    "temp_paths",
    "write_atomic",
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


def write_atomic(
    path: Path, content: bytes | Callable[[BinaryIO], object], *, durable: bool = True
) -> Path:
    """Write the file ``path`` atomically and durably; returns ``path``.

    Parameters
    ----------
    path : Path
        Target file. Missing parent directories are created (durably); an existing file is
        replaced only once the new content is complete and on disk.
    content : bytes or callable
        The file's bytes, or a function writing them to the open binary file it is handed
        (e.g. ``lambda f: np.savez(f, **arrays)``).
    durable : bool, default=True
        Fsync the file and its directory. ``False`` keeps the atomic rename but leaves the
        flush to the caller: for files staged in a temporary tree that is made durable once, as
        a whole, before it is renamed into place (:func:`sync_tree`).

    Notes
    -----
    Steps: a temporary file ``.<name>.<pid>.<random>.tmp`` beside the target is created
    exclusively, written, flushed and fsynced, checked against the running job's fence
    (:func:`pipeline.store.fence.check_fence`), renamed onto the target with :func:`os.replace`,
    and the directory is fsynced. If anything raises, the temporary file is removed and the
    target keeps its previous content (or stays absent). The new file gets the permissions of
    ``open(path, "wb")`` (``0o666`` less the umask).
    """
    path = Path(path)
    if not durable:
        path.parent.mkdir(parents=True, exist_ok=True)
        with temp_paths(path) as (tmp,):
            with open(tmp, "xb") as f:
                _write_content(f, content)
            check_fence()
            os.replace(tmp, path)
        return path
    ensure_dir_synced(path.parent)
    with temp_paths(path) as (tmp,):
        with create_synced(tmp) as f:
            _write_content(f, content)
        check_fence()
        os.replace(tmp, path)
    fsync_dir(path.parent)
    return path


def _write_content(f: BinaryIO, content: bytes | Callable[[BinaryIO], object]) -> None:
    if isinstance(content, bytes | bytearray | memoryview):
        f.write(content)
    else:
        content(f)


def sync_tree(root: Path) -> None:
    """Make a staged tree of files written with ``durable=False`` durable before it is renamed.

    One :func:`os.sync` (every dirty page of the machine is written) instead of one fsync per
    file and directory: thousands of small files cost one flush instead of thousands.
    """
    if not Path(root).is_dir():
        raise ValueError(f"{root} is not a directory")
    os.sync()
