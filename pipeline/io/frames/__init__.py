"""Moved to :mod:`pipeline.store.frames`; this re-export goes in a later release (ADR 0009)."""

from pipeline.store.frames import (
    StoredFrames,
)

__all__ = [
    "StoredFrames",
]
