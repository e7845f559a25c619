"""Degenerate data: a tiny valid sequence fuses; an absurd drawn box is refused (issue 15, item 10)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Role, User
from app.runtime import Runtime
from app.services import ingest as ingest_service
from app.services import mapping as mapping_service
from pipeline.sim import CameraIntrinsics, SimConfig, generate_sequence
from tests.conftest import bearer
from tests.support.review import toy_run


def test_five_frames_of_64_by_48_fuse(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    config = SimConfig(camera=CameraIntrinsics().resized(64, 48), n_frames=5)
    generate_sequence(tmp_path / "tiny", config, workers=1)
    sequence = ingest_service.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=tmp_path / "tiny",
        name="tiny",
        actor_id=None,
    )
    fused = mapping_service.fuse_sequence(
        session,
        data_dir=runtime.settings.data_dir,
        sequence_id=sequence.id or 0,
        params=mapping_service.FuseParams(),
        actor_id=None,
    )
    assert fused.map_point_count > 100
    assert fused.map_params["source"] == "fused"


@pytest.mark.parametrize(
    "box",
    [
        {"cx": 8.0, "cy": 2.0, "cz": 1.0, "dx": 1e308, "dy": 1e308, "dz": 1e308},
        {"cx": 8.0, "cy": 2.0, "cz": 1.0, "dx": 101.0, "dy": 1.0, "dz": 1.0},
        {"cx": 1e300, "cy": 2.0, "cz": 1.0, "dx": 1.0, "dy": 1.0, "dz": 1.0},
    ],
)
def test_absurd_drawn_box_is_a_422(
    client: TestClient, users: dict[Role, User], box: dict[str, float]
) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with session_scope(runtime.engine) as s:
        toy = toy_run(s, runtime.settings.data_dir)
    headers = bearer(client, "annotator")
    url = f"/api/cluster-sets/{toy.run_id}/draw"
    response = client.post(url, json={"box": box}, headers=headers)
    assert response.status_code == 422, response.text
    assert "drawn box" in response.json()["detail"]
    fine = {"cx": 8.0, "cy": 2.0, "cz": 1.0, "dx": 1.0, "dy": 1.0, "dz": 2.2}
    assert client.post(url, json={"box": fine}, headers=headers).status_code == 201
