"""Review tasks (services, API, CLI) and the one review count, on the hand-made toy run.

Toy clusters (``tests/support/review.py``): A at (1, 1), B at (5, 5), D at (2.5, 7), all proposed.
"""

from __future__ import annotations

from datetime import date

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select
from typer.testing import CliRunner

from app.cli.main import app as cli_app
from app.db.engine import session_scope
from app.models import (
    AuditEvent,
    ClusterStatus,
    ReviewTaskCreate,
    Role,
    TaskRegion,
    TaskStatus,
    User,
)
from app.runtime import Runtime
from app.services import review, review_tasks
from app.services.errors import Conflict, InvalidInput, NotFound, PermissionDenied
from app.services.review import progress as review_progress
from app.services.sequences import get_sequence
from app.settings import get_settings
from tests.conftest import bearer, make_user
from tests.support.review import ToyRun, toy_run

LEAD, ANN = Role.lead, Role.annotator


@pytest.fixture
def toy(runtime: Runtime, session: Session) -> ToyRun:
    return toy_run(session, runtime.settings.data_dir)


@pytest.fixture
def people(session: Session) -> dict[str, User]:
    return {
        "lead": make_user(session, "lead", LEAD),
        "ann": make_user(session, "ann", ANN),
        "bob": make_user(session, "bob", ANN),
        "vic": make_user(session, "vic", Role.viewer),
    }


def _assign(session: Session, toy: ToyRun, lead: User, who: str = "ann", **kw: object) -> int:
    data = ReviewTaskCreate(sequence_id=toy.sequence_id, assignee=who, **kw)  # type: ignore[arg-type]
    task = review_tasks.create_task(session, data=data, actor_id=lead.id, actor_role=LEAD)
    assert task.id is not None
    return task.id


def _act(session: Session, cluster_id: int, action: review.ReviewAction, user: User) -> None:
    c = review.get_cluster(session, cluster_id=cluster_id)
    review.apply_action(session, cluster_id=cluster_id, action=action, version=c.version,
                        actor_id=user.id, actor_role=Role(user.role))  # fmt: skip


def _public(session: Session, task_id: int) -> dict[str, object]:
    task = review_tasks.get_task(session, task_id=task_id, actor_id=None, actor_role=None)
    return review_tasks.task_public(session, task=task, today=date(2026, 12, 18)).model_dump()


def test_count_text_says_what_is_left_and_explains_candidates() -> None:
    text = review_progress.count_text
    assert text(total=14, remaining=6, candidate=0) == "6 of 14 clusters not reviewed"
    assert text(total=14, remaining=0, candidate=0) == "all 14 clusters reviewed"
    assert text(total=1, remaining=0, candidate=0) == "the 1 cluster is reviewed"
    assert text(total=0, remaining=0, candidate=0) == "no clusters to review"
    assert text(total=14, remaining=14, candidate=6) == (
        "14 of 14 clusters not reviewed (plus 6 candidates: small clusters not proposed as trees, "
        "not counted; Promote one to review it)"
    )
    counts = review_progress.count_review(
        [("proposed", 6), ("accepted", 5), ("deleted", 3), ("candidate", 6), ("accepted", 1)]
    )
    assert (counts.total, counts.reviewed, counts.remaining, counts.candidate) == (15, 9, 6, 6)


def test_progress_summary_is_the_one_count(session: Session, toy: ToyRun) -> None:
    progress = review.review_progress(session, sequence_id=toy.sequence_id)
    assert (progress.total, progress.summary) == (3, "3 of 3 clusters not reviewed")


def test_scopes_progress_reviewers_and_completion(
    session: Session, toy: ToyRun, people: dict[str, User]
) -> None:
    lead, ann = people["lead"], people["ann"]
    whole = _assign(session, toy, lead, due_date=date(2026, 12, 17))
    region = _assign(session, toy, lead, who="bob",
                     region=TaskRegion(x_min_m=0, y_min_m=0, x_max_m=3, y_max_m=3))  # fmt: skip
    listed = _assign(session, toy, lead, cluster_ids=[toy.b, toy.b])
    shown = _public(session, whole)
    assert shown["progress"] == {"total": 3, "reviewed": 0, "remaining": 3, "candidate": 0,
                                 "text": "3 of 3 clusters not reviewed"}  # fmt: skip
    assert (shown["assignee"], shown["assigned_by"], shown["overdue"]) == ("ann", "lead", True)
    assert shown["review_url"] == f"/sequences/{toy.sequence_id}/review"
    assert _public(session, region)["progress"]["total"] == 1  # type: ignore[index]
    assert _public(session, listed)["cluster_ids"] == [toy.b]

    _act(session, toy.a, review.ReviewAction.accept, people["bob"])
    _act(session, toy.b, review.ReviewAction.delete, ann)
    shown = _public(session, whole)
    assert shown["progress"]["text"] == "1 of 3 clusters not reviewed"  # type: ignore[index]
    assert shown["reviewers"] == [{"username": "bob", "clusters": 1},
                                  {"username": "ann", "clusters": 1}]  # fmt: skip
    assert _public(session, region)["reviewers"] == [{"username": "bob", "clusters": 1}]

    with pytest.raises(Conflict, match=r"review task .*: 1 of 3 clusters not reviewed"):
        review_tasks.complete_task(session, task_id=whole, actor_id=ann.id, actor_role=ANN)
    with pytest.raises(PermissionDenied, match="assigned to someone else"):
        review_tasks.complete_task(session, task_id=region, actor_id=ann.id, actor_role=ANN)
    done = review_tasks.complete_task(session, task_id=listed, actor_id=ann.id, actor_role=ANN)
    assert done.status == TaskStatus.done and done.completed_at is not None

    # Marking the sequence's review complete closes the tasks with nothing left.
    _act(session, toy.d, review.ReviewAction.accept, ann)
    review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                               actor_id=ann.id, actor_role=ANN)  # fmt: skip
    statuses = {t.id: t.status for t in review_tasks.list_tasks(session, actor_id=None,
                                                                actor_role=None)}  # fmt: skip
    assert statuses == {whole: TaskStatus.done, region: TaskStatus.done, listed: TaskStatus.done}


def test_reopen_sends_the_clusters_back_for_a_second_review(
    session: Session, toy: ToyRun, people: dict[str, User]
) -> None:
    lead, ann = people["lead"], people["ann"]
    region = _assign(session, toy, lead,
                     region=TaskRegion(x_min_m=0, y_min_m=0, x_max_m=7, y_max_m=6))  # fmt: skip
    _act(session, toy.a, review.ReviewAction.accept, ann)
    _act(session, toy.b, review.ReviewAction.delete, ann)
    _act(session, toy.d, review.ReviewAction.accept, ann)  # outside the region: stays accepted
    review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                               actor_id=ann.id, actor_role=ANN)  # fmt: skip
    with pytest.raises(PermissionDenied, match="needs the lead role"):
        review_tasks.reopen_task(session, task_id=region, actor_id=ann.id, actor_role=ANN)
    task = review_tasks.reopen_task(session, task_id=region, actor_id=lead.id, actor_role=LEAD)
    assert (task.status, task.round, task.completed_at) == (TaskStatus.open, 2, None)
    status = {c: review.get_cluster(session, cluster_id=c).status for c in (toy.a, toy.b, toy.d)}
    assert status == {toy.a: ClusterStatus.proposed, toy.b: ClusterStatus.proposed,
                      toy.d: ClusterStatus.accepted}  # fmt: skip
    assert review.review_progress(session, sequence_id=toy.sequence_id).review_complete is False
    assert _public(session, region)["progress"]["text"] == "2 of 2 clusters not reviewed"  # type: ignore[index]
    event = session.exec(select(AuditEvent).where(AuditEvent.action == "task.reopen")).one()
    assert event.user_id == lead.id and event.before is not None
    assert {k: v["status"] for k, v in event.before["clusters"].items()} == {
        str(toy.a): "accepted", str(toy.b): "deleted"}  # fmt: skip


def test_roles_and_bad_assignments(session: Session, toy: ToyRun, people: dict[str, User]) -> None:
    lead, ann, bob = people["lead"], people["ann"], people["bob"]
    mine = _assign(session, toy, lead)
    theirs = _assign(session, toy, lead, who="bob")
    data = ReviewTaskCreate(sequence_id=toy.sequence_id, assignee="bob")
    with pytest.raises(PermissionDenied, match="assigning reviews needs the lead role"):
        review_tasks.create_task(session, data=data, actor_id=ann.id, actor_role=ANN)
    for kw, match in (
        ({"assignee": "vic"}, "'vic' is a viewer; review tasks go to annotators"),
        ({"assignee": "nobody"}, "no user named 'nobody'"),
        ({"region": TaskRegion(x_min_m=3, y_min_m=0, x_max_m=1, y_max_m=3)}, "x_min_m must be"),
        ({"cluster_ids": [toy.a, 999]}, "not in the latest clustering run .*: 999"),
        ({"cluster_ids": [toy.a], "region": TaskRegion(x_min_m=0, y_min_m=0, x_max_m=1,
                                                         y_max_m=1)}, "not both"),
    ):  # fmt: skip
        bad = ReviewTaskCreate.model_validate({"sequence_id": toy.sequence_id, "assignee": "ann",
                                               **kw})  # fmt: skip
        with pytest.raises(InvalidInput, match=match):
            review_tasks.create_task(session, data=bad, actor_id=lead.id, actor_role=LEAD)
    assert [t.id for t in review_tasks.list_tasks(session, actor_id=ann.id, actor_role=ANN)] == [
        mine
    ]
    with pytest.raises(PermissionDenied, match="only their own"):
        review_tasks.list_tasks(session, actor_id=ann.id, actor_role=ANN, username="bob")
    with pytest.raises(PermissionDenied):
        review_tasks.get_task(session, task_id=theirs, actor_id=ann.id, actor_role=ANN)
    by_lead = review_tasks.list_tasks(session, actor_id=lead.id, actor_role=LEAD, username="bob")
    assert [t.id for t in by_lead] == [theirs]
    assert review_tasks.get_task(session, task_id=theirs, actor_id=bob.id, actor_role=ANN)
    review_tasks.delete_task(session, task_id=theirs, actor_id=lead.id, actor_role=LEAD)
    with pytest.raises(NotFound):
        review_tasks.get_task(session, task_id=theirs, actor_id=None, actor_role=None)


def test_check_review_warns_or_refuses(
    session: Session, toy: ToyRun, people: dict[str, User]
) -> None:
    seq = get_sequence(session, sequence_id=toy.sequence_id)
    assert review_progress.check_review(session, sequence=seq, require=False) == (
        "review of 'toy' is incomplete: 3 of 3 clusters not reviewed"
    )
    with pytest.raises(InvalidInput, match="3 of 3 clusters not reviewed; refused because"):
        review_progress.check_review(session, sequence=seq, require=True)
    for c in (toy.a, toy.b, toy.d):
        _act(session, c, review.ReviewAction.accept, people["ann"])
    assert review_progress.check_review(session, sequence=seq, require=False) == (
        "review of 'toy' is not marked complete (all 3 clusters reviewed); "
        "mark it complete in the review view"
    )
    review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                               actor_id=None)  # fmt: skip
    session.refresh(seq)
    assert review_progress.check_review(session, sequence=seq, require=True) is None


def test_api_roles(client: TestClient, users: dict[Role, User]) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with session_scope(runtime.engine) as s:
        toy = toy_run(s, runtime.settings.data_dir)
        make_user(s, "other", ANN)
    lead, ann = bearer(client, "lead"), bearer(client, "annotator")
    body = {"sequence_id": toy.sequence_id, "assignee": "annotator", "due_date": "2026-12-24"}
    assert client.post("/api/tasks", json=body, headers=ann).status_code == 403
    made = client.post("/api/tasks", json=body, headers=lead)
    assert made.status_code == 201, made.text
    task = made.json()
    assert (task["assignee"], task["due_date"], task["progress"]["remaining"]) == (
        "annotator", "2026-12-24", 3)  # fmt: skip
    other = client.post("/api/tasks", json={**body, "assignee": "other"}, headers=lead).json()
    bad = client.post("/api/tasks", json={**body, "assignee": "viewer"}, headers=lead)
    assert bad.status_code == 422 and "review tasks go to annotators" in bad.json()["detail"]

    mine = client.get("/api/tasks", headers=ann).json()
    assert [t["id"] for t in mine["data"]] == [task["id"]]
    assert client.get("/api/tasks?user=other", headers=ann).status_code == 403
    assert client.get(f"/api/tasks/{other['id']}", headers=ann).status_code == 403
    assert client.get("/api/tasks", headers=lead).json()["count"] == 2
    assert [t["id"] for t in client.get("/api/tasks?user=other", headers=lead).json()["data"]] == [
        other["id"]
    ]
    refused = client.post(f"/api/tasks/{task['id']}/complete", headers=ann)
    assert refused.status_code == 409 and "3 of 3 clusters not reviewed" in refused.json()["detail"]
    assert client.post(f"/api/tasks/{task['id']}/reopen", headers=ann).status_code == 403
    reopened = client.post(f"/api/tasks/{task['id']}/reopen", headers=lead).json()
    assert reopened["round"] == 2
    assert client.delete(f"/api/tasks/{other['id']}", headers=ann).status_code == 403
    assert client.delete(f"/api/tasks/{other['id']}", headers=lead).status_code == 204
    assert client.get("/api/tasks", headers=bearer(client, "viewer")).json()["count"] == 0
    progress = client.get(f"/api/sequences/{toy.sequence_id}/review/progress", headers=ann).json()
    assert (progress["total"], progress["summary"]) == (3, "3 of 3 clusters not reviewed")


def test_cli_assign_list_reopen(
    runtime: Runtime, session: Session, toy: ToyRun, people: dict[str, User],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setenv("ARBORIST_DATA_DIR", str(runtime.settings.data_dir))
    get_settings.cache_clear()
    cli = CliRunner()
    out = cli.invoke(cli_app, ["task", "assign", "toy", "--user", "ann", "--due", "2026-12-24"])
    assert out.exit_code == 0, out.output
    assert (
        out.output
        == "task 1: ann reviews toy (sequence, due 2026-12-24): 3 of 3 clusters not reviewed\n"
    )
    out = cli.invoke(cli_app, ["task", "assign", "toy", "--user", "bob", "--region", "0,0,3,3"])
    assert out.exit_code == 0, out.output
    bad = cli.invoke(cli_app, ["task", "assign", "toy", "--user", "ann", "--due", "soon"])
    assert bad.exit_code == 2 and "error: --due: 'soon' is not a date (YYYY-MM-DD)" in bad.output
    bad = cli.invoke(cli_app, ["task", "assign", "toy", "--user", "vic"])
    assert bad.exit_code == 1 and "'vic' is a viewer" in bad.output
    _act(session, toy.a, review.ReviewAction.accept, people["bob"])
    listed = cli.invoke(cli_app, ["task", "list"])
    assert listed.exit_code == 0, listed.output
    lines = listed.output.splitlines()
    assert lines[0].split() == ["ID", "SEQUENCE", "USER", "SCOPE", "STATUS", "ROUND", "LEFT", "DUE",
                                "REVIEWED", "BY"]  # fmt: skip
    assert lines[2].split()[:8] == ["1", "toy", "ann", "sequence", "open", "1", "2", "of"]
    assert lines[3].split()[:4] == ["2", "toy", "bob", "region"]
    assert lines[3].endswith("bob (1)")
    only = cli.invoke(cli_app, ["task", "list", "--user", "bob"])
    assert [ln.split()[0] for ln in only.output.splitlines()[2:]] == ["2"]
    out = cli.invoke(cli_app, ["task", "reopen", "2"])
    assert out.exit_code == 0, out.output
    assert out.output == "task 2 reopened for review round 2: 1 of 1 cluster not reviewed\n"
    assert cli.invoke(cli_app, ["task", "reopen", "99"]).exit_code == 1
    get_settings.cache_clear()


def test_review_view_names_the_users_open_task(
    runtime: Runtime, session: Session, toy: ToyRun, people: dict[str, User]
) -> None:
    from labeler.chrome import my_tasks_text

    lead, ann = people["lead"], people["ann"]
    _assign(session, toy, lead, due_date=date(2099, 12, 24))
    region = TaskRegion(x_min_m=0, y_min_m=0, x_max_m=3, y_max_m=3)
    _assign(session, toy, lead, region=region)
    text = my_tasks_text(runtime.engine, user_id=ann.id or 0, role=ANN, sequence_id=toy.sequence_id)
    assert text == (
        "**Your task:** task 1, due 2099-12-24: 3 of 3 clusters not reviewed; "
        "task 2 (region): 1 of 1 cluster not reviewed"
    )
    bob = people["bob"]
    assert my_tasks_text(runtime.engine, user_id=bob.id or 0, role=ANN,
                         sequence_id=toy.sequence_id) == ""  # fmt: skip
