"""User accounts."""

from __future__ import annotations

from sqlmodel import Session, col, select

from app.models import Role, User, UserCreate, UserUpdate
from app.services import audit
from app.services import auth as auth_service
from app.services.errors import Conflict, InvalidInput, NotFound
from app.services.passwords import MIN_PASSWORD_LENGTH, generate_password, hash_password


def _public(user: User) -> dict[str, object]:
    return {"username": user.username, "role": str(user.role), "is_active": user.is_active}


def create_user(session: Session, *, data: UserCreate, actor_id: int | None = None) -> User:
    """Create a user; the name must be free. Commits."""
    existing = session.exec(select(User).where(User.username == data.username)).first()
    if existing is not None:
        raise Conflict(f"user {data.username!r} already exists")
    if len(data.password) < MIN_PASSWORD_LENGTH:
        raise InvalidInput(f"password must have at least {MIN_PASSWORD_LENGTH} characters")
    user = User(
        username=data.username,
        role=Role(data.role),
        is_active=data.is_active,
        password_hash=hash_password(data.password),
    )
    session.add(user)
    session.flush()
    audit.record(
        session,
        user_id=actor_id,
        action="user.create",
        object_type="user",
        object_id=user.id,
        after=_public(user),
    )
    session.commit()
    session.refresh(user)
    return user


def get_user(session: Session, *, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None:
        raise NotFound(f"user {user_id} not found")
    return user


def get_user_by_name(session: Session, *, username: str) -> User | None:
    return session.exec(select(User).where(User.username == username)).first()


def list_users(session: Session) -> list[User]:
    return list(session.exec(select(User).order_by(col(User.id))))


def update_user(
    session: Session,
    *,
    user_id: int,
    data: UserUpdate,
    actor_id: int | None = None,
    keep_token_hash: str | None = None,
) -> User:
    """Change role, active flag or password. The last active admin cannot be demoted. Commits.

    A password change (and a deactivation) revokes the user's open sessions, all but the one whose
    token hash is ``keep_token_hash`` (the session making the change, when it is the user's own).
    """
    user = get_user(session, user_id=user_id)
    before = _public(user)
    losing_admin = user.role == Role.admin and (
        (data.role is not None and data.role != Role.admin) or data.is_active is False
    )
    if losing_admin and _active_admin_count(session) <= 1:
        raise Conflict("cannot demote or deactivate the last active admin")
    if data.role is not None:
        user.role = Role(data.role)
    if data.is_active is not None:
        user.is_active = data.is_active
    if data.password is not None:
        user.password_hash = hash_password(data.password)
    revoked = 0
    if data.password is not None or data.is_active is False:
        revoked = auth_service.revoke_sessions(
            session, user_id=user_id, except_token_hash=keep_token_hash
        )
    session.add(user)
    after = _public(user)
    if data.password is not None:
        after["password"] = "changed"
    if revoked:
        after["sessions_revoked"] = revoked
    audit.record(
        session,
        user_id=actor_id,
        action="user.update",
        object_type="user",
        object_id=user.id,
        before=before,
        after=after,
    )
    session.commit()
    session.refresh(user)
    return user


def _active_admin_count(session: Session) -> int:
    query = select(User).where(User.role == Role.admin, col(User.is_active).is_(True))
    return len(list(session.exec(query)))


def reset_password(
    session: Session, *, user_id: int, actor_id: int | None = None
) -> tuple[User, str]:
    """Give a user a new generated password (returned once, never stored in clear) and sign
    them out everywhere. Commits (through :func:`update_user`)."""
    password = generate_password()
    user = update_user(
        session, user_id=user_id, data=UserUpdate(password=password), actor_id=actor_id
    )
    return user, password


def user_names(session: Session) -> list[tuple[int, str]]:
    """``(id, username)`` of every user, for showing who launched or reviewed what."""
    rows = session.exec(select(User.id, User.username).order_by(col(User.id))).all()
    return [(int(i), str(n)) for i, n in rows if i is not None]
