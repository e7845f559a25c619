"""Shared fixtures: a fresh data directory, database and app per test.

The database is SQLite in the test's data directory, unless ``ARBORIST_DATABASE_URL`` names a
PostgreSQL server (``make test-postgres`` starts one): then every test gets a fresh, empty database
on that server, created before the test (``ARBORIST_DATABASE_URL`` points at it while the test runs,
so subprocesses use it too) and dropped after it.
"""

from __future__ import annotations

import itertools
import os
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

SERVER_URL = os.environ.get("ARBORIST_DATABASE_URL") or None
_names = itertools.count()


def pytest_configure(config: pytest.Config) -> None:
    if SERVER_URL and not SERVER_URL.startswith(("postgresql", "postgres:")):
        raise pytest.UsageError(
            f"ARBORIST_DATABASE_URL={SERVER_URL!r}: the tests run on SQLite (unset it) or on a "
            "PostgreSQL server (postgresql://user@host:port/db, a role that may create databases)"
        )


def on_postgres() -> bool:
    """True when this test run uses a PostgreSQL server."""
    return SERVER_URL is not None


def _admin_execute(sql: str) -> None:
    import psycopg  # only needed against PostgreSQL (the `postgres` extra)
    from sqlalchemy.engine import make_url

    url = make_url(SERVER_URL or "")
    with psycopg.connect(
        host=url.host,
        port=url.port,
        user=url.username,
        password=url.password,
        dbname=url.database or "postgres",
        autocommit=True,
    ) as conn:
        conn.execute(sql)  # type: ignore[arg-type]


@pytest.fixture(autouse=True)
def _database_per_test(monkeypatch: pytest.MonkeyPatch) -> Iterator[str | None]:
    """Against PostgreSQL: a fresh database for this test, named in ``ARBORIST_DATABASE_URL``."""
    if SERVER_URL is None:
        monkeypatch.delenv("ARBORIST_DATABASE_URL", raising=False)
        yield None
        return
    name = f"arborist_t{os.getpid()}_{next(_names)}"
    url = create_database(name)
    monkeypatch.setenv("ARBORIST_DATABASE_URL", url)
    try:
        yield url
    finally:
        drop_database(name)


def create_database(name: str) -> str:
    """Create the empty database ``name`` on the test server; returns its URL."""
    from sqlalchemy.engine import make_url

    _admin_execute(f'CREATE DATABASE "{name}"')
    return make_url(SERVER_URL or "").set(database=name).render_as_string(hide_password=False)


def drop_database(name: str) -> None:
    """Drop ``name`` on the test server, ending the connections still open to it."""
    _admin_execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def database_url(data_dir: Path) -> str:
    """The URL a test's settings with ``data_dir`` resolve to (SQLite there, or the test's server)."""
    return Settings(data_dir=data_dir).resolved_database_url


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
