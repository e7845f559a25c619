"""Users and their roles."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum

from sqlmodel import Field, SQLModel

from app.models.common import UTCDateTime, enum_column, utcnow


class Role(StrEnum):
    """Roles, from most to least privileged."""

    admin = "admin"
    lead = "lead"
    annotator = "annotator"
    viewer = "viewer"

    @property
    def rank(self) -> int:
        return _RANKS[self]

    def at_least(self, other: Role) -> bool:
        """True when this role has every permission of ``other``."""
        return self.rank >= other.rank


_RANKS = {Role.viewer: 0, Role.annotator: 1, Role.lead: 2, Role.admin: 3}


class UserBase(SQLModel):
    username: str = Field(
        min_length=1,
        max_length=64,
        schema_extra={"pattern": r"^[A-Za-z0-9_.@-]+$"},
        sa_column_kwargs={"unique": True},
    )
    role: Role = Field(default=Role.viewer, sa_column=enum_column(Role))
    is_active: bool = True


class UserCreate(UserBase):
    password: str = Field(min_length=8, max_length=256)


class UserUpdate(SQLModel):
    role: Role | None = None
    is_active: bool | None = None
    password: str | None = Field(default=None, min_length=8, max_length=256)


class User(UserBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    password_hash: str
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    last_login_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class UserPublic(UserBase):
    id: int
    created_at: datetime
    last_login_at: datetime | None


class AuthSession(SQLModel, table=True):
    """A login session. Only the SHA-256 of the token is stored."""

    __tablename__ = "auth_session"

    id: int | None = Field(default=None, primary_key=True)
    token_hash: str = Field(index=True, unique=True, max_length=64)
    user_id: int = Field(foreign_key="user.id", index=True, ondelete="CASCADE")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    expires_at: datetime = Field(sa_type=UTCDateTime)
    revoked_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
