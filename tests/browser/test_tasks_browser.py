"""Review tasks on the dashboard in a real browser: a lead assigns with the form, an annotator's
dashboard starts with "My tasks" and shows only their own tasks, with the review link."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.browser.conftest import (
    LEAD_NAME,
    LEAD_PASSWORD,
    REPO_ROOT,
    Server,
    _server_env,
    require_browser,
)

require_browser()

from playwright.sync_api import Browser, Page, expect  # noqa: E402

pytestmark = pytest.mark.browser

PASSWORD = "annotator-pass-123"


def _add_user(server: Server, name: str, role: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "user", "add", name, "--role", role,
         "--password-stdin"],
        input=f"{PASSWORD}\n", capture_output=True, text=True, cwd=REPO_ROOT,
        env=_server_env(server.data_dir, server.database_url), timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr


def _login(page: Page, name: str, password: str) -> None:
    response = page.request.post("/api/auth/login", data={"username": name, "password": password})
    assert response.ok, response.text()


def test_annotator_sees_only_their_tasks(
    page: Page, page_errors: list[str], browser: Browser, arborist_server: Server
) -> None:
    _add_user(arborist_server, "ann-a", "annotator")
    _add_user(arborist_server, "ann-b", "annotator")
    _login(page, LEAD_NAME, LEAD_PASSWORD)
    ids = {}
    for name in ("walk-a", "walk-b"):
        made = page.request.post("/api/sequences", data={"name": name})
        assert made.ok, made.text()
        ids[name] = made.json()["id"]
    other = page.request.post(
        "/api/tasks", data={"sequence_id": ids["walk-b"], "assignee": "ann-b"}
    )
    assert other.status == 201, other.text()

    # The lead assigns walk-a to ann-a with the dashboard's form.
    page.goto("/")
    expect(page.locator("#tasks-title")).to_have_text("Review tasks")
    page.locator("#task-sequence").select_option(str(ids["walk-a"]))
    page.locator("#task-user").fill("ann-a")
    page.locator("#task-due").fill("2026-12-24")
    page.get_by_role("button", name="Assign", exact=True).click()
    expect(page.locator("#task-form-status")).to_contain_text("Assigned walk-a to ann-a")
    expect(page.locator("#tasks-table tbody tr")).to_have_count(2)
    page.locator("#task-user").fill("nobody")
    page.get_by_role("button", name="Assign", exact=True).click()
    expect(page.locator("#tasks-error")).to_contain_text("no user named 'nobody'")

    # ann-a's dashboard starts with "My tasks": walk-a only, due date, link into the review view.
    context = browser.new_context(base_url=arborist_server.base_url)
    try:
        mine = context.new_page()
        mine.on("pageerror", lambda exc: page_errors.append(str(exc)))
        _login(mine, "ann-a", PASSWORD)
        mine.goto("/")
        expect(mine.locator("#tasks-title")).to_have_text("My tasks")
        first = mine.locator("main > section.panel").first
        expect(first).to_have_attribute("id", "tasks-panel")
        rows = mine.locator("#tasks-table tbody tr")
        expect(rows).to_have_count(1)
        expect(rows.first).to_contain_text("walk-a")
        expect(rows.first).to_contain_text("2026-12-24")
        expect(rows.first).to_contain_text("no clusters to review")
        expect(rows.first.locator("a[data-action=review-task]")).to_have_attribute(
            "href", f"/sequences/{ids['walk-a']}/review"
        )
        assert "walk-b" not in mine.locator("#tasks-panel").inner_text()
        assert mine.locator("#task-form").count() == 0  # annotators do not assign
        refused = mine.request.get("/api/tasks?user=ann-b")
        assert refused.status == 403
    finally:
        context.close()
    assert page_errors == []
