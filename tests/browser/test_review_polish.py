"""The review view's polish in a real browser: a loading state, no viser developer panel, coloured
actions, units, the legend and a confirmation before "Mark review complete".

From before the page's own scripts run, a watcher (an init script) records whether viser's developer
panel (its "Dev Settings" checkbox, shown with the websocket URL field and the scene tree) is ever
visible, and whether the loading line ("Loading the map…") was shown. The test also checks that viser
did put that panel into the page (hidden by the app's page script), so the watcher looked for the
right thing.
"""

from __future__ import annotations

import re
from typing import Any

import pytest

from tests.browser.conftest import Server, require_browser

require_browser()

from playwright.sync_api import Page, expect  # noqa: E402

from tests.browser.test_review_browser import (  # noqa: E402
    SCENE_TIMEOUT_MS,
    _cli,
    colourful_pixels,
    labelled,
    login,
    synthetic_plot,
    wait_for,
)

pytestmark = pytest.mark.browser

SEQUENCE = "polish-plot"

WATCH = """(() => {
  // What a frame would show: checked just before each paint (requestAnimationFrame), when scripts
  // reacting to DOM changes have run. The loading line is looked for on every DOM change too.
  window.__arborist = { devPanelSeen: false, loadingSeen: false };
  const seen = window.__arborist;
  const visible = (node) => node.getClientRects().length > 0 && getComputedStyle(node).visibility !== "hidden";
  const loading = () => {
    for (const node of document.querySelectorAll("p, span, div, strong")) {
      if (node.childElementCount <= 2 && node.textContent.trim().startsWith("Loading the map")) {
        seen.loadingSeen = true;
      }
    }
  };
  const frame = () => {
    for (const node of document.querySelectorAll("label")) {
      if (node.textContent.trim() === "Dev Settings" && visible(node)) seen.devPanelSeen = true;
    }
    loading();
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  new MutationObserver(loading).observe(document, { childList: true, subtree: true, characterData: true });
})();"""


@pytest.fixture(scope="module")
def polish_sequence(arborist_server: Server, tmp_path_factory: pytest.TempPathFactory) -> int:
    folder = tmp_path_factory.mktemp("polish-sim") / "plot"
    _cli(
        arborist_server, "simulate", str(folder), "--seed", "5", "--frames", "16", "--stride", "8",
        "--width", "64", "--height", "36", "--no-drift", "--workers", "1",
    )  # fmt: skip
    synthetic_plot(folder / "map.ply")
    out = _cli(arborist_server, "ingest", str(folder), "--name", SEQUENCE)
    match = re.search(r"\(id (\d+)\)", out)
    assert match, out
    _cli(arborist_server, "fuse", SEQUENCE, "--provided")
    _cli(arborist_server, "cluster", SEQUENCE)
    return int(match.group(1))


def _watch(page: Page) -> dict[str, Any]:
    return page.evaluate("() => window.__arborist")  # type: ignore[no-any-return]


def _rgb(page: Page, label: str) -> tuple[int, int, int]:
    colour = page.get_by_role("button", name=label, exact=True).evaluate(
        "node => getComputedStyle(node).backgroundColor"
    )
    r, g, b = (int(v) for v in re.findall(r"\d+", colour)[:3])
    return r, g, b


def test_loading_state_no_developer_panel_colours_units_confirmation(
    page: Page, page_errors: list[str], arborist_server: Server, polish_sequence: int
) -> None:
    sid = polish_sequence
    page.set_default_timeout(60_000)
    page.add_init_script(WATCH)
    login(page)
    page.goto(f"/sequences/{sid}/review", wait_until="domcontentloaded")
    overlay = "() => getComputedStyle(document.body, '::after').content"
    assert page.evaluate(overlay) == '"Loading the review view…"'

    # The legend (server-wide GUI, sent ahead of the map) and then the client's own panel.
    expect(page.locator("#arborist-legend")).to_be_visible(timeout=SCENE_TIMEOUT_MS)
    expect(page.locator("#arborist-legend")).to_contain_text("Promote: a candidate becomes")
    expect(page.locator("#arborist-legend")).to_contain_text("Restore: an accepted or deleted")
    expect(page.get_by_role("button", name="Accept", exact=True)).to_be_visible(
        timeout=SCENE_TIMEOUT_MS
    )
    wait_for(lambda: colourful_pixels(page) > 500, "coloured points in the view", 120)
    # The loading line was shown, and goes once the browser has drawn the map.
    expect(page.get_by_text(re.compile(r"^Loading the map"))).to_have_count(0, timeout=120_000)
    watched = _watch(page)
    assert watched["loadingSeen"], "no loading state was shown"
    assert not watched["devPanelSeen"], "viser's developer panel was shown"
    wait_for(lambda: page.evaluate(overlay) == "none", "the page's loading overlay to go", 60)

    # Accept is green, Delete red; the progress uses the one count.
    r, g, b = _rgb(page, "Accept")
    assert g > r + 40 and g > b, ("Accept", r, g, b)
    r, g, b = _rgb(page, "Delete")
    assert r > g + 40 and r > b, ("Delete", r, g, b)
    expect(
        page.get_by_text(re.compile(r"Progress: \d+ of \d+ clusters not reviewed"))
    ).to_be_visible()

    # Box inputs carry their unit and appear with the box being drawn.
    assert (
        page.locator("label", has_text="Box x (m)").count() == 0
        or not page.locator("label", has_text="Box x (m)").first.is_visible()
    )
    page.get_by_role("button", name="Draw box", exact=True).click()
    expect(labelled(page, "Box dz (m)")).to_be_visible()

    # "Mark review complete" asks first: Cancel changes nothing; Yes is refused (clusters remain).
    page.get_by_role("button", name="Mark review complete", exact=True).click()
    expect(page.get_by_text("Mark the review complete?")).to_be_visible()
    page.get_by_role("button", name="Cancel", exact=True).click()
    expect(page.get_by_text("Mark the review complete?")).to_be_hidden()
    progress = page.request.get(f"/api/sequences/{sid}/review/progress").json()
    assert progress["review_complete"] is False
    page.get_by_role("button", name="Mark review complete", exact=True).click()
    page.get_by_role("button", name="Yes, mark complete", exact=True).click()
    expect(page.get_by_text(re.compile(r"clusters not reviewed in 'polish-plot'"))).to_be_visible()
    assert (
        page.request.get(f"/api/sequences/{sid}/review/progress").json()["review_complete"] is False
    )

    # viser did put its developer panel (and the icon opening it) into the page: hidden, never seen.
    assert page.locator('[data-arborist-hidden="dev-panel"]').count() >= 1
    assert page.locator('[data-arborist-hidden="dev-panel"] label', has_text="Dev Settings").count()
    assert not _watch(page)["devPanelSeen"]
    assert page_errors == []
