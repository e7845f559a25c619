"""The pages of the navigation bar in a real browser (Chromium) against a real ``arborist serve``.

A lead takes a tiny simulated sequence (its map provided as ``map.ply``) from ingested to clustered
with the next-step buttons of the Sequence page and the typed job form, and follows the launched
job to its Job page; every page renders for every role; guessed URLs land on pages (unknown ones on
the HTML 404 page with the navigation); ``/docs`` and ``/redoc`` render with every request that
leaves the machine blocked.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlparse

import pytest

from tests.browser.conftest import (
    LEAD_NAME,
    LEAD_PASSWORD,
    REPO_ROOT,
    Server,
    _server_env,
    require_browser,
)

require_browser()  # skip the module without Chromium (fail under CI)

from playwright.sync_api import Page, Route, expect  # noqa: E402

from tests.browser.test_review_browser import _cli, synthetic_plot  # noqa: E402

pytestmark = pytest.mark.browser

SEQUENCE = "pages-plot"
PASSWORD = "pages-password-123"
NAV = ["Dashboard", "Sequences", "Jobs", "Datasets", "Models", "Evaluations"]
PAGES = {
    "/": "Dashboard · Arborist",
    "/sequences": "Sequences · Arborist",
    "/jobs": "Jobs · Arborist",
    "/datasets": "Datasets · Arborist",
    "/models": "Models · Arborist",
    "/evaluations": "Evaluations · Arborist",
    "/users": "Users · Arborist",
}


def add_user(server: Server, name: str, role: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "user", "add", name, "--role", role,
         "--password-stdin"],
        input=f"{PASSWORD}\n", capture_output=True, text=True, cwd=REPO_ROOT,
        env=_server_env(server.data_dir, server.database_url), timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr


def login(page: Page, name: str = LEAD_NAME, password: str = LEAD_PASSWORD) -> None:
    response = page.request.post("/api/auth/login", data={"username": name, "password": password})
    assert response.ok, response.text()


@pytest.fixture(scope="module")
def ingested(arborist_server: Server, tmp_path_factory: pytest.TempPathFactory) -> int:
    """A tiny simulated walk whose map is provided (``map.ply``), ingested but not fused."""
    folder: Path = tmp_path_factory.mktemp("pages-sim") / "plot"
    _cli(
        arborist_server, "simulate", str(folder), "--seed", "5", "--frames", "12", "--stride", "3",
        "--width", "160", "--height", "90", "--no-drift", "--workers", "1",
    )  # fmt: skip
    synthetic_plot(folder / "map.ply")
    out = _cli(arborist_server, "ingest", str(folder), "--name", SEQUENCE)
    match = re.search(r"\(id (\d+)\)", out)
    assert match, out
    return int(match.group(1))


@pytest.fixture(scope="module")
def role_users(arborist_server: Server) -> dict[str, str]:
    names = {"admin": "pages-admin", "annotator": "pages-annotator", "viewer": "pages-viewer"}
    for role, name in names.items():
        add_user(arborist_server, name, role)
    return names


def launch_next_step(page: Page, label: str, kind: str) -> None:
    """Click the Sequence page's next-step button, launch its form, return the new job's id."""
    button = page.locator("#seq-next [data-action=next]")
    expect(button).to_have_text(label, timeout=15_000)
    expect(button).to_have_attribute("data-kind", kind)
    button.click()
    expect(page.locator("#launcher")).to_be_visible()
    expect(page.locator("#launcher")).to_have_attribute("data-kind", kind)
    expect(page.locator("#launcher-sequence")).to_have_value(urlparse(page.url).path.split("/")[-1])


def test_lead_launches_jobs_from_the_sequence_page_and_follows_them(
    page: Page, page_errors: list[str], arborist_server: Server, ingested: int
) -> None:
    page.set_default_timeout(20_000)
    login(page)
    page.goto("/sequences")
    row = page.locator(f'#sequences-table tr[data-sequence-id="{ingested}"]')
    expect(row).to_have_attribute("data-stage", "fused")  # the first stage not done yet
    expect(row.locator('[data-stage="ingested"]')).to_have_attribute("data-done", "true")
    row.locator(f"text={SEQUENCE}").click()
    page.wait_for_url(f"**/sequences/{ingested}")
    expect(page.locator("#seq-title")).to_have_text(f"Sequence {SEQUENCE}")
    expect(page.locator("#map-plot")).to_have_attribute("data-points", "0")

    # Fuse, through the typed form: the provided map is a checkbox of the "Fuse" group.
    launch_next_step(page, "Fuse the map", "map.fuse")
    page.check("#jf-fuse--use_provided_map")
    expect(page.locator("#launcher-params")).to_have_value(re.compile(r'"use_provided_map": ?true'))
    page.click("#launcher-submit")
    link = page.locator("#launcher-job-link")
    expect(link).to_be_visible()
    link.click()
    page.wait_for_url(re.compile(r"/jobs/\d+$"))
    job_id = int(urlparse(page.url).path.split("/")[-1])
    expect(page.locator("#job-title")).to_contain_text(f"Job #{job_id}")
    expect(page.locator("#job-badge")).to_have_text("succeeded", timeout=120_000)
    expect(page.locator("#params-table")).to_contain_text("fuse.use_provided_map")
    log = page.locator("#job-log")
    expect(log).to_contain_text("started map.fuse")
    expect(log).to_contain_text("fusing the posed frames into a global map")
    expect(log).to_contain_text("succeeded")
    expect(page.locator("#result-links")).to_contain_text(f"Sequence #{ingested}")

    # Back on the sequence: the map is drawn; cluster with the defaults.
    page.click(f"#result-links >> text=Sequence #{ingested}")
    page.wait_for_url(f"**/sequences/{ingested}")
    expect(page.locator('#seq-stages [data-stage="fused"]')).to_have_attribute("data-done", "true")
    expect(page.locator("#map-plot")).not_to_have_attribute("data-points", "0")
    launch_next_step(page, "Cluster the trees", "map.cluster")
    page.click("#launcher-submit")
    page.click("#launcher-job-link")
    expect(page.locator("#job-badge")).to_have_text(
        re.compile("succeeded|warning"), timeout=120_000
    )
    page.click(f"#result-links >> text=Sequence #{ingested}")
    expect(page.locator('#seq-stages [data-stage="clustered"]')).to_have_attribute(
        "data-done", "true", timeout=15_000
    )
    expect(page.locator("#map-plot rect.cluster").first).to_be_attached()
    review = page.locator("#seq-next [data-action=next]")
    expect(review).to_have_text("Review the clusters")
    expect(review).to_have_attribute("href", f"/sequences/{ingested}/review")
    jobs = page.locator("#jobs-table tbody tr")
    expect(jobs).to_have_count(2)

    # The Jobs page filters by kind.
    page.goto("/jobs?kind=map.fuse")
    expect(page.locator("#filter-kind")).to_have_value("map.fuse")
    expect(page.locator(f'#jobs-table tr[data-job-id="{job_id}"]')).to_be_visible()
    expect(page.locator('#jobs-table tbody tr:not([data-kind="map.fuse"])')).to_have_count(0)
    page.select_option("#filter-kind", "")
    expect(page.locator('#jobs-table tbody tr[data-kind="map.cluster"]').first).to_be_visible()
    assert "kind=" not in page.url
    assert page_errors == []


def test_every_page_renders_for_every_role(
    page: Page, page_errors: list[str], role_users: dict[str, str]
) -> None:
    accounts = {"lead": (LEAD_NAME, LEAD_PASSWORD)} | {
        role: (name, PASSWORD) for role, name in role_users.items()
    }
    for role, (name, password) in accounts.items():
        page.context.clear_cookies()
        login(page, name, password)
        for url, title in PAGES.items():
            page.goto(url)
            expect(page).to_have_title(title)
            nav = page.locator("#app-nav a")
            expected = NAV + (["Users"] if role == "admin" else [])
            expect(nav).to_have_text(expected)
            if url == "/users":
                if role == "admin":
                    expect(page.locator("#users-table")).to_contain_text(LEAD_NAME)
                    expect(page.locator("#add-panel")).to_be_visible()
                else:
                    expect(page.locator("#not-admin")).to_be_visible()
                    expect(page.locator("#add-panel")).to_be_hidden()
        page.goto("/sequences")
        buttons = page.locator("#sequences-table [data-action=next]")
        if role in ("lead", "admin"):
            expect(buttons.first).to_be_visible()
        elif role == "viewer":
            expect(buttons).to_have_count(0)
    assert page_errors == []


def test_guessed_urls_land_on_pages(page: Page, page_errors: list[str]) -> None:
    page.goto("/jobs")
    page.wait_for_url(re.compile(r"/login\?next=/jobs$"))
    login(page)
    for url, title in {"/sequences/1": "· Arborist", "/jobs": "Jobs · Arborist",
                       "/users": "Users · Arborist", "/models": "Models · Arborist"}.items():  # fmt: skip
        response = page.goto(url)
        assert response is not None and response.status == 200, url
        expect(page).to_have_title(re.compile(re.escape(title)))
    page.goto("/exports")
    page.wait_for_url(re.compile(r"/datasets$"))
    expect(page).to_have_title("Datasets · Arborist")
    response = page.goto("/no-such-page")
    assert response is not None and response.status == 404
    expect(page.locator("#nf-title")).to_have_text("Page not found")
    expect(page.locator("#nf-path")).to_have_text("/no-such-page")
    expect(page.locator("#app-nav a")).to_have_text(NAV)
    assert page_errors == []


def test_api_docs_render_offline(page: Page, page_errors: list[str]) -> None:
    blocked: list[str] = []

    def only_local(route: Route) -> None:
        host = urlparse(route.request.url).hostname
        if host in ("127.0.0.1", "localhost") or route.request.url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    page.context.route("**/*", only_local)
    page.goto("/docs")
    expect(page.locator(".swagger-ui .info .title")).to_contain_text("Arborist", timeout=20_000)
    expect(page.locator(".opblock-tag", has_text="sequences").first).to_be_visible()
    page.goto("/redoc")
    expect(page.locator("h1", has_text="Arborist")).to_be_visible(timeout=30_000)
    expect(page.get_by_text("List Sequence Status").first).to_be_attached()
    assert blocked == []
    assert page_errors == []


def test_admin_manages_users_on_the_users_page(
    page: Page, page_errors: list[str], role_users: dict[str, str]
) -> None:
    login(page, role_users["admin"], PASSWORD)
    page.on("dialog", lambda dialog: dialog.accept())
    page.goto("/users")
    page.fill("#add-name", "pages-new")
    page.select_option("#add-role", "viewer")
    page.click("#add-submit")  # no password typed: one is generated and shown once
    expect(page.locator("#add-ok")).to_have_text("Added pages-new.")
    shown = page.locator("#password-shown code")
    expect(shown).to_have_text(re.compile(r"^\S{16}$"))
    first_password = shown.inner_text()
    row = page.locator('#users-table tr[data-username="pages-new"]')
    row.locator("[data-action=role]").select_option("annotator")
    expect(row.locator("[data-action=role]")).to_have_value("annotator")
    row.locator("[data-action=reset]").click()
    expect(shown).not_to_have_text(first_password)
    new_password = shown.inner_text()
    row.locator("[data-action=active]").click()
    expect(row).to_contain_text("deactivated")
    users = {u["username"]: u for u in page.request.get("/api/users").json()["data"]}
    assert users["pages-new"]["role"] == "annotator"
    assert users["pages-new"]["is_active"] is False
    refused = page.request.post(
        "/api/auth/login", data={"username": "pages-new", "password": new_password}
    )
    assert refused.status == 401  # deactivated
    assert page_errors == []
