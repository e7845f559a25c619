"""Job kinds: name, typed parameters, the role needed to launch, and the handler.

The registry lives in the services because submitting a job (:func:`app.services.jobs.enqueue`)
validates its parameters and the launcher's role against the kind; the runtime in ``app.jobs``
(worker, context, handlers) sits above and only looks kinds up. A kind is registered once per
process, at start-up (``app.jobs.builtin.register_builtin``), never at import time. The handler is
named by an import path so that kinds can be listed and validated without importing heavy pipeline
code.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from app.models import Role
from app.services.errors import InvalidInput
from app.services.schema import invalid_input

__all__ = ["Handler", "JobKind", "NoParams", "all_kinds", "get_kind", "register", "unregister"]

Handler = Callable[[Any, Any], dict[str, Any] | None]
"""``handler(context, params) -> result``: ``context`` is the runtime's
``app.jobs.context.JobContext`` (typed ``Any`` here so that the services never import the runtime
above them), ``params`` the validated parameter model, ``result`` a JSON-able summary or None."""


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class JobKind:
    """A kind of job. ``handler`` is ``"package.module:function"`` or a callable."""

    name: str
    params_model: type[BaseModel]
    handler: str | Handler
    required_role: Role = Role.lead
    description: str = ""

    def validate_params(self, params: dict[str, Any] | None) -> dict[str, Any]:
        """Validate and normalise parameters; :class:`InvalidInput` with a readable message."""
        try:
            model = self.params_model.model_validate(params or {})
        except ValidationError as exc:
            raise invalid_input(exc, what=f"job kind {self.name!r}") from exc
        return model.model_dump(mode="json")

    def resolve_handler(self) -> Handler:
        if callable(self.handler):
            return self.handler
        module_name, _, attr = self.handler.partition(":")
        func = getattr(importlib.import_module(module_name), attr)
        if not callable(func):
            raise TypeError(f"handler {self.handler} of job kind {self.name} is not callable")
        return func


_KINDS: dict[str, JobKind] = {}


def register(kind: JobKind, *, replace: bool = False) -> None:
    if kind.name in _KINDS and not replace and _KINDS[kind.name] != kind:
        raise ValueError(f"job kind {kind.name!r} is already registered")
    _KINDS[kind.name] = kind


def unregister(name: str) -> None:
    _KINDS.pop(name, None)


def get_kind(name: str) -> JobKind:
    try:
        return _KINDS[name]
    except KeyError:
        known = ", ".join(sorted(_KINDS)) or "none"
        raise InvalidInput(f"unknown job kind {name!r} (known: {known})") from None


def all_kinds() -> list[JobKind]:
    return [_KINDS[name] for name in sorted(_KINDS)]
