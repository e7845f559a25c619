"""Moved to :mod:`pipeline.store.fence`; this re-export goes in a later release (ADR 0009)."""

from pipeline.store.fence import (
    check_fence,
    fenced,
)

__all__ = [
    "check_fence",
    "fenced",
]
