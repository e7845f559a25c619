"""Request dependencies: runtime, database session, current user and role checks."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlmodel import Session
from starlette.requests import HTTPConnection

from app.db.engine import session_scope
from app.models import Role, User
from app.runtime import Runtime
from app.services import auth as auth_service
from app.services.errors import AuthenticationRequired, PermissionDenied

SESSION_COOKIE = "arborist_session"


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency on a worker
# thread, a hop that costs more than the dependency itself.
async def get_runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.runtime
    return runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


def get_db(runtime: RuntimeDep) -> Iterator[Session]:
    with session_scope(runtime.engine) as session:
        yield session


SessionDep = Annotated[Session, Depends(get_db)]


def request_token(request: Request) -> str | None:
    """The bearer token of the request, or its session cookie."""
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.cookies.get(SESSION_COOKIE)


def get_current_user(request: Request, session: SessionDep, runtime: RuntimeDep) -> User:
    token = request_token(request)
    if not token:
        raise AuthenticationRequired("not authenticated")
    return auth_service.resolve_token(session, token=token, secret_key=runtime.secret_key)


CurrentUser = Annotated[User, Depends(get_current_user)]


def require_role(role: Role) -> Callable[[User], Awaitable[User]]:
    async def check(user: CurrentUser) -> User:
        if not Role(user.role).at_least(role):
            raise PermissionDenied(f"this action needs the {role} role (you are {user.role})")
        return user

    return check


ViewerUser = CurrentUser
AnnotatorUser = Annotated[User, Depends(require_role(Role.annotator))]
LeadUser = Annotated[User, Depends(require_role(Role.lead))]
AdminUser = Annotated[User, Depends(require_role(Role.admin))]


def connection_token(conn: HTTPConnection) -> str | None:
    """The bearer token or session cookie of a request or a websocket handshake."""
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return conn.cookies.get(SESSION_COOKIE)


def connection_user(conn: HTTPConnection) -> User | None:
    """The signed-in user of a request or websocket handshake, or None (no or a bad session).

    Blocking (one database read in its own session): call it from a worker thread in async code.
    """
    token = connection_token(conn)
    if not token:
        return None
    runtime: Runtime = conn.app.state.runtime
    with session_scope(runtime.engine) as session:
        try:
            return auth_service.resolve_token(session, token=token, secret_key=runtime.secret_key)
        except AuthenticationRequired:
            return None


OptionalUser = Annotated[User | None, Depends(connection_user)]
"""The signed-in user or None, for pages that send anonymous visitors to the login page."""
