"""Liveness and readiness (public)."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from app import __version__
from app.api.deps import RuntimeDep

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
def health(runtime: RuntimeDep) -> dict[str, str]:
    with runtime.engine.connect() as conn:
        conn.execute(text("SELECT 1"))
    return {"status": "ok", "version": __version__, "database": "ok"}
