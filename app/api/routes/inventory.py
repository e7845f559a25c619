"""A sequence's field inventory (ground truth): attach one as CSV text, read it back."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.params import IdPath
from app.services import inventory as inventory_service

router = APIRouter(prefix="/api/sequences", tags=["inventory"])


class InventoryUpload(BaseModel):
    """A field inventory as CSV text with its column mapping."""

    model_config = ConfigDict(extra="forbid")

    csv: str = Field(min_length=1, max_length=inventory_service.MAX_CSV_CHARS)
    filename: str = Field(default="inventory.csv", min_length=1, max_length=255)
    columns: dict[str, str] = Field(
        default_factory=dict,
        description="Field (id, x, y, dbh, species, height) -> the CSV's column name.",
    )
    dbh_unit: Literal["m", "cm", "mm"] = "m"


@router.put("/{sequence_id}/inventory")
def attach_inventory(
    sequence_id: IdPath,
    body: InventoryUpload,
    lead: LeadUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> dict[str, Any]:
    """Store the inventory as the sequence's ground truth (replacing an earlier one); 422 naming
    the reason when it cannot be used."""
    return inventory_service.attach_inventory(
        session,
        data_dir=runtime.settings.data_dir,
        sequence_id=sequence_id,
        mapping=inventory_service.mapping_of(body.columns, body.dbh_unit),
        actor_id=lead.id,
        text=body.csv,
        source=body.filename,
    )


@router.get("/{sequence_id}/inventory")
def get_inventory(
    sequence_id: IdPath, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """The stored inventory: source, mapping, skipped rows and the trees (404 when none)."""
    return inventory_service.inventory_summary(
        session, data_dir=runtime.settings.data_dir, sequence_id=sequence_id
    )
