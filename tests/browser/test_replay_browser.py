"""The detections layer and the replay of the 3-D review view in a real browser (Chromium).

The sequence: a tiny simulated walk (four 160 x 90 frames) with the synthetic plot of
``test_review_browser`` as its map, clustered through the CLI; then, through the API as a lead
would, a ``model.detect`` job of the DBSCAN baseline (parameters scaled down to the tiny frames,
so that it finds trunks) and a ``map.track`` job over it. The test opens the review view, turns the
detections layer on, moves the replay slider with the keyboard and presses Play and Pause (twice:
Play at the last frame starts over); the view's own status lines tell what the server drew, the
server log must show no failed handler and the page no error.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import Server, require_browser

require_browser()  # skip the module without Chromium (fail under CI)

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

SEQUENCE = "replay-plot"
FRAMES = 4
SMALL_BASELINE = {"min_cluster_points": 10, "min_samples": 3, "eps_m": 0.3}
SCREENSHOT = "/tmp/arborist-replay.png"


@pytest.fixture(scope="module")
def replay_sequence(arborist_server: Server, tmp_path_factory: pytest.TempPathFactory) -> int:
    folder: Path = tmp_path_factory.mktemp("replay-sim") / "plot"
    _cli(
        arborist_server, "simulate", str(folder), "--seed", "4", "--frames", "12", "--stride", "3",
        "--width", "160", "--height", "90", "--no-drift", "--workers", "1",
    )  # fmt: skip
    synthetic_plot(folder / "map.ply")
    out = _cli(arborist_server, "ingest", str(folder), "--name", SEQUENCE)
    match = re.search(r"\(id (\d+)\)", out)
    assert match, out
    _cli(arborist_server, "fuse", SEQUENCE, "--provided")
    _cli(arborist_server, "cluster", SEQUENCE)
    return int(match.group(1))


def run_job(page: Page, server: Server, kind: str, params: dict[str, Any]) -> dict[str, Any]:
    sid = params["sequence_id"]
    response = page.request.post(
        "/api/jobs", data={"kind": kind, "params": params, "sequence_id": sid}
    )
    assert response.status == 201, response.text()
    job_id = response.json()["id"]

    def finished() -> dict[str, Any] | None:
        job: dict[str, Any] = page.request.get(f"/api/jobs/{job_id}").json()
        return job if job["status"] in ("succeeded", "failed", "cancelled") else None

    job = wait_for(finished, f"the {kind} job", 180)
    assert job["status"] == "succeeded", f"{job}\n{server.log_tail()}"
    return job


def status_text(page: Page, prefix: str) -> str:
    """The text of the view's markdown line that starts with ``prefix``."""
    node = page.get_by_text(re.compile(rf"^{re.escape(prefix)}")).first
    expect(node).to_be_visible(timeout=30_000)
    return str(node.inner_text())


def test_detections_layer_and_replay(
    page: Page, page_errors: list[str], arborist_server: Server, replay_sequence: int
) -> None:
    sid = replay_sequence
    page.set_default_timeout(60_000)
    login(page)
    run_job(page, arborist_server, "model.detect",
            {"sequence_id": sid, "model": "baseline", "baseline": SMALL_BASELINE})  # fmt: skip
    runs = page.request.get(f"/api/sequences/{sid}/detection-runs")
    detections = None
    if runs.ok:
        data = runs.json()
        rows = data["data"] if isinstance(data, dict) else data
        detections = rows[-1]["detection_count"]
    run_job(page, arborist_server, "map.track", {"sequence_id": sid, "model": "baseline"})

    page.goto(f"/sequences/{sid}/review")
    expect(page.get_by_role("button", name="Play", exact=True)).to_be_visible(
        timeout=SCENE_TIMEOUT_MS
    )
    wait_for(lambda: colourful_pixels(page) > 500, "coloured points in the view", 90)
    assert labelled(page, "Detection run").input_value().startswith("#")
    assert "hidden" in status_text(page, "Detections of run")

    # The layer on: every detection of the run is drawn.
    page.get_by_text("Show detections", exact=True).click()
    shown = status_text(page, "Showing ")
    count = int(re.search(r"Showing (\d+) detections", shown).group(1))  # type: ignore[union-attr]
    assert count > 0, shown
    if detections is not None:
        assert count == detections

    # The replay: the slider moves frame by frame (keyboard on its thumb), the view follows.
    slider = page.get_by_role("slider").last
    slider.focus()
    slider.press("ArrowRight")
    wait_for(lambda: status_text(page, "Frame ").startswith("Frame 1 /"), "frame 1 shown")
    slider.press("ArrowRight")
    line = wait_for(
        lambda: (t := status_text(page, "Frame ")).startswith("Frame 2 /") and t, "frame 2 shown"
    )
    assert f"/ {FRAMES - 1}" in line and "track run #" in line, line

    # Play runs to the last frame by itself; Pause stops it.
    page.get_by_role("button", name="Play", exact=True).click()
    wait_for(
        lambda: status_text(page, "Frame ").startswith(f"Frame {FRAMES - 1} /"), "the last frame"
    )
    page.get_by_role("button", name="Pause", exact=True).click()
    # Play at the last frame starts over from the first.
    page.get_by_role("button", name="Play", exact=True).click()
    wait_for(
        lambda: not status_text(page, "Frame ").startswith(f"Frame {FRAMES - 1} /"),
        "the replay starting over",
    )
    page.get_by_role("button", name="Pause", exact=True).click()
    page.screenshot(path=SCREENSHOT)
    log = arborist_server.log_tail(200_000)
    assert "handler failed" not in log and "replay: showing frame" not in log, log[-6000:]
    assert page_errors == []
