"""API hardening: no 500 for out-of-range input, documented error bodies, 405 with Allow, login
throttling, security headers, no deleting what a job uses (issue 15, items 6 and 9)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db.engine import session_scope
from app.main import create_app
from app.models import Role, User
from app.runtime import Runtime
from app.settings import Settings
from tests.conftest import PASSWORD, bearer, make_user

HUGE = 2**63


def _sequence(client: TestClient, headers: dict[str, str], name: str = "s") -> int:
    response = client.post("/api/sequences", json={"name": name}, headers=headers)
    assert response.status_code == 201, response.text
    return int(response.json()["id"])


def test_every_integer_path_parameter_is_bounded(
    client: TestClient, users: dict[Role, User]
) -> None:
    headers = bearer(client, "admin")
    spec = client.get("/openapi.json").json()
    checked = 0
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            names = [
                p["name"]
                for p in operation.get("parameters", [])
                if p["in"] == "path" and p["schema"].get("type") == "integer"
            ]
            if not names:
                continue
            url = path
            for name in names:
                url = url.replace("{" + name + "}", str(HUGE))
            url = re.sub(r"\{[^}]+\}", "x", url)
            response = client.request(method.upper(), url, json={}, headers=headers)
            assert response.status_code == 422, f"{method.upper()} {path}: {response.status_code}"
            checked += 1
    assert checked >= 20


def test_out_of_range_ids_in_bodies_and_queries_are_a_422(
    client: TestClient, users: dict[Role, User]
) -> None:
    lead = bearer(client, "lead")
    annotator = bearer(client, "annotator")
    cases = [
        ("POST", "/api/jobs", {"kind": "storage.verify", "sequence_id": HUGE}, lead),
        ("POST", "/api/jobs", {"kind": "map.fuse", "params": {"sequence_id": HUGE}}, lead),
        ("POST", "/api/clusters/1/merge", {"version": 1, "other_id": HUGE, "other_version": 1},
         annotator),
        ("POST", "/api/clusters/1/actions", {"action": "accept", "version": HUGE}, annotator),
        ("GET", f"/api/jobs?sequence_id={HUGE}", None, lead),
        ("GET", f"/api/sequences?offset={HUGE}", None, lead),
        ("GET", f"/api/audit?object_id={HUGE}", None, bearer(client, "admin")),
    ]  # fmt: skip
    for method, url, body, headers in cases:
        response = client.request(method, url, json=body, headers=headers)
        assert response.status_code == 422, (method, url, response.status_code, response.text)
        assert isinstance(response.json()["detail"], str)


def test_patch_description_null_is_a_422_and_changes_nothing(
    client: TestClient, users: dict[Role, User]
) -> None:
    lead = bearer(client, "lead")
    sequence_id = _sequence(client, lead)
    url = f"/api/sequences/{sequence_id}"
    response = client.patch(url, json={"description": None}, headers=lead)
    assert response.status_code == 422
    assert "description" in response.json()["detail"]
    assert client.get(url, headers=lead).json()["description"] == ""
    assert client.patch(url, json={"description": "ok"}, headers=lead).status_code == 200


def test_error_bodies_match_the_openapi_document(
    client: TestClient, users: dict[Role, User]
) -> None:
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    assert schemas["HTTPValidationError"]["properties"]["detail"]["type"] == "string"
    assert schemas["Error"]["properties"]["detail"]["type"] == "string"
    assert "4XX" in spec["paths"]["/api/sequences"]["get"]["responses"]
    bad = client.post("/api/auth/login", json={"username": ""})
    assert bad.status_code == 422
    body = bad.json()
    assert isinstance(body["detail"], str) and isinstance(body["errors"], list)
    for key in ("loc", "msg", "type"):
        assert key in body["errors"][0]


def test_wrong_method_is_a_405_with_allow(client: TestClient, users: dict[Role, User]) -> None:
    response = client.put("/api/health")
    assert response.status_code == 405
    assert response.headers["allow"] == "GET"
    assert response.json() == {"detail": "Method Not Allowed"}
    lead = bearer(client, "lead")
    on_sequences = client.put("/api/sequences", headers=lead)
    assert on_sequences.status_code == 405
    assert set(on_sequences.headers["allow"].replace(" ", "").split(",")) == {"GET", "POST"}


def test_security_headers_on_every_response(client: TestClient, users: dict[Role, User]) -> None:
    for url in ("/", "/login", "/api/health", "/static/favicon.svg", "/api/auth/me", "/nope"):
        response = client.get(url, follow_redirects=False)
        headers = response.headers
        assert headers["x-frame-options"] == "DENY", url
        assert headers["x-content-type-options"] == "nosniff", url
        assert headers["referrer-policy"] == "same-origin", url
        csp = headers["content-security-policy"]
        assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp, url
        assert "unsafe-inline" not in csp, url
    review = client.get("/sequences/1/review", follow_redirects=False)
    assert "script-src 'self' 'unsafe-inline'" in review.headers["content-security-policy"]


@pytest.fixture
def throttled(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(
        data_dir=tmp_path / "data",
        executor="serial",
        login_max_failures_per_user=3,
        login_max_failures_per_address=5,
        login_window_s=600,
    )
    with TestClient(create_app(settings, start_worker=False)) as client:
        runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
        with session_scope(runtime.engine) as s:
            for name in ("alice", "bob", "carol"):
                make_user(s, name, Role.viewer)
        yield client


def _login(client: TestClient, name: str, password: str) -> int:
    response = client.post("/api/auth/login", json={"username": name, "password": password})
    return response.status_code


def test_logins_are_throttled_per_user(throttled: TestClient) -> None:
    assert [_login(throttled, "alice", "wrong-password") for _ in range(3)] == [401] * 3
    refused = throttled.post("/api/auth/login", json={"username": "alice", "password": PASSWORD})
    assert refused.status_code == 429
    assert 1 <= int(refused.headers["retry-after"]) <= 600
    assert "too many failed logins" in refused.json()["detail"]
    assert _login(throttled, "bob", PASSWORD) == 200  # another user is not affected
    throttle = throttled.app.state.login_throttle  # type: ignore[attr-defined]
    start = throttle.clock()
    throttle.clock = lambda: start + 601  # the window has passed
    assert _login(throttled, "alice", PASSWORD) == 200


def test_logins_are_throttled_per_address(throttled: TestClient) -> None:
    names = ["alice", "bob", "carol", "alice", "bob"]
    assert [_login(throttled, n, "wrong-password") for n in names] == [401] * 5
    assert _login(throttled, "carol", PASSWORD) == 429  # carol has one failure, the address five


def test_deleting_a_sequence_a_job_uses_is_a_409(
    client: TestClient, users: dict[Role, User]
) -> None:
    lead = bearer(client, "lead")
    sequence_id = _sequence(client, lead, "busy")
    job = client.post(
        "/api/jobs", json={"kind": "map.fuse", "params": {"sequence_id": sequence_id}}, headers=lead
    )
    assert job.status_code == 201, job.text
    refused = client.delete(f"/api/sequences/{sequence_id}", headers=lead)
    assert refused.status_code == 409
    assert f"job(s) {job.json()['id']}" in refused.json()["detail"]
    assert client.get(f"/api/sequences/{sequence_id}", headers=lead).status_code == 200
    cancelled = client.post(f"/api/jobs/{job.json()['id']}/cancel", headers=lead)
    assert cancelled.status_code == 200
    assert client.delete(f"/api/sequences/{sequence_id}", headers=lead).status_code == 204
