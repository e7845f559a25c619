"""Ingest through the API (import folders, 4xx on bad input, a job) and the CLI."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from app.jobs.worker import Worker
from app.models import Role, User
from app.runtime import Runtime
from tests.conftest import bearer
from tests.support.folders import make_folder
from tests.test_cli import run_cli


def test_api_ingest_job(client: TestClient, users: dict[Role, User], tmp_path: Path) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    lead = bearer(client, "lead")
    annotator = bearer(client, "annotator")
    client.cookies.clear()
    incoming = runtime.settings.data_dir / "incoming"
    src = make_folder(incoming / "walk1", frames=3)
    outside = make_folder(tmp_path / "outside", frames=2)

    body = {"path": str(src), "name": "walk1"}
    assert client.post("/api/sequences/ingest", json=body, headers=annotator).status_code == 403
    denied = client.post(
        "/api/sequences/ingest", json={"path": str(outside), "name": "x"}, headers=lead
    )
    assert denied.status_code == 403
    assert "outside the import folders" in denied.json()["detail"]
    (incoming / "broken").mkdir()
    broken = client.post(
        "/api/sequences/ingest", json={"path": str(incoming / "broken"), "name": "b"}, headers=lead
    )
    assert broken.status_code == 422
    assert "unknown recording format" in broken.json()["detail"]

    truncated = make_folder(incoming / "truncated", frames=3)
    frame = truncated / "pointcloud" / "000002.npz"
    frame.write_bytes(frame.read_bytes()[:-100])
    refused = client.post(
        "/api/sequences/ingest", json={"path": str(truncated), "name": "t"}, headers=lead
    )
    assert refused.status_code == 422
    assert "000002.npz: unreadable frame file" in refused.json()["detail"]

    job = client.post("/api/sequences/ingest", json=body, headers=lead)
    assert job.status_code == 202, job.text
    assert job.json()["kind"] == "sequence.ingest"
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    done = client.get(f"/api/jobs/{job.json()['id']}", headers=lead).json()
    assert done["status"] == "succeeded", done
    assert done["result"]["frames"] == 3
    sequences = client.get("/api/sequences", headers=annotator).json()["data"]
    assert [(s["name"], s["frame_count"], s["status"]) for s in sequences] == [
        ("walk1", 3, "ready")
    ]
    frames = client.get(f"/api/sequences/{sequences[0]['id']}/frames", headers=lead).json()
    assert frames["count"] == 3
    again = client.post("/api/sequences/ingest", json=body, headers=lead)
    assert again.status_code == 409


def test_cli_ingest(tmp_path: Path) -> None:
    data = tmp_path / "data"
    src = make_folder(tmp_path / "rec", frames=3)
    ok = run_cli(data, "ingest", str(src), "--name", "walk")
    assert ok.returncode == 0, ok.stderr
    assert "ingested sequence walk (id 1): 3 frames, format folder" in ok.stdout
    (src / "pointcloud" / "000001.npz").write_bytes(b"junk")
    bad = run_cli(data, "ingest", str(src), "--name", "walk2")
    assert bad.returncode == 1
    assert "000001.npz: unreadable frame file" in bad.stderr
    assert not (data / "sequences" / "2").exists()
