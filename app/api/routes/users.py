"""User administration (admin only)."""

from __future__ import annotations

from fastapi import APIRouter, status

from app.api.deps import AdminUser, SessionDep
from app.api.listing import Page
from app.models import UserCreate, UserPublic, UserUpdate
from app.services import users as user_service

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("")
def list_users(_admin: AdminUser, session: SessionDep) -> Page[UserPublic]:
    users = [UserPublic.model_validate(u) for u in user_service.list_users(session)]
    return Page(data=users, count=len(users))


@router.post("", status_code=status.HTTP_201_CREATED)
def create_user(body: UserCreate, admin: AdminUser, session: SessionDep) -> UserPublic:
    user = user_service.create_user(session, data=body, actor_id=admin.id)
    return UserPublic.model_validate(user)


@router.get("/{user_id}")
def get_user(user_id: int, _admin: AdminUser, session: SessionDep) -> UserPublic:
    return UserPublic.model_validate(user_service.get_user(session, user_id=user_id))


@router.patch("/{user_id}")
def update_user(
    user_id: int, body: UserUpdate, admin: AdminUser, session: SessionDep
) -> UserPublic:
    user = user_service.update_user(session, user_id=user_id, data=body, actor_id=admin.id)
    return UserPublic.model_validate(user)
