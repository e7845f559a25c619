"""Sequence overviews for the dashboard's pages: per-stage status, next step, top-down map."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from app.api.deps import RuntimeDep, SessionDep, ViewerUser
from app.api.params import IdPath
from app.services import sequence_overview
from app.services import sequences as sequence_service

router = APIRouter(prefix="/api/sequences", tags=["sequences"])


@router.get("/status")
def list_sequence_status(
    _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """Every sequence's per-stage status and next step: ``{"data": [...], "count": n}``."""
    data = [
        sequence_overview.sequence_status(session, sequence=s, data_dir=runtime.settings.data_dir)
        for s in sequence_service.list_sequences(session, limit=5000)
    ]
    return {"data": data, "count": len(data)}


@router.get("/{sequence_id}/status")
def get_sequence_status(
    sequence_id: IdPath, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """Stages (ingested, fused, clustered, reviewed x of y, labelled, sparsified, exported) and
    the next step (a job kind, ``review``, or none) with a sentence that says why."""
    sequence = sequence_service.get_sequence(session, sequence_id=sequence_id)
    return sequence_overview.sequence_status(
        session, sequence=sequence, data_dir=runtime.settings.data_dir
    )


@router.get("/{sequence_id}/map-preview")
def get_map_preview(
    sequence_id: IdPath,
    _user: ViewerUser,
    session: SessionDep,
    runtime: RuntimeDep,
    max_points: Annotated[int, Query(ge=1, le=50_000)] = 4000,
) -> dict[str, Any]:
    """A thinned top-down view of the map (x, y in metres) and the latest run's cluster boxes."""
    return sequence_overview.map_preview(
        session, sequence_id=sequence_id, data_dir=runtime.settings.data_dir,
        max_points=max_points,
    )  # fmt: skip
