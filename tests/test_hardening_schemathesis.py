"""What schemathesis found (benchmarks/schemathesis_run.py), each answered 4xx now (issue 15, 6)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.models import Role, User
from tests.conftest import bearer


def test_jobs_on_a_missing_sequence_are_404_not_500(
    client: TestClient, users: dict[Role, User]
) -> None:
    headers = bearer(client, "lead")
    evaluation = client.post(
        "/api/evaluations",
        json={"models": ["baseline"], "sequence_id": 1, "track": True},
        headers=headers,
    )
    assert evaluation.status_code == 404, evaluation.text
    assert evaluation.json()["detail"] == "sequence 1 not found"
    assert client.get("/api/jobs", headers=headers).json()["count"] == 0
