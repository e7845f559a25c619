"""The audit log: who changed what, with the state before and after."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, utcnow


class AuditEvent(SQLModel, table=True):
    __tablename__ = "audit_event"

    id: int | None = Field(default=None, primary_key=True)
    user_id: int | None = Field(
        default=None, foreign_key="user.id", index=True, ondelete="SET NULL"
    )
    action: str = Field(max_length=64, index=True)
    object_type: str = Field(max_length=64)
    object_id: int | None = Field(default=None, index=True)
    before: dict[str, Any] | None = Field(default=None, sa_type=JSONType)
    after: dict[str, Any] | None = Field(default=None, sa_type=JSONType)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime, index=True)
    undone_at: datetime | None = Field(
        default=None, sa_type=UTCDateTime, description="When its user undid it (None: in effect)."
    )
    undo_of_id: int | None = Field(
        default=None,
        foreign_key="audit_event.id",
        ondelete="SET NULL",
        description="For review.undo and review.redo events: the event undone or redone.",
    )


class AuditEventPublic(SQLModel):
    id: int
    user_id: int | None
    action: str
    object_type: str
    object_id: int | None
    before: dict[str, Any] | None
    after: dict[str, Any] | None
    created_at: datetime
    undone_at: datetime | None
    undo_of_id: int | None
