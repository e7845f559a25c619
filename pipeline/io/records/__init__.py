"""Moved to :mod:`pipeline.store.records`; this re-export goes in a later release (ADR 0009)."""

from pipeline.store.records import (
    ArrayInfo,
    ArrayIntegrityError,
    ArrayNotFoundError,
    VerifyProblem,
    VerifyReport,
)

__all__ = [
    "ArrayInfo",
    "ArrayIntegrityError",
    "ArrayNotFoundError",
    "VerifyProblem",
    "VerifyReport",
]
