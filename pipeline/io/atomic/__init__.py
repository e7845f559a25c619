"""Moved to :mod:`pipeline.store.atomic`; this re-export goes in a later release (ADR 0009)."""

from pipeline.store.atomic import (
    CHUNK_BYTES,
    create_synced,
    ensure_dir_synced,
    fsync_dir,
    sha256_of,
    sync_tree,
    temp_paths,
    write_atomic,
)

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
