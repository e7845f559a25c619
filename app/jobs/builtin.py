"""The job kinds that ship with Arborist, registered at start-up."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from app.jobs.registry import JobKind, register
from app.models import Role


class VerifyStorageParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1, description="Sequence whose stored arrays are checked.")


def register_builtin() -> None:
    """Register every built-in kind (idempotent)."""
    register(
        JobKind(
            name="storage.verify",
            params_model=VerifyStorageParams,
            handler="app.jobs.handlers.storage:verify_sequence_storage",
            required_role=Role.lead,
            description="Check sizes and checksums of every array stored for a sequence.",
        )
    )
