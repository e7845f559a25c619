"""The dashboard in a real browser against a real ``arborist serve`` (see conftest.py).

Tests share one server (session scope) and run in file order; each gets a fresh browser context.
"""

from __future__ import annotations

import json
import re
from typing import Any
from urllib.parse import parse_qs, urlparse

import pytest

from tests.browser.conftest import LEAD_NAME, LEAD_PASSWORD, Server, require_browser

require_browser()  # skip the module without Chromium (fail under CI)

from playwright.sync_api import Page, Route, expect  # noqa: E402

pytestmark = pytest.mark.browser

SCREENSHOT = "/tmp/arborist-dashboard.png"
FINAL = re.compile(r"^(succeeded|failed)$")


def path_of(page: Page) -> str:
    return urlparse(page.url).path


def login_with_form(page: Page, username: str = LEAD_NAME, password: str = LEAD_PASSWORD) -> None:
    page.goto("/login")
    page.fill("#username", username)
    page.fill("#password", password)
    page.press("#password", "Enter")


def login_with_api(page: Page) -> None:
    """Sign in through the API; the context's cookie jar keeps the session for the page."""
    response = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert response.ok, response.text()


def create_sequence(page: Page, name: str) -> dict[str, Any]:
    response = page.request.post("/api/sequences", data={"name": name, "source": "test"})
    assert response.status == 201, response.text()
    return response.json()  # type: ignore[no-any-return]


def fake_job(job_id: int, status: str, progress: float, **extra: Any) -> dict[str, Any]:
    job = {
        "id": job_id,
        "kind": "storage.verify",
        "params": {"sequence_id": 1},
        "status": status,
        "progress": progress,
        "message": "",
        "error": None,
        "result": None,
        "attempts": 1,
        "max_attempts": 3,
        "worker_id": "w-test",
        "heartbeat_at": None,
        "cancel_requested": False,
        "sequence_id": None,
        "created_by_id": 1,
        "created_at": "2024-05-01T10:00:00+00:00",
        "started_at": "2024-05-01T10:00:01+00:00",
        "finished_at": None,
    }
    job.update(extra)
    return job


def test_root_redirects_to_login_when_signed_out(page: Page, page_errors: list[str]) -> None:
    page.goto("/")
    page.wait_for_url(re.compile(r"/login(\?.*)?$"))
    assert path_of(page) == "/login"
    expect(page.get_by_label("Username")).to_be_visible()
    expect(page.get_by_label("Password")).to_be_visible()
    expect(page.locator("button[type=submit]")).to_be_enabled()
    assert page_errors == []


def test_wrong_password_shows_the_server_detail(page: Page, page_errors: list[str]) -> None:
    login_with_form(page, password="not-the-password")
    error = page.locator("#login-error")
    expect(error).to_be_visible()
    expect(error).to_have_text("invalid username or password")
    expect(page.locator("#login-submit")).to_be_enabled()
    assert path_of(page) == "/login"
    assert page.request.get("/api/auth/me").status == 401
    assert page_errors == []


def test_login_returns_to_next_and_rejects_other_origins(
    page: Page, page_errors: list[str], arborist_server: Server
) -> None:
    page.goto("/?tab=jobs")
    page.wait_for_url(re.compile(r"/login\?"))
    assert parse_qs(urlparse(page.url).query)["next"] == ["/?tab=jobs"]
    page.fill("#username", LEAD_NAME)
    page.fill("#password", LEAD_PASSWORD)
    page.click("#login-submit")
    page.wait_for_url(re.compile(r"/\?tab=jobs$"))
    expect(page.locator("#user-name")).to_have_text(LEAD_NAME)

    # Signed in, the login page passes straight on, but never to another origin.
    page.goto("/login?next=//evil.example/steal")
    page.wait_for_url(lambda url: urlparse(url).path == "/")
    assert page.url == f"{arborist_server.base_url}/"
    assert page_errors == []


def test_dashboard_shows_user_sequences_and_live_jobs(
    page: Page, page_errors: list[str], arborist_server: Server
) -> None:
    login_with_form(page)
    page.wait_for_url(lambda url: urlparse(url).path == "/")
    expect(page.locator("#user-name")).to_have_text(LEAD_NAME)
    expect(page.locator("#user-role")).to_have_text("lead")
    expect(page.locator("#logout")).to_be_visible()
    expect(page.locator("#launch-form")).to_be_visible()
    expect(page.locator("#live-status")).to_have_attribute("data-state", "live")

    # Without sequences (this test may run first on the shared server, or after others made
    # some), the empty state tells how to add them; with some, the table shows instead.
    empty = page.locator("#sequences-empty")
    if page.request.get("/api/sequences").json()["data"]:
        expect(page.locator("#sequences-table")).to_be_visible()
        expect(empty).to_be_hidden()
    else:
        expect(empty).to_be_visible()
        expect(empty).to_contain_text("arborist ingest DIR --name NAME")
        expect(empty).to_contain_text("arborist simulate")

    sequence = create_sequence(page, "plot-a")
    response = page.request.post(
        "/api/jobs",
        data={
            "kind": "storage.verify",
            "params": {"sequence_id": sequence["id"]},
            "sequence_id": sequence["id"],
        },
    )
    assert response.status == 201, response.text()
    job_id = response.json()["id"]

    # The poller picks the job up by itself, then follows it to a final state.
    row = page.locator(f'#jobs-table tr[data-job-id="{job_id}"]')
    expect(row).to_be_visible(timeout=5_000)
    expect(row).to_have_attribute("data-status", FINAL, timeout=20_000)
    status = row.get_attribute("data-status")
    job = page.request.get(f"/api/jobs/{job_id}").json()
    assert job["status"] == status, arborist_server.log_tail()
    expect(row.locator(".badge")).to_have_text(status or "")
    expect(row).to_contain_text("storage.verify")
    expect(row).to_contain_text("sequence plot-a")
    expect(row).to_contain_text(f"{job['attempts']} / {job['max_attempts']}")
    bar = row.locator("[role=progressbar]")
    expect(bar).to_have_attribute("aria-valuenow", str(round(job["progress"] * 100)))
    if job["message"]:
        expect(row.locator(".message")).to_have_text(job["message"])
    expect(row.locator("[data-action=cancel]")).to_have_count(0)  # finished: nothing to cancel

    if status == "failed":
        details = row.locator("details.job-error")
        expect(details).to_be_visible()
        expect(row.locator(".error-text")).not_to_be_visible()
        details.locator("summary").click()
        expect(row.locator(".error-text")).to_be_visible()
        expect(row.locator(".error-text")).to_have_text(job["error"])
    else:
        expect(bar).to_have_attribute("aria-valuenow", "100")

    # The sequence shows up without a reload (job changes refresh the list).
    seq_row = page.locator(f'#sequences-table tr[data-sequence-id="{sequence["id"]}"]')
    expect(seq_row).to_be_visible(timeout=5_000)
    expect(seq_row).to_contain_text("plot-a")
    expect(seq_row).to_contain_text("Pending")
    expect(empty).to_be_hidden()
    expect(page.locator("#stat-sequences")).to_have_text("1")

    page.screenshot(path=SCREENSHOT, full_page=True)

    page.click("#logout")
    page.wait_for_url(re.compile(r"/login$"))
    assert page.request.get("/api/auth/me").status == 401
    page.goto("/")
    page.wait_for_url(re.compile(r"/login(\?.*)?$"))
    assert page_errors == []


def test_launch_form_shows_errors_and_launches(page: Page, page_errors: list[str]) -> None:
    login_with_api(page)
    sequence = create_sequence(page, "plot-b")
    page.goto("/")
    form = page.locator("#launch-form")
    expect(form).to_be_visible()
    expect(page.locator("#launch-kind option[value='storage.verify']")).to_have_count(1)
    page.select_option("#launch-kind", "storage.verify")
    expect(page.locator("#launch-params")).to_have_value("{}")
    expect(page.locator("#launch-params-help")).to_contain_text("sequence_id")

    # The server's detail for bad parameters.
    page.click("#launch-submit")
    error = page.locator("#launch-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("invalid parameters for job kind 'storage.verify'")
    expect(error).to_contain_text("sequence_id")

    # Not JSON: caught before sending (the JSON box is the form's "Advanced (JSON)" view).
    page.click("#launch-advanced summary")
    page.fill("#launch-params", "{")
    page.click("#launch-submit")
    expect(error).to_contain_text("not valid JSON")

    # Picking a sequence fills in sequence_id; launching adds the row.
    page.fill("#launch-params", "{}")
    expect(page.locator(f"#launch-sequence option[value='{sequence['id']}']")).to_have_count(1)
    page.select_option("#launch-sequence", str(sequence["id"]))
    assert json.loads(page.input_value("#launch-params")) == {"sequence_id": sequence["id"]}
    page.click("#launch-submit")
    ok = page.locator("#launch-ok")
    expect(ok).to_be_visible()
    expect(error).to_be_hidden()
    job_id = int(re.search(r"#(\d+)", ok.inner_text()).group(1))  # type: ignore[union-attr]
    row = page.locator(f'#jobs-table tr[data-job-id="{job_id}"]')
    expect(row).to_be_visible(timeout=5_000)
    expect(row).to_have_attribute("data-status", FINAL, timeout=20_000)
    expect(row).to_contain_text("sequence plot-b")
    assert page_errors == []


def test_rows_update_in_place_escape_text_and_pause_when_hidden(
    page: Page, page_errors: list[str]
) -> None:
    """With /api/jobs mocked: a running job with Cancel, a failed job with hostile text."""
    login_with_api(page)
    hostile = '<img src=x onerror="window.__xss=1">'
    jobs = {
        "data": [
            fake_job(901, "running", 0.4, message="<b>step 2 of 5</b>"),
            fake_job(
                900,
                "failed",
                0.25,
                message=hostile,
                error=f"{hostile}\nTraceback: boom",
                finished_at="2024-05-01T10:00:05+00:00",
            ),
        ]
    }
    hits = {"n": 0}

    def serve_jobs(route: Route) -> None:
        hits["n"] += 1
        route.fulfill(json={**jobs, "count": len(jobs["data"])})

    page.route(re.compile(r".*/api/jobs\?limit=50$"), serve_jobs)
    page.goto("/")

    running = page.locator('#jobs-table tr[data-job-id="901"]')
    failed = page.locator('#jobs-table tr[data-job-id="900"]')
    expect(running).to_have_attribute("data-status", "running")
    expect(running.locator("[role=progressbar]")).to_have_attribute("aria-valuenow", "40")
    expect(running.locator(".message")).to_have_text("<b>step 2 of 5</b>")
    expect(running.locator(".message b")).to_have_count(0)
    cancel = running.locator("[data-action=cancel]")
    expect(cancel).to_be_visible()
    expect(failed.locator("[data-action=cancel]")).to_have_count(0)
    expect(page.locator("#stat-running")).to_have_text("1")
    expect(page.locator("#stat-failed")).to_have_text("1")

    failed.locator("details.job-error summary").click()
    expect(failed.locator(".error-text")).to_have_text(f"{hostile}\nTraceback: boom")
    expect(failed.locator("img")).to_have_count(0)
    assert page.evaluate("window.__xss") is None

    # Cancelling a job the server does not know shows its detail.
    cancel.click()
    expect(page.locator("#job-action-error")).to_contain_text("Could not cancel job #901")

    # The next poll finishes the job: same row element, updated in place; open details stay open.
    row_handle = running.element_handle()
    jobs["data"][0] = fake_job(
        901, "succeeded", 1.0, message="done", finished_at="2024-05-01T10:00:09+00:00"
    )
    expect(running).to_have_attribute("data-status", "succeeded", timeout=5_000)
    expect(running.locator(".badge")).to_have_text("succeeded")
    expect(running.locator("[role=progressbar]")).to_have_attribute("aria-valuenow", "100")
    expect(running.locator("[data-action=cancel]")).to_have_count(0)
    assert page.evaluate("(el) => el.isConnected", row_handle)
    assert failed.locator("details.job-error").get_attribute("open") is not None

    # Hidden tab: polling stops; visible again: it resumes at once.
    page.evaluate(
        "Object.defineProperty(document, 'hidden', {configurable: true, get: () => true});"
        "document.dispatchEvent(new Event('visibilitychange'));"
    )
    expect(page.locator("#live-status")).to_have_attribute("data-state", "paused")
    page.wait_for_timeout(400)  # a request already in flight may still land
    before = hits["n"]
    page.wait_for_timeout(3_200)  # two poll intervals
    assert hits["n"] == before
    page.evaluate(
        "Object.defineProperty(document, 'hidden', {configurable: true, get: () => false});"
        "document.dispatchEvent(new Event('visibilitychange'));"
    )
    expect(page.locator("#live-status")).to_have_attribute("data-state", "live")
    assert hits["n"] > before
    assert page_errors == []


def test_viewer_sees_no_lead_controls(page: Page, page_errors: list[str]) -> None:
    login_with_api(page)
    me = page.request.get("/api/auth/me").json()
    page.route(
        re.compile(r".*/api/auth/me$"), lambda route: route.fulfill(json={**me, "role": "viewer"})
    )
    page.route(
        re.compile(r".*/api/jobs\?limit=50$"),
        lambda route: route.fulfill(json={"data": [fake_job(950, "queued", 0.0)], "count": 1}),
    )
    page.goto("/")
    expect(page.locator("#user-role")).to_have_text("viewer")
    row = page.locator('#jobs-table tr[data-job-id="950"]')
    expect(row).to_have_attribute("data-status", "queued")
    expect(row.locator(".message")).to_have_text("waiting for a worker")
    expect(row.locator("[data-action=cancel]")).to_have_count(0)
    expect(page.locator("#launch-form")).to_be_hidden()
    assert page_errors == []
