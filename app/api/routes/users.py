"""User administration (admin only)."""

from __future__ import annotations

from fastapi import APIRouter, Request, status
from pydantic import BaseModel

from app.api.deps import AdminUser, RuntimeDep, SessionDep, ViewerUser, request_token
from app.api.listing import Page
from app.api.params import IdPath
from app.models import UserCreate, UserPublic, UserUpdate
from app.services import auth as auth_service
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


class UserName(BaseModel):
    id: int
    username: str


class PasswordReset(BaseModel):
    user: UserPublic
    password: str


@router.get("/names")
def list_user_names(_user: ViewerUser, session: SessionDep) -> Page[UserName]:
    """Id and name of every user (any signed-in user): who launched a job, who reviewed."""
    data = [UserName(id=i, username=n) for i, n in user_service.user_names(session)]
    return Page(data=data, count=len(data))


@router.get("/{user_id}")
def get_user(user_id: IdPath, _admin: AdminUser, session: SessionDep) -> UserPublic:
    return UserPublic.model_validate(user_service.get_user(session, user_id=user_id))


@router.patch("/{user_id}")
def update_user(
    user_id: IdPath,
    body: UserUpdate,
    admin: AdminUser,
    session: SessionDep,
    request: Request,
    runtime: RuntimeDep,
) -> UserPublic:
    """Change a user; a password change signs the user out everywhere (but this session)."""
    token = request_token(request)
    keep = auth_service.token_hash(token, secret_key=runtime.secret_key) if token else None
    user = user_service.update_user(
        session, user_id=user_id, data=body, actor_id=admin.id, keep_token_hash=keep
    )
    return UserPublic.model_validate(user)


@router.post("/{user_id}/reset-password")
def reset_password(user_id: IdPath, admin: AdminUser, session: SessionDep) -> PasswordReset:
    """A new generated password, shown once in the answer; the user's sessions end."""
    user, password = user_service.reset_password(session, user_id=user_id, actor_id=admin.id)
    return PasswordReset(user=UserPublic.model_validate(user), password=password)
