"""Shared fixtures: a fresh data directory, database and app per test."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.db.engine import session_scope
from app.main import create_app
from app.models import Role, User, UserCreate
from app.runtime import Runtime
from app.services import users as user_service
from app.settings import Settings

PASSWORD = "correct-horse-battery"


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        data_dir=tmp_path / "data",
        executor="serial",
        heartbeat_s=0.2,
        stale_after_s=2.0,
        worker_poll_s=0.05,
    )


@pytest.fixture
def runtime(settings: Settings) -> Iterator[Runtime]:
    rt = Runtime.open(settings)
    yield rt
    rt.close()


@pytest.fixture
def session(runtime: Runtime) -> Iterator[Session]:
    with session_scope(runtime.engine) as s:
        yield s


def make_user(session: Session, name: str, role: Role, password: str = PASSWORD) -> User:
    return user_service.create_user(
        session, data=UserCreate(username=name, role=role, password=password)
    )


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    app = create_app(settings, start_worker=False)
    with TestClient(app) as c:
        yield c


@pytest.fixture
def users(client: TestClient) -> dict[Role, User]:
    """One user per role, named after the role."""
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with session_scope(runtime.engine) as s:
        return {role: make_user(s, role.value, role) for role in Role}


def bearer(client: TestClient, username: str, password: str = PASSWORD) -> dict[str, str]:
    response = client.post("/api/auth/login", json={"username": username, "password": password})
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['token']}"}
