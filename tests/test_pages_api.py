"""The API behind the dashboard's pages: sequence status and map preview, job logs and filters,
user administration, dataset details and deletion, pretty page URLs, HTML 404, offline docs."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.db.engine import session_scope
from app.jobs.worker import Worker
from app.models import (
    Cluster,
    ClusterSet,
    ClusterStatus,
    Dataset,
    LabelSet,
    Role,
    Sequence,
    SequenceStatus,
    User,
    utcnow,
)
from app.runtime import Runtime
from app.services import job_logs, sequence_overview
from app.services import jobs as job_service
from app.services.storage import sequence_store
from pipeline.export.sparsify_record import SPARSIFY_RECORD_PATH
from tests.conftest import PASSWORD, bearer, make_user
from tests.support.review import toy_run


def _runtime(client: TestClient) -> Runtime:
    return client.app.state.runtime  # type: ignore[attr-defined,no-any-return]


def _ready_toy(session: Session, data_dir: Path, name: str = "toy") -> Sequence:
    run = toy_run(session, data_dir, name)
    sequence = session.get(Sequence, run.sequence_id)
    assert sequence is not None
    sequence.status = SequenceStatus.ready
    sequence.frame_count = 4
    session.add(sequence)
    session.commit()
    return sequence


def _stages(status: dict[str, object]) -> dict[str, bool]:
    return {s["stage"]: s["done"] for s in status["stages"]}  # type: ignore[attr-defined,index]


def test_status_walks_the_pipeline_one_stage_at_a_time(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    sequence = _ready_toy(session, data_dir)
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert _stages(status) == {
        "ingested": True, "fused": True, "clustered": True, "reviewed": False,
        "labelled": False, "sparsified": False, "exported": False,
    }  # fmt: skip
    assert status["next"]["kind"] == "review"  # type: ignore[index]
    reviewed = next(s for s in status["stages"] if s["stage"] == "reviewed")  # type: ignore[attr-defined]
    assert reviewed["detail"] == "reviewed 0 of 3"

    run_id = status["cluster_set_id"]
    reviewed_at = utcnow()
    for cluster in session.exec(select(Cluster).where(Cluster.cluster_set_id == run_id)):
        cluster.status = ClusterStatus.accepted
        cluster.reviewed_at = reviewed_at
        session.add(cluster)
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert _stages(status)["reviewed"] is True
    assert status["next"]["kind"] == "labels.generate"  # type: ignore[index]

    label_set = LabelSet(
        sequence_id=sequence.id or 0, cluster_set_id=int(run_id),  # type: ignore[arg-type]
        box_count=5, labeled_frame_count=4, created_at=reviewed_at + timedelta(seconds=1),
    )  # fmt: skip
    session.add(label_set)
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert _stages(status)["labelled"] is True
    assert status["next"]["kind"] == "frames.sparsify"  # type: ignore[index]

    record = sequence_store(data_dir, sequence).root / SPARSIFY_RECORD_PATH
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text("{}")
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert status["next"]["kind"] == "dataset.export"  # type: ignore[index]

    later = label_set.created_at + timedelta(seconds=1)
    session.add(
        Dataset(name="kitti-toy", path="exports/kitti-toy", sequence_ids=[sequence.id],
                created_at=later)
    )  # fmt: skip
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert all(_stages(status).values())
    assert status["next"]["kind"] is None  # type: ignore[index]


def test_unclustered_and_empty_runs_say_what_to_do(runtime: Runtime, session: Session) -> None:
    data_dir = runtime.settings.data_dir
    sequence = _ready_toy(session, data_dir)
    for row in session.exec(select(ClusterSet)).all():
        session.delete(row)
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert _stages(status)["clustered"] is False
    assert status["next"]["kind"] == "map.cluster"  # type: ignore[index]
    assert "Not clustered yet" in status["next"]["explanation"]  # type: ignore[index]

    session.add(ClusterSet(sequence_id=sequence.id or 0, cluster_count=0))
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert status["next"]["kind"] == "map.cluster"  # type: ignore[index]
    assert "0 clusters" in status["next"]["explanation"]  # type: ignore[index]
    assert _stages(status)["reviewed"] is False

    sequence.map_point_count = 0
    session.add(sequence)
    session.commit()
    status = sequence_overview.sequence_status(session, sequence=sequence, data_dir=data_dir)
    assert status["next"]["kind"] == "map.fuse"  # type: ignore[index]


def test_map_preview_thins_the_map_and_lists_the_clusters(
    runtime: Runtime, session: Session
) -> None:
    sequence = _ready_toy(session, runtime.settings.data_dir)
    preview = sequence_overview.map_preview(
        session, sequence_id=sequence.id or 0, data_dir=runtime.settings.data_dir, max_points=10
    )
    assert preview["point_count"] == 50
    assert len(preview["points"]) == 10  # every 5th of 50
    assert preview["points"][1] == [2.0, 0.0]  # point 5 of the ground grid: x = 2, y = 0
    assert [c["status"] for c in preview["clusters"]] == ["proposed"] * 3
    assert preview["bounds"] == [0.0, 0.0, 9.0, 8.0]  # the whole map: (9, 2) and (x, 8)


def test_status_routes(client: TestClient, users: dict[Role, User]) -> None:
    runtime = _runtime(client)
    with session_scope(runtime.engine) as s:
        sequence_id = _ready_toy(s, runtime.settings.data_dir).id
    headers = bearer(client, "viewer")
    listed = client.get("/api/sequences/status", headers=headers)
    assert listed.status_code == 200, listed.text
    assert [d["sequence_id"] for d in listed.json()["data"]] == [sequence_id]
    one = client.get(f"/api/sequences/{sequence_id}/status", headers=headers).json()
    assert one["next"]["kind"] == "review"
    preview = client.get(f"/api/sequences/{sequence_id}/map-preview?max_points=25", headers=headers)
    assert len(preview.json()["points"]) == 25
    assert client.get("/api/sequences/999/status", headers=headers).status_code == 404


def test_job_log_records_start_messages_and_end(
    client: TestClient, users: dict[Role, User]
) -> None:
    runtime = _runtime(client)
    with session_scope(runtime.engine) as s:
        sequence_id = _ready_toy(s, runtime.settings.data_dir).id
    lead = bearer(client, "lead")
    job = client.post(
        "/api/jobs", headers=lead,
        json={"kind": "storage.verify", "params": {"sequence_id": sequence_id}},
    ).json()  # fmt: skip
    assert client.get(f"/api/jobs/{job['id']}/log", headers=lead).json()["lines"] == []
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    log = client.get(f"/api/jobs/{job['id']}/log", headers=bearer(client, "viewer")).json()
    text = [line.split(" ", 2)[2] for line in log["lines"]]
    assert text[0].startswith("started storage.verify (attempt 1 of 3)")
    assert "  0 % listing the stored arrays" in text
    assert text[-1].startswith("succeeded: ")
    assert log["truncated"] is False
    short = client.get(f"/api/jobs/{job['id']}/log?lines=1", headers=lead).json()
    assert short == {"job_id": job["id"], "lines": log["lines"][-1:], "truncated": True}
    assert client.get("/api/jobs/999/log", headers=lead).status_code == 404


def test_job_log_tail_keeps_the_last_lines(tmp_path: Path) -> None:
    for i in range(5):
        job_logs.append(tmp_path, 7, f"line {i}\nsecond part")
    lines, truncated = job_logs.tail(tmp_path, 7, lines=2)
    assert [line.split(" ", 2)[2] for line in lines] == [
        "line 3 | second part",
        "line 4 | second part",
    ]
    assert truncated is True
    with pytest.raises(ValueError, match="lines must be at least 1"):
        job_logs.tail(tmp_path, 7, lines=0)


def test_jobs_filter_by_kind_and_user(client: TestClient, users: dict[Role, User]) -> None:
    runtime = _runtime(client)
    with session_scope(runtime.engine) as s:
        sequence_id = _ready_toy(s, runtime.settings.data_dir).id
        for actor in ("lead", "admin"):
            job_service.enqueue(
                s, kind="storage.verify", params={"sequence_id": sequence_id},
                actor_id=users[Role(actor)].id,
            )  # fmt: skip
        job_service.enqueue(
            s, kind="map.cluster", params={"sequence_id": sequence_id},
            actor_id=users[Role.lead].id,
        )  # fmt: skip
    headers = bearer(client, "viewer")
    kinds = client.get("/api/jobs?kind=storage.verify", headers=headers).json()["data"]
    assert [j["kind"] for j in kinds] == ["storage.verify"] * 2
    mine = client.get(
        f"/api/jobs?created_by_id={users[Role.lead].id}&kind=map.cluster", headers=headers
    ).json()["data"]
    assert [(j["kind"], j["created_by_id"]) for j in mine] == [("map.cluster", users[Role.lead].id)]


def test_user_names_for_everyone_and_password_reset_for_admins(
    client: TestClient, users: dict[Role, User]
) -> None:
    names = client.get("/api/users/names", headers=bearer(client, "viewer")).json()["data"]
    assert {n["username"] for n in names} == {"admin", "lead", "annotator", "viewer"}
    target = users[Role.annotator].id
    lead = bearer(client, "lead")
    assert client.post(f"/api/users/{target}/reset-password", headers=lead).status_code == 403
    reset = client.post(f"/api/users/{target}/reset-password", headers=bearer(client, "admin"))
    assert reset.status_code == 200, reset.text
    password = reset.json()["password"]
    old = client.post("/api/auth/login", json={"username": "annotator", "password": PASSWORD})
    assert old.status_code == 401
    assert bearer(client, "annotator", password)


def test_dataset_details_and_delete(client: TestClient, users: dict[Role, User]) -> None:
    runtime = _runtime(client)
    folder = runtime.settings.exports_dir / "kitti-a"
    (folder / "training").mkdir(parents=True)
    (folder / "training" / "a.bin").write_bytes(b"x" * 100)
    (folder / "manifest.json").write_text("{}")
    with session_scope(runtime.engine) as s:
        row = Dataset(name="kitti-a", path="exports/kitti-a", manifest={"frames": 1})
        s.add(row)
        s.commit()
        dataset_id = row.id
    details = client.get(f"/api/datasets/{dataset_id}/details", headers=bearer(client, "viewer"))
    assert details.json() == {
        "id": dataset_id, "present": True, "problem": None, "size_bytes": 102,
        "file_count": 2, "manifest": {"frames": 1},
    }  # fmt: skip
    refused = client.delete(f"/api/datasets/{dataset_id}", headers=bearer(client, "annotator"))
    assert refused.status_code == 403
    assert folder.is_dir()
    deleted = client.delete(f"/api/datasets/{dataset_id}", headers=bearer(client, "lead"))
    assert deleted.status_code == 204, deleted.text
    assert not folder.exists()
    lead = bearer(client, "lead")
    assert client.get(f"/api/datasets/{dataset_id}", headers=lead).status_code == 404


PAGE_URLS = [
    "/sequences", "/sequences/1", "/jobs", "/jobs/3", "/datasets", "/users", "/models",
    "/evaluations", "/evaluations/2",
]  # fmt: skip


def test_pages_need_a_login_and_then_answer_html(client: TestClient) -> None:
    with session_scope(_runtime(client).engine) as s:
        make_user(s, "viewer", Role.viewer)
    for url in PAGE_URLS:
        anonymous = client.get(url, follow_redirects=False)
        assert anonymous.status_code == 303, url
        assert anonymous.headers["location"] == f"/login?next={url}"
    headers = bearer(client, "viewer")  # (the login also sets the client's session cookie)
    for url in PAGE_URLS:
        page = client.get(url, headers=headers)
        assert page.status_code == 200, url
        assert page.headers["content-type"].startswith("text/html")
        assert 'id="app-nav"' in page.text


def test_guessed_names_redirect_and_unknown_pages_are_html_404(client: TestClient) -> None:
    with session_scope(_runtime(client).engine) as s:
        make_user(s, "viewer", Role.viewer)
    anonymous = client.get("/exports", follow_redirects=False)
    assert anonymous.headers["location"] == "/login?next=/exports"
    bearer(client, "viewer")  # the client keeps the session cookie
    exports = client.get("/exports", follow_redirects=False)
    assert (exports.status_code, exports.headers["location"]) == (308, "/datasets")
    for url in ("/nothing-here", "/sequences/abc", "/jobs/1/2"):
        page = client.get(url)
        assert page.status_code == 404, url
        assert page.headers["content-type"].startswith("text/html")
        assert 'id="app-nav"' in page.text
    api = client.get("/api/nothing-here")
    assert api.status_code == 404
    assert api.json() == {"detail": "Not Found"}


def test_api_docs_load_vendored_assets_only(client: TestClient) -> None:
    for url, asset in (
        ("/docs", "/static/vendor/swagger-ui/swagger-ui-bundle.js"),
        ("/redoc", "/static/vendor/redoc/redoc.standalone.js"),
    ):
        page = client.get(url)
        assert page.status_code == 200
        assert asset in page.text
        assert "cdn.jsdelivr.net" not in page.text and "fonts.googleapis" not in page.text
        assert "cdn.jsdelivr.net" not in page.headers["content-security-policy"]
        assert client.get(asset).status_code == 200
