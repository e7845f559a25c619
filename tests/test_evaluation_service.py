"""End to end on a tiny simulated sequence: baseline -> tracker -> evaluation (service, API)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Role, User
from app.runtime import Runtime
from app.services import detection as detection_service
from app.services import evaluation as evaluation_service
from app.services import ingest
from app.services.errors import InvalidInput
from pipeline.sim import generate_sequence
from tests.conftest import bearer
from tests.support.pipeline import SMALL_SIM
from tests.test_tracking_service import scripted

FILES = {
    "report.json", "range_bins.csv", "totals.csv", "tracking_metrics.csv",
    "counts_per_range.png", "errors_per_range.png", "tree_map.png",
}  # fmt: skip


def test_baseline_tracker_evaluation_end_to_end(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    data_dir = runtime.settings.data_dir
    source = tmp_path / "sim"
    generate_sequence(source, SMALL_SIM)
    with session_scope(runtime.engine) as session:
        sequence = ingest.ingest_sequence(
            session, sequences_dir=runtime.settings.sequences_dir, data_dir=data_dir,
            path=source, name="sim", actor_id=None,
        )  # fmt: skip
        seq_id = sequence.id or 0
        run = detection_service.detect(
            session, data_dir=data_dir, sequence_id=seq_id, model="baseline",
            baseline=detection_service.BaselineParams(min_cluster_points=300), actor_id=None,
        )  # fmt: skip
        truth_frames = set(evaluation_service.sequence_truth(
            session, data_dir=data_dir, sequence=sequence
        ).frames)  # fmt: skip
        found = detection_service.read_detections(data_dir=data_dir, sequence=sequence, run=run)
        out = tmp_path / "report"
        evaluation = evaluation_service.evaluate(
            session, data_dir=data_dir, sequence_id=seq_id, models=["baseline"], track=True,
            actor_id=None, out_dir=out,
        )  # fmt: skip
        assert evaluation.truth_source == "simulator"
        assert set(evaluation.files) >= FILES
        evaluation_id = evaluation.id
    assert {p.name for p in out.iterdir()} >= FILES
    report = json.loads((out / "report.json").read_text())
    assert report == evaluation.summary
    # Every processed frame with truth is scored, also those where the baseline found nothing.
    assert report["frames"] == len(set(run.frames) & truth_frames)
    assert report["frames"] >= len(set(found) & truth_frames)
    names = [m["name"] for m in report["methods"]]
    assert names == ["baseline", "tracker (baseline)"]
    totals = list(csv.DictReader((out / "totals.csv").read_text().splitlines()))
    assert [t["method"] for t in totals] == ["baseline", "tracker (baseline)"]
    assert int(totals[0]["matched"]) > 0, "the baseline matched no tree of the simulated plot"

    viewer = bearer(client, "viewer")
    listed = client.get(f"/api/evaluations?sequence_id={seq_id}", headers=viewer).json()
    assert [e["id"] for e in listed["data"]] == [evaluation_id]
    png = client.get(f"/api/evaluations/{evaluation_id}/files/tree_map.png", headers=viewer)
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content.startswith(b"\x89PNG")
    missing = client.get(f"/api/evaluations/{evaluation_id}/files/secret.txt", headers=viewer)
    assert missing.status_code == 404
    refused = client.post(
        "/api/evaluations", json={"sequence_id": seq_id, "models": ["baseline"]}, headers=viewer
    )
    assert refused.status_code == 403
    queued = client.post(
        "/api/evaluations", json={"sequence_id": seq_id, "models": ["baseline"]},
        headers=bearer(client, "lead"),
    )  # fmt: skip
    assert queued.status_code == 202 and queued.json()["kind"] == "map.evaluate"


def test_a_sequence_without_ground_truth_is_refused(runtime: Runtime, session: Session) -> None:
    sequence = scripted(session, runtime.settings.data_dir)
    with pytest.raises(InvalidInput, match="has no ground truth"):
        evaluation_service.evaluate(
            session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
            models=["baseline"], actor_id=None,
        )  # fmt: skip
    with pytest.raises(InvalidInput, match="give each detector once"):
        evaluation_service.evaluate(
            session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
            models=["baseline", "baseline"], actor_id=None,
        )  # fmt: skip
    assert evaluation_service.list_evaluations(session) == []
