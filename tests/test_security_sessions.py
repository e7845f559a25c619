"""Sessions end with account changes; the review view re-checks its user (issue 15, item 8)."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Cluster, ClusterStatus, Role, User, UserUpdate
from app.runtime import Runtime
from app.services import auth as auth_service
from app.services import users as user_service
from labeler.scene import SequenceScene
from labeler.session import ReviewSession
from labeler.view import Actor
from tests.conftest import PASSWORD, bearer, make_user
from tests.support.review import toy_run
from tests.test_labeler_session import RecordingView

NEW_PASSWORD = "another-long-password"


def _me(client: TestClient, headers: dict[str, str]) -> int:
    client.cookies.clear()
    return client.get("/api/auth/me", headers=headers).status_code


def test_password_change_revokes_the_users_tokens(
    client: TestClient, users: dict[Role, User]
) -> None:
    ann_a = bearer(client, "annotator")
    ann_b = bearer(client, "annotator")
    admin = bearer(client, "admin")
    admin_other = bearer(client, "admin")
    ann_id = users[Role.annotator].id
    response = client.patch(f"/api/users/{ann_id}", json={"password": NEW_PASSWORD}, headers=admin)
    assert response.status_code == 200, response.text
    assert _me(client, ann_a) == _me(client, ann_b) == 401
    assert _me(client, bearer(client, "annotator", NEW_PASSWORD)) == 200
    # The admin's own password: the session making the change stays, the others end.
    admin_id = users[Role.admin].id
    changed = client.patch(f"/api/users/{admin_id}", json={"password": NEW_PASSWORD}, headers=admin)
    assert changed.status_code == 200
    assert _me(client, admin) == 200
    assert _me(client, admin_other) == 401
    # A role change alone keeps sessions (the role is read on every request).
    lead = bearer(client, "lead")
    lead_id = users[Role.lead].id
    assert client.patch(f"/api/users/{lead_id}", json={"role": "viewer"}, headers=admin).is_success
    assert _me(client, lead) == 200


def test_cli_password_change_revokes_too(runtime: Runtime, session: Session) -> None:
    user = make_user(session, "ann", Role.annotator)
    token, _ = auth_service.login(
        session, username="ann", password=PASSWORD, secret_key="k" * 40, ttl_h=1.0
    )
    user_service.update_user(session, user_id=user.id or 0, data=UserUpdate(password=NEW_PASSWORD))
    try:
        auth_service.resolve_token(session, token=token, secret_key="k" * 40)
    except auth_service.AuthenticationRequired:
        pass
    else:
        raise AssertionError("the old token still works after a password change")


def _review(runtime: Runtime, session: Session) -> tuple[ReviewSession, RecordingView, int, User]:
    toy = toy_run(session, runtime.settings.data_dir)
    user = make_user(session, "ann", Role.annotator)
    scene = SequenceScene(
        engine=runtime.engine, settings=runtime.settings, sequence_id=toy.sequence_id
    )
    view = RecordingView()
    actor = Actor(user_id=user.id or 0, username=user.username, role=user.role)
    review = ReviewSession(scene=scene, actor=actor, view=view)
    assert review.select(toy.a)
    return review, view, toy.a, user


def _status(runtime: Runtime, cluster_id: int) -> ClusterStatus:
    with session_scope(runtime.engine) as s:
        row = s.get(Cluster, cluster_id)
        assert row is not None
        return ClusterStatus(row.status)


def test_review_view_uses_the_current_role(runtime: Runtime, session: Session) -> None:
    review, view, cluster_id, user = _review(runtime, session)
    user_service.update_user(session, user_id=user.id or 0, data=UserUpdate(role=Role.viewer))
    assert not review.accept()
    assert view.last[0] == "Not possible" and "annotator role" in view.last[1]
    assert _status(runtime, cluster_id) == ClusterStatus.proposed


def test_review_view_refuses_a_deactivated_user(runtime: Runtime, session: Session) -> None:
    review, view, cluster_id, user = _review(runtime, session)
    user_service.update_user(session, user_id=user.id or 0, data=UserUpdate(is_active=False))
    assert not review.accept()
    assert "no longer active" in view.last[1]
    assert _status(runtime, cluster_id) == ClusterStatus.proposed


def test_review_view_refuses_after_logout(runtime: Runtime, session: Session) -> None:
    review, view, cluster_id, _user = _review(runtime, session)
    token, _ = auth_service.login(
        session, username="ann", password=PASSWORD, secret_key="k" * 40, ttl_h=1.0
    )
    assert review.delete()  # signed in: allowed
    review.select(cluster_id)
    assert auth_service.logout(session, token=token, secret_key="k" * 40)
    assert not review.restore()
    assert "signed out" in view.last[1]
    assert _status(runtime, cluster_id) == ClusterStatus.deleted
