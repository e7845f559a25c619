"""Bounded request parameters: every integer the API accepts fits the database's 64-bit columns.

Use :data:`IdPath` for ``{..._id}`` path parameters, :data:`IdQuery` for optional id filters,
:data:`OffsetQuery` for list offsets and :data:`BodyId` / :data:`BodyVersion` in request bodies, so
that ``2**63`` is a 422 that names the field instead of an overflow inside the database driver.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Path, Query
from pydantic import Field

MAX_ID = 2**63 - 1
"""Largest id (and version, offset) the database can hold."""

IdPath = Annotated[int, Path(ge=1, le=MAX_ID)]
IdQuery = Annotated[int | None, Query(ge=1, le=MAX_ID)]
OffsetQuery = Annotated[int, Query(ge=0, le=MAX_ID)]
BodyId = Annotated[int, Field(ge=1, le=MAX_ID)]
BodyVersion = Annotated[int, Field(ge=0, le=MAX_ID)]


def check_json_integers(value: Any, where: str = "params") -> Any:
    """``value`` unchanged when every integer nested in it fits 64 bits; else ``ValueError``.

    Job parameters are stored as JSON and their ids compared against 64-bit columns.
    """
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        if not -(2**63) <= value <= MAX_ID:
            raise ValueError(f"{where}: integer out of range (must fit 64 bits)")
        return value
    if isinstance(value, dict):
        for key, item in value.items():
            check_json_integers(item, f"{where}.{key}")
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            check_json_integers(item, f"{where}.{index}")
    return value
