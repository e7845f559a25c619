"""The HTTP API on a fresh database per test: auth, roles, errors, sequences, jobs."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.models import Role, User
from app.runtime import Runtime
from tests.conftest import PASSWORD, bearer
from tests.support.jobkinds import register_test_kinds


def test_health_is_public(client: TestClient) -> None:
    body = client.get("/api/health").json()
    assert body["status"] == "ok" and body["database"] == "ok"


def test_login_sets_cookie_and_returns_token(client: TestClient, users: dict[Role, User]) -> None:
    response = client.post("/api/auth/login", json={"username": "lead", "password": PASSWORD})
    assert response.status_code == 200
    token = response.json()["token"]
    assert response.json()["user"]["role"] == "lead"
    cookie = response.headers["set-cookie"]
    assert "arborist_session=" in cookie and "HttpOnly" in cookie
    assert "samesite=strict" in cookie.lower()
    # The cookie alone authenticates (the client keeps it)...
    assert client.get("/api/auth/me").json()["username"] == "lead"
    # ...and so does the bearer token on a client without cookies.
    client.cookies.clear()
    assert client.get("/api/auth/me").status_code == 401
    me = client.get("/api/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.json()["username"] == "lead"


def test_bad_logins_are_indistinguishable(client: TestClient, users: dict[Role, User]) -> None:
    wrong = client.post("/api/auth/login", json={"username": "lead", "password": "nope-nope"})
    unknown = client.post("/api/auth/login", json={"username": "ghost", "password": "nope-nope"})
    assert wrong.status_code == unknown.status_code == 401
    assert wrong.json() == unknown.json() == {"detail": "invalid username or password"}
    missing = client.post("/api/auth/login", json={"username": "lead"})
    assert missing.status_code == 422
    assert "password: Field required" in missing.json()["detail"]


def test_logout_revokes_token(client: TestClient, users: dict[Role, User]) -> None:
    headers = bearer(client, "viewer")
    client.cookies.clear()
    assert client.post("/api/auth/logout", headers=headers).json() == {"logged_out": True}
    response = client.get("/api/auth/me", headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert (
        client.get("/api/auth/me", headers={"Authorization": "Bearer garbage"}).status_code == 401
    )


def test_deactivated_user_loses_access(client: TestClient, users: dict[Role, User]) -> None:
    admin = bearer(client, "admin")
    viewer = bearer(client, "viewer")
    client.cookies.clear()
    response = client.patch(
        f"/api/users/{users[Role.viewer].id}", json={"is_active": False}, headers=admin
    )
    assert response.status_code == 200
    assert client.get("/api/auth/me", headers=viewer).status_code == 401


def test_roles_are_enforced(client: TestClient, users: dict[Role, User]) -> None:
    tokens = {role: bearer(client, role.value) for role in Role}
    client.cookies.clear()
    # Users: admin only.
    assert client.get("/api/users", headers=tokens[Role.admin]).json()["count"] == 4
    for role in (Role.lead, Role.annotator, Role.viewer):
        response = client.get("/api/users", headers=tokens[role])
        assert response.status_code == 403
        assert "needs the admin role" in response.json()["detail"]
    # Sequences: leads create, viewers read, annotators cannot delete.
    created = client.post(
        "/api/sequences", json={"name": "plot-a", "source": "sim"}, headers=tokens[Role.lead]
    )
    assert created.status_code == 201
    seq_id = created.json()["id"]
    for role in (Role.annotator, Role.viewer):
        assert (
            client.post(
                "/api/sequences", json={"name": f"x-{role}"}, headers=tokens[role]
            ).status_code
            == 403
        )
        assert client.delete(f"/api/sequences/{seq_id}", headers=tokens[role]).status_code == 403
    listing = client.get("/api/sequences", headers=tokens[Role.viewer]).json()
    assert [s["name"] for s in listing["data"]] == ["plot-a"]


def test_sequence_crud_and_errors(client: TestClient, users: dict[Role, User]) -> None:
    lead = bearer(client, "lead")
    client.cookies.clear()
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    created = client.post("/api/sequences", json={"name": "plot-a"}, headers=lead).json()
    storage = runtime.settings.data_dir / "sequences" / str(created["id"])
    assert storage.is_dir()
    duplicate = client.post("/api/sequences", json={"name": "plot-a"}, headers=lead)
    assert duplicate.status_code == 409
    assert duplicate.json()["detail"] == "a sequence named 'plot-a' already exists"
    bad_name = client.post("/api/sequences", json={"name": "../etc"}, headers=lead)
    assert bad_name.status_code == 422
    assert bad_name.json()["detail"].startswith("name: String should match pattern")
    patched = client.patch(
        f"/api/sequences/{created['id']}", json={"description": "north plot"}, headers=lead
    )
    assert patched.json()["description"] == "north plot"
    assert client.get("/api/sequences/999", headers=lead).json() == {
        "detail": "sequence 999 not found"
    }
    assert client.get(f"/api/sequences/{created['id']}/frames", headers=lead).json() == {
        "data": [],
        "count": 0,
    }
    assert client.delete(f"/api/sequences/{created['id']}", headers=lead).status_code == 204
    assert not storage.exists()
    assert client.get(f"/api/sequences/{created['id']}", headers=lead).status_code == 404
    audit = client.get("/api/audit?object_type=sequence", headers=lead).json()["data"]
    assert [e["action"] for e in audit] == ["sequence.delete", "sequence.update", "sequence.create"]


def test_jobs_launch_list_cancel(client: TestClient, users: dict[Role, User]) -> None:
    register_test_kinds()
    lead = bearer(client, "lead")
    annotator = bearer(client, "annotator")
    client.cookies.clear()
    kinds = client.get("/api/jobs/kinds", headers=annotator).json()["data"]
    assert {"storage.verify", "test.sleep"} <= {k["name"] for k in kinds}
    denied = client.post("/api/jobs", json={"kind": "test.sleep"}, headers=annotator)
    assert denied.status_code == 403
    unknown = client.post("/api/jobs", json={"kind": "nope"}, headers=lead)
    assert unknown.status_code == 422 and "unknown job kind 'nope'" in unknown.json()["detail"]
    bad = client.post(
        "/api/jobs", json={"kind": "test.sleep", "params": {"seconds": "soon"}}, headers=lead
    )
    assert bad.status_code == 422 and "seconds" in bad.json()["detail"]
    job = client.post(
        "/api/jobs", json={"kind": "test.sleep", "params": {"seconds": 1}}, headers=lead
    ).json()
    assert job["status"] == "queued" and job["params"]["seconds"] == 1.0
    listed = client.get("/api/jobs?status=queued", headers=annotator).json()
    assert [j["id"] for j in listed["data"]] == [job["id"]]
    assert client.post(f"/api/jobs/{job['id']}/cancel", headers=annotator).status_code == 403
    cancelled = client.post(f"/api/jobs/{job['id']}/cancel", headers=lead).json()
    assert cancelled["status"] == "cancelled"
    again = client.post(f"/api/jobs/{job['id']}/cancel", headers=lead)
    assert again.status_code == 409
    assert again.json()["current"]["status"] == "cancelled"


def test_storage_verify_job_reports_corruption(client: TestClient, users: dict[Role, User]) -> None:
    import numpy as np

    from app.jobs.worker import Worker
    from pipeline.io import ArrayStore

    lead = bearer(client, "lead")
    client.cookies.clear()
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    seq = client.post("/api/sequences", json={"name": "plot-v"}, headers=lead).json()
    store = ArrayStore(runtime.settings.data_dir / "sequences" / str(seq["id"]))
    for i in range(3):
        store.write(f"frames/{i:06d}.points", np.full((10, 3), i, dtype=np.float32))
    path = store.path("frames/000001.points")
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    job = client.post(
        "/api/jobs",
        json={"kind": "storage.verify", "params": {"sequence_id": seq["id"]}},
        headers=lead,
    ).json()
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    done = client.get(f"/api/jobs/{job['id']}", headers=lead).json()
    assert done["status"] == "succeeded", done
    assert done["result"]["arrays"] == 3 and done["result"]["ok"] == 2
    [problem] = done["result"]["problems"]
    assert problem["key"] == "frames/000001.points"
    assert "checksum" in problem["problem"]


def test_unknown_api_path_is_json_404(client: TestClient, users: dict[Role, User]) -> None:
    lead = bearer(client, "lead")
    response = client.get("/api/nothing-here", headers=lead)
    assert response.status_code == 404
    assert response.json() == {"detail": "Not Found"}


def test_dashboard_pages_are_served(client: TestClient) -> None:
    assert "text/html" in client.get("/").headers["content-type"]
    assert "text/html" in client.get("/login").headers["content-type"]
    assert client.get("/docs").status_code == 200
    assert client.get("/openapi.json").json()["info"]["title"] == "Arborist"
