"""Domain errors. The API maps each class to one HTTP status in ``app.api.errors``."""

from __future__ import annotations

from typing import Any


class DomainError(Exception):
    """Base of every error a service raises on purpose. ``detail`` is shown to the user."""

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class NotFound(DomainError):
    """The object does not exist (404)."""


class Conflict(DomainError):
    """The request conflicts with the stored state (409).

    ``current`` is the stored state as plain JSON data (a dict), taken before the session ends.
    """

    def __init__(self, detail: str, *, current: dict[str, Any] | None = None) -> None:
        super().__init__(detail)
        self.current = current


class InvalidInput(DomainError):
    """The request is well-formed but its content is unacceptable (422)."""


class AuthenticationRequired(DomainError):
    """No valid credentials were given (401)."""


class PermissionDenied(DomainError):
    """The user is known but lacks the role for this action (403)."""


class StorageCorrupt(DomainError):
    """Stored array data is missing, truncated or altered (500 with a clear message)."""


class TooManyAttempts(DomainError):
    """Too many failed attempts in a short time (429 with ``Retry-After``)."""

    def __init__(self, detail: str, *, retry_after_s: int) -> None:
        super().__init__(detail)
        self.retry_after_s = retry_after_s

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt through the constructor, whose second argument is keyword-only.
        return (_too_many_attempts, (self.detail, self.retry_after_s))


def _too_many_attempts(detail: str, retry_after_s: int) -> TooManyAttempts:
    return TooManyAttempts(detail, retry_after_s=retry_after_s)
