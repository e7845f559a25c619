"""Moved to :mod:`app.services.review.actions`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.actions import (
    ReviewAction,
    accept_all_proposed,
    apply_action,
)

__all__ = [
    "ReviewAction",
    "accept_all_proposed",
    "apply_action",
]
