"""The model registry's routes: leads train, annotators cannot; metrics, download, delete."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from app.db.engine import session_scope
from app.jobs.worker import Worker
from app.models import Role, User
from app.runtime import Runtime
from tests.conftest import bearer
from tests.test_model_runs import SMALL_BEV, _sequence, tiny_export


def _body(export: Path, name: str = "api-m") -> dict[str, object]:
    return {"name": name, "kind": "bev", "exports": [str(export)], "epochs": 1,
            "device": "cpu", "batch_size": 2, "family_config": SMALL_BEV}  # fmt: skip


def test_leads_train_annotators_cannot_then_metrics_download_delete(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    export = tiny_export(runtime.settings.data_dir / "exports")
    annotator = bearer(client, "annotator")
    lead = bearer(client, "lead")
    refused = client.post("/api/models/train", json=_body(export), headers=annotator)
    assert refused.status_code == 403
    assert client.get("/api/models", headers=annotator).json()["count"] == 0
    job_refused = client.post(
        "/api/jobs", json={"kind": "model.train", "params": _body(export)}, headers=annotator
    )
    assert job_refused.status_code == 403

    bad = client.post("/api/models/train", json=_body(tmp_path / "none"), headers=lead)
    assert bad.status_code == 422 and "neither a dataset name" in bad.json()["detail"]
    launched = client.post("/api/models/train", json=_body(export), headers=lead)
    assert launched.status_code == 201, launched.text
    model_id = launched.json()["model"]["id"]
    assert launched.json()["model"]["status"] == "queued"
    again = client.post("/api/models/train", json=_body(export), headers=lead)
    assert again.status_code == 409

    assert Worker(engine=runtime.engine, settings=runtime.settings).run_once() is not None
    model = client.get(f"/api/models/{model_id}", headers=annotator).json()
    assert model["status"] == "ready" and model["epochs_done"] == 1
    assert [h["epoch"] for h in model["metrics"]["history"]] == [1]
    assert model["checkpoint_bytes"] > 0

    assert client.get(f"/api/models/{model_id}/checkpoint", headers=annotator).status_code == 403
    download = client.get(f"/api/models/{model_id}/checkpoint", headers=lead)
    assert download.status_code == 200
    assert len(download.content) == model["checkpoint_bytes"]
    assert "attachment" in download.headers["content-disposition"]

    no_seq = client.post(f"/api/models/{model_id}/detect", json={"sequence_id": 5}, headers=lead)
    assert no_seq.status_code == 404
    with session_scope(runtime.engine) as session:
        seq_id = _sequence(session, runtime.settings.data_dir).id
    bad_frames = client.post(
        f"/api/models/{model_id}/detect", json={"sequence_id": seq_id, "frames": "5:9"},
        headers=lead,
    )  # fmt: skip
    assert bad_frames.status_code == 422 and "select none" in bad_frames.json()["detail"]
    queued = client.post(
        f"/api/models/{model_id}/detect", json={"sequence_id": seq_id, "frames": "0:2"},
        headers=lead,
    )  # fmt: skip
    assert queued.status_code == 202 and queued.json()["kind"] == "model.detect"
    assert Worker(engine=runtime.engine, settings=runtime.settings).run_once() is not None
    runs = client.get(f"/api/sequences/{seq_id}/detection-runs", headers=annotator).json()
    assert [(r["detector"], r["frames"]) for r in runs["data"]] == [("api-m", [0, 1])]
    rows = client.get(f"/api/detection-runs/{runs['data'][0]['id']}/detections", headers=annotator)
    assert sorted(rows.json()["frames"]) == ["0", "1"]
    for found in rows.json()["frames"].values():
        assert all(set(d) >= {"x_m", "y_m", "diameter_m", "score"} for d in found)
    assert client.delete(f"/api/models/{model_id}", headers=annotator).status_code == 403
    assert client.delete(f"/api/models/{model_id}", headers=lead).status_code == 204
    assert client.get(f"/api/models/{model_id}", headers=lead).status_code == 404
    assert not (runtime.settings.data_dir / "models" / "api-m").exists()


def test_job_kinds_are_listed_with_the_lead_role(
    client: TestClient, users: dict[Role, User]
) -> None:
    kinds = client.get("/api/jobs/kinds", headers=bearer(client, "viewer")).json()["data"]
    by_name = {k["name"]: k for k in kinds}
    for name in ("model.train", "model.detect", "map.track", "map.evaluate"):
        assert by_name[name]["required_role"] == "lead"
    assert "exports" in by_name["model.train"]["params_schema"]["properties"]
