"""Login, logout and the current user."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from pydantic import BaseModel, Field

from app.api.deps import SESSION_COOKIE, CurrentUser, RuntimeDep, SessionDep, request_token
from app.models import UserPublic
from app.services import auth as auth_service
from app.services.errors import AuthenticationRequired

router = APIRouter(prefix="/api/auth", tags=["auth"])


class LoginRequest(BaseModel):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=256)


class LoginResponse(BaseModel):
    token: str
    token_type: str = "bearer"
    user: UserPublic


@router.post("/login")
def login(
    body: LoginRequest,
    request: Request,
    response: Response,
    session: SessionDep,
    runtime: RuntimeDep,
) -> LoginResponse:
    """Open a session. Repeated failures for one name or from one address answer 429."""
    throttle: auth_service.LoginThrottle = request.app.state.login_throttle
    address = request.client.host if request.client else "unknown"
    throttle.check(username=body.username, address=address)
    try:
        token, user = auth_service.login(
            session,
            username=body.username,
            password=body.password,
            secret_key=runtime.secret_key,
            ttl_h=runtime.settings.session_ttl_h,
        )
    except AuthenticationRequired:
        throttle.failed(username=body.username, address=address)
        raise
    throttle.succeeded(username=body.username)
    response.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=int(runtime.settings.session_ttl_h * 3600),
        httponly=True,
        samesite="strict",
        secure=runtime.settings.cookie_secure,
        path="/",
    )
    return LoginResponse(token=token, user=UserPublic.model_validate(user))


@router.post("/logout")
def logout(
    request: Request,
    response: Response,
    _user: CurrentUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> dict[str, bool]:
    token = request_token(request) or ""
    revoked = auth_service.logout(session, token=token, secret_key=runtime.secret_key)
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict")
    return {"logged_out": revoked}


@router.get("/me")
def me(user: CurrentUser) -> UserPublic:
    return UserPublic.model_validate(user)
