"""The review-edit routes on the tiny hand-made run: roles, versions, undo/redo, progress."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.db.engine import session_scope
from app.models import Role, User
from app.runtime import Runtime
from tests.conftest import bearer
from tests.support.review import FREE_TREE, ToyRun, toy_run

TREE_BOX = {"cx": 8.0, "cy": 2.0, "cz": 1.0, "dx": 1.0, "dy": 1.0, "dz": 2.2, "yaw": 0.0}


def _toy(client: TestClient) -> ToyRun:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with session_scope(runtime.engine) as session:
        return toy_run(session, runtime.settings.data_dir)


def test_draw_merge_split_fit_with_roles_and_versions(
    client: TestClient, users: dict[Role, User]
) -> None:
    toy = _toy(client)
    annotator, viewer = bearer(client, "annotator"), bearer(client, "viewer")
    client.cookies.clear()
    draw = f"/api/cluster-sets/{toy.run_id}/draw"
    assert client.post(draw, json={"box": TREE_BOX}, headers=viewer).status_code == 403
    for bad in ({}, {"box": TREE_BOX, "point_indices": [44]}, {"point_indices": []}):
        assert client.post(draw, json=bad, headers=annotator).status_code == 422
    negative = client.post(draw, json={"box": {**TREE_BOX, "dx": -1}}, headers=annotator)
    assert negative.status_code == 422 and "sizes must be >= 0" in negative.json()["detail"]
    drawn = client.post(draw, json={"box": TREE_BOX, "labels_version": 0}, headers=annotator)
    assert drawn.status_code == 201, drawn.text
    body = drawn.json()
    assert (body["status"], body["source"], body["point_count"], body["label"]) == (
        "accepted", "manual", len(FREE_TREE), 3,
    )  # fmt: skip
    stale_draw = client.post(draw, json={"point_indices": [49], "labels_version": 0},
                             headers=annotator)  # fmt: skip
    assert stale_draw.status_code == 409
    assert stale_draw.json()["current"] == {"id": toy.run_id, "labels_version": 1}
    empty = client.post(draw, json={"point_indices": [0, 1]}, headers=annotator)  # ground only
    assert empty.status_code == 422 and "no free points" in empty.json()["detail"]

    fit = f"/api/clusters/{body['id']}/fit-box"
    assert client.post(fit, json={"version": 1}, headers=viewer).status_code == 403
    fitted = client.post(fit, json={"version": 1}, headers=annotator)
    assert fitted.status_code == 200 and fitted.json()["box"]["dz"] == 1.5
    stale = client.post(fit, json={"version": 1}, headers=annotator)
    assert stale.status_code == 409 and stale.json()["current"]["version"] == 2

    merge = f"/api/clusters/{toy.b}/merge"
    merged = client.post(merge, json={"version": 1, "other_id": toy.a, "other_version": 1},
                         headers=annotator)  # fmt: skip
    assert merged.status_code == 200 and merged.json()["point_count"] == 13
    again = client.post(merge, json={"version": 2, "other_id": toy.a, "other_version": 1},
                        headers=annotator)  # fmt: skip
    assert again.status_code == 409 and again.json()["current"]["id"] == toy.a

    split = f"/api/clusters/{toy.d}/split"
    assert client.post(split, json={"version": 1, "parts": 9}, headers=annotator).status_code == 422
    parts = client.post(split, json={"version": 1, "parts": 2}, headers=annotator)
    assert parts.status_code == 200
    assert [p["point_count"] for p in parts.json()["data"]] == [4, 3]

    runs = client.get(f"/api/sequences/{toy.sequence_id}/cluster-sets", headers=viewer).json()
    assert runs["data"][0]["labels_version"] == 3
    history = client.get(f"/api/clusters/{toy.a}/history", headers=viewer).json()
    assert [e["action"] for e in history["data"]] == ["cluster.merge"]


def test_undo_redo_progress_and_complete(client: TestClient, users: dict[Role, User]) -> None:
    toy = _toy(client)
    annotator, viewer, lead = (bearer(client, n) for n in ("annotator", "viewer", "lead"))
    client.cookies.clear()
    base = f"/api/sequences/{toy.sequence_id}/review"
    assert client.post(f"{base}/undo", headers=annotator).status_code == 409  # nothing yet
    accepted = client.post(f"/api/clusters/{toy.a}/actions",
                           json={"action": "accept", "version": 1}, headers=annotator)  # fmt: skip
    assert accepted.status_code == 200
    progress = client.get(f"{base}/progress", headers=viewer).json()
    assert (progress["accepted"], progress["remaining"], progress["reviewed"]) == (1, 2, 1)
    assert client.post(f"{base}/undo", headers=viewer).status_code == 403
    assert client.post(f"{base}/undo", headers=lead).status_code == 409  # not the lead's edit
    undone = client.post(f"{base}/undo", headers=annotator)
    assert undone.status_code == 200, undone.text
    step = undone.json()
    assert (step["event"]["action"], step["target"]["action"]) == ("review.undo", "cluster.accept")
    assert step["event"]["undo_of_id"] == step["target"]["id"]
    assert step["target"]["undone_at"] is not None
    assert [(c["status"], c["version"]) for c in step["clusters"]] == [("proposed", 3)]
    redone = client.post(f"{base}/redo", headers=annotator)
    assert redone.status_code == 200 and redone.json()["clusters"][0]["status"] == "accepted"
    assert client.post(f"{base}/redo", headers=annotator).status_code == 409

    complete = f"{base}/complete"
    assert client.post(complete, json={"complete": True}, headers=viewer).status_code == 403
    refused = client.post(complete, json={"complete": True}, headers=annotator)
    assert refused.status_code == 409 and refused.json()["current"]["remaining"] == 2
    forced = client.post(complete, json={"complete": True, "force": True}, headers=annotator)
    assert forced.status_code == 200 and forced.json()["review_complete"] is True
    assert client.get(f"{base}/progress", headers=viewer).json()["review_complete"] is True
    missing = client.get("/api/sequences/999/review/progress", headers=viewer)
    assert missing.status_code == 404
