"""Login sessions: opaque random tokens; the database holds only their keyed hashes."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from datetime import timedelta

from sqlmodel import Session, col, select

from app.models import AuthSession, User, utcnow
from app.services import audit
from app.services.errors import AuthenticationRequired
from app.services.passwords import DUMMY_HASH, hash_password, needs_rehash, verify_password

TOKEN_BYTES = 32


def token_hash(token: str, *, secret_key: str) -> str:
    """HMAC-SHA256 of the token under the server's secret key (hex)."""
    return hmac.new(secret_key.encode(), token.encode(), hashlib.sha256).hexdigest()


def login(
    session: Session, *, username: str, password: str, secret_key: str, ttl_h: float
) -> tuple[str, User]:
    """Check the password and open a session. Returns ``(token, user)``. Commits.

    Raises :class:`AuthenticationRequired` with the same message for an unknown user, a wrong
    password and a deactivated account, so that names cannot be probed.
    """
    user = session.exec(select(User).where(User.username == username)).first()
    if user is None:
        verify_password(DUMMY_HASH, password)
        raise AuthenticationRequired("invalid username or password")
    if not verify_password(user.password_hash, password) or not user.is_active:
        raise AuthenticationRequired("invalid username or password")
    if needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    token = secrets.token_urlsafe(TOKEN_BYTES)
    now = utcnow()
    if user.id is None:
        raise RuntimeError("user row without id")
    session.add(
        AuthSession(
            token_hash=token_hash(token, secret_key=secret_key),
            user_id=user.id,
            created_at=now,
            expires_at=now + timedelta(hours=ttl_h),
        )
    )
    user.last_login_at = now
    session.add(user)
    audit.record(
        session, user_id=user.id, action="auth.login", object_type="user", object_id=user.id
    )
    session.commit()
    session.refresh(user)
    return token, user


def resolve_token(session: Session, *, token: str, secret_key: str) -> User:
    """The active user owning a valid, unexpired, unrevoked token; else AuthenticationRequired."""
    if not token or len(token) > 256:
        raise AuthenticationRequired("not authenticated")
    row = session.exec(
        select(AuthSession).where(
            AuthSession.token_hash == token_hash(token, secret_key=secret_key)
        )
    ).first()
    if row is None or row.revoked_at is not None or row.expires_at <= utcnow():
        raise AuthenticationRequired("session expired or invalid; log in again")
    user = session.get(User, row.user_id)
    if user is None or not user.is_active:
        raise AuthenticationRequired("session expired or invalid; log in again")
    return user


def logout(session: Session, *, token: str, secret_key: str) -> bool:
    """Revoke the session of ``token``. Returns whether one was open. Commits."""
    row = session.exec(
        select(AuthSession).where(
            AuthSession.token_hash == token_hash(token, secret_key=secret_key)
        )
    ).first()
    if row is None or row.revoked_at is not None:
        return False
    row.revoked_at = utcnow()
    session.add(row)
    audit.record(
        session,
        user_id=row.user_id,
        action="auth.logout",
        object_type="user",
        object_id=row.user_id,
    )
    session.commit()
    return True


def revoke_all(session: Session, *, user_id: int) -> int:
    """Revoke every open session of a user (after a password change). Commits."""
    rows = session.exec(
        select(AuthSession).where(
            AuthSession.user_id == user_id, col(AuthSession.revoked_at).is_(None)
        )
    ).all()
    now = utcnow()
    for row in rows:
        row.revoked_at = now
        session.add(row)
    session.commit()
    return len(rows)
