"""Shared CLI helpers: opening the runtime with clear errors."""

from __future__ import annotations

from typing import NoReturn

import typer

from app.db.migrate import DatabaseOutOfDate
from app.runtime import Runtime
from app.settings import Settings, get_settings


def fail(message: str, code: int = 1) -> NoReturn:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def open_runtime(settings: Settings | None = None) -> Runtime:
    """The runtime for the current settings; a readable error (exit 1) when the schema is wrong."""
    try:
        return Runtime.open(settings or get_settings())
    except DatabaseOutOfDate as exc:
        fail(str(exc))
    except ValueError as exc:
        fail(str(exc))
