"""Users, passwords and login sessions at the service level."""

from __future__ import annotations

from datetime import timedelta

import pytest
from sqlmodel import Session, select

from app.models import AuditEvent, AuthSession, Role, UserCreate, UserUpdate, utcnow
from app.services import auth as auth_service
from app.services import users as user_service
from app.services.errors import AuthenticationRequired, Conflict, InvalidInput
from app.services.passwords import hash_password, verify_password
from tests.conftest import PASSWORD, make_user

KEY = "k" * 48


def test_password_hash_is_argon2_and_verifies() -> None:
    hashed = hash_password("s3cret-pass")
    assert hashed.startswith("$argon2id$")
    assert verify_password(hashed, "s3cret-pass")
    assert not verify_password(hashed, "s3cret-pasS")
    assert not verify_password("not-a-hash", "x")


def test_create_user_and_duplicates(session: Session) -> None:
    user = make_user(session, "ann", Role.annotator)
    assert user.id is not None
    assert user.password_hash != PASSWORD
    with pytest.raises(Conflict, match="user 'ann' already exists"):
        make_user(session, "ann", Role.viewer)
    events = session.exec(select(AuditEvent).where(AuditEvent.action == "user.create")).all()
    assert [e.object_id for e in events] == [user.id]
    assert events[0].after == {"username": "ann", "role": "annotator", "is_active": True}


def test_user_create_validation() -> None:
    with pytest.raises(ValueError, match="at least 8 characters"):
        UserCreate(username="ok", password="short")
    with pytest.raises(ValueError, match="pattern"):
        UserCreate(username="bad name", password="long-enough")


def test_login_resolve_logout(session: Session) -> None:
    user = make_user(session, "lead", Role.lead)
    token, logged_in = auth_service.login(
        session, username="lead", password=PASSWORD, secret_key=KEY, ttl_h=1
    )
    assert logged_in.id == user.id
    assert logged_in.last_login_at is not None
    row = session.exec(select(AuthSession)).one()
    assert row.token_hash != token
    assert len(row.token_hash) == 64
    assert auth_service.resolve_token(session, token=token, secret_key=KEY).id == user.id
    with pytest.raises(AuthenticationRequired):
        auth_service.resolve_token(session, token=token, secret_key="other" * 10)
    assert auth_service.logout(session, token=token, secret_key=KEY)
    assert not auth_service.logout(session, token=token, secret_key=KEY)
    with pytest.raises(AuthenticationRequired, match="log in again"):
        auth_service.resolve_token(session, token=token, secret_key=KEY)


def test_wrong_password_unknown_user_inactive_all_look_the_same(session: Session) -> None:
    user = make_user(session, "v", Role.viewer)
    messages = set()
    for name, password in (("v", "wrong-password"), ("nobody", PASSWORD)):
        with pytest.raises(AuthenticationRequired) as info:
            auth_service.login(session, username=name, password=password, secret_key=KEY, ttl_h=1)
        messages.add(info.value.detail)
    assert user.id is not None
    make_user(session, "boss", Role.admin)
    user_service.update_user(session, user_id=user.id, data=UserUpdate(is_active=False))
    with pytest.raises(AuthenticationRequired) as info:
        auth_service.login(session, username="v", password=PASSWORD, secret_key=KEY, ttl_h=1)
    messages.add(info.value.detail)
    assert messages == {"invalid username or password"}


def test_expired_session_is_refused(session: Session) -> None:
    make_user(session, "lead", Role.lead)
    token, _ = auth_service.login(
        session, username="lead", password=PASSWORD, secret_key=KEY, ttl_h=1
    )
    row = session.exec(select(AuthSession)).one()
    row.expires_at = utcnow() - timedelta(seconds=1)
    session.add(row)
    session.commit()
    with pytest.raises(AuthenticationRequired):
        auth_service.resolve_token(session, token=token, secret_key=KEY)


def test_last_admin_cannot_be_demoted(session: Session) -> None:
    admin = make_user(session, "root", Role.admin)
    assert admin.id is not None
    with pytest.raises(Conflict, match="last active admin"):
        user_service.update_user(session, user_id=admin.id, data=UserUpdate(role=Role.lead))
    with pytest.raises(Conflict, match="last active admin"):
        user_service.update_user(session, user_id=admin.id, data=UserUpdate(is_active=False))
    make_user(session, "root2", Role.admin)
    demoted = user_service.update_user(session, user_id=admin.id, data=UserUpdate(role=Role.lead))
    assert demoted.role == Role.lead


def test_password_change_and_revoke_all(session: Session) -> None:
    user = make_user(session, "ann", Role.annotator)
    assert user.id is not None
    tokens = [
        auth_service.login(session, username="ann", password=PASSWORD, secret_key=KEY, ttl_h=1)[0]
        for _ in range(2)
    ]
    user_service.update_user(session, user_id=user.id, data=UserUpdate(password="new-password-1"))
    # The password change revoked both sessions already (issue 15, item 8).
    assert auth_service.revoke_all(session, user_id=user.id) == 0
    for token in tokens:
        with pytest.raises(AuthenticationRequired):
            auth_service.resolve_token(session, token=token, secret_key=KEY)
    auth_service.login(session, username="ann", password="new-password-1", secret_key=KEY, ttl_h=1)
    event = session.exec(select(AuditEvent).where(AuditEvent.action == "user.update")).one()
    assert event.after is not None
    assert event.after["password"] == "changed"
    assert "new-password-1" not in str(event.after)


def test_role_order() -> None:
    assert Role.admin.at_least(Role.lead)
    assert Role.lead.at_least(Role.annotator)
    assert not Role.viewer.at_least(Role.annotator)
    assert Role.annotator.at_least(Role.annotator)


def test_invalid_input_is_a_domain_error() -> None:
    assert issubclass(InvalidInput, Exception)
