"""Login sessions: opaque random tokens; the database holds only their keyed hashes."""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from datetime import timedelta

from sqlmodel import Session, col, select

from app.models import AuthSession, User, utcnow
from app.services import audit
from app.services.errors import AuthenticationRequired, TooManyAttempts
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
    # One query per request (the session row and its user together).
    row = session.exec(
        select(User, AuthSession.revoked_at, AuthSession.expires_at)
        .join(AuthSession, col(AuthSession.user_id) == col(User.id))
        .where(AuthSession.token_hash == token_hash(token, secret_key=secret_key))
    ).first()
    if row is None:
        raise AuthenticationRequired("session expired or invalid; log in again")
    user, revoked_at, expires_at = row
    if revoked_at is not None or expires_at <= utcnow() or not user.is_active:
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


def revoke_sessions(session: Session, *, user_id: int, except_token_hash: str | None = None) -> int:
    """Mark every open session of a user revoked but the one of ``except_token_hash``.

    Does not commit (the caller's transaction does). Returns how many were revoked.
    """
    query = select(AuthSession).where(
        AuthSession.user_id == user_id, col(AuthSession.revoked_at).is_(None)
    )
    if except_token_hash is not None:
        query = query.where(AuthSession.token_hash != except_token_hash)
    rows = session.exec(query).all()
    now = utcnow()
    for row in rows:
        row.revoked_at = now
        session.add(row)
    return len(rows)


def revoke_all(session: Session, *, user_id: int) -> int:
    """Revoke every open session of a user (after a password change). Commits."""
    count = revoke_sessions(session, user_id=user_id)
    session.commit()
    return count


def signed_in_user(session: Session, *, user_id: int) -> User:
    """The user behind a long-lived connection (the review view), checked again now.

    AuthenticationRequired when the account is gone or deactivated, or had sessions and has none
    open left (logged out, password changed, sessions expired). The returned row carries the
    current role.
    """
    user = session.get(User, user_id)
    if user is None or not user.is_active:
        raise AuthenticationRequired("your account is no longer active; log in again")
    live = session.exec(
        select(AuthSession.id).where(
            AuthSession.user_id == user_id,
            col(AuthSession.revoked_at).is_(None),
            AuthSession.expires_at > utcnow(),
        )
    ).first()
    if live is None:
        ever = session.exec(select(AuthSession.id).where(AuthSession.user_id == user_id)).first()
        if ever is not None:  # a user who never logged in is a trusted caller's (tests, scripts)
            raise AuthenticationRequired("you were signed out; log in again")
    return user


class LoginThrottle:
    """Failed logins counted per user name and per client address, in memory (one process).

    After ``max_per_user`` failures for one name, or ``max_per_address`` from one address, within
    ``window_s`` seconds, further attempts are refused (:class:`TooManyAttempts`, a 429 with
    ``Retry-After``) until the oldest failure leaves the window; the password is not even checked.
    A successful login clears its name's failures. Thread-safe.

    Parameters
    ----------
    max_per_user : int
        Failures of one user name per window; >= 1.
    max_per_address : int
        Failures from one client address per window; >= 1.
    window_s : float
        Length of the sliding window, seconds; > 0.
    clock : callable, default=time.monotonic
        Seconds (replaceable in tests).
    """

    def __init__(
        self,
        *,
        max_per_user: int,
        max_per_address: int,
        window_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_per_user < 1 or max_per_address < 1:
            raise ValueError("login throttle limits must be >= 1")
        if not window_s > 0:
            raise ValueError(f"login throttle window must be > 0 s, got {window_s}")
        self.max_per_user, self.max_per_address = max_per_user, max_per_address
        self.window_s = window_s
        self.clock = clock
        self._lock = threading.Lock()
        self._failures: dict[tuple[str, str], deque[float]] = {}

    def _recent(self, key: tuple[str, str], now: float) -> deque[float]:
        times = self._failures.get(key)
        if times is None:
            return deque()
        while times and times[0] <= now - self.window_s:
            times.popleft()
        if not times:
            del self._failures[key]
        return times

    def check(self, *, username: str, address: str) -> None:
        """Raise :class:`TooManyAttempts` when either key is over its limit."""
        now = self.clock()
        with self._lock:
            for key, limit in (
                (("user", username.lower()), self.max_per_user),
                (("address", address), self.max_per_address),
            ):
                times = self._recent(key, now)
                if len(times) >= limit:
                    retry = max(1, math.ceil(times[0] + self.window_s - now))
                    raise TooManyAttempts(
                        f"too many failed logins; try again in {retry} s", retry_after_s=retry
                    )
            if len(self._failures) > 100_000:  # bounded memory under a flood of names
                for key in list(self._failures):
                    self._recent(key, now)

    def failed(self, *, username: str, address: str) -> None:
        now = self.clock()
        with self._lock:
            for key in (("user", username.lower()), ("address", address)):
                self._failures.setdefault(key, deque()).append(now)

    def succeeded(self, *, username: str) -> None:
        with self._lock:
            self._failures.pop(("user", username.lower()), None)
