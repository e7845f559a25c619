"""The 3-D review view in a real browser, through the app's proxy, against a real ``arborist serve``.

A small simulated plot (30 frames at 320 x 180, 3 cm map voxels: a few hundred thousand map points, of
which the view shows the non-ground part) goes through ``arborist simulate / ingest / fuse / cluster``
into the session's server. The test signs in, opens ``/sequences/{id}/review``, waits for viser's GUI
and a drawn scene (Chromium renders WebGL in software here), accepts one cluster with the keyboard,
deletes one with the GUI button, draws a missed tree with "Draw box", the Box inputs and "Add tree from
box", and checks each change in the REST API; the dashboard links to the view and counts the reviews.
"""

from __future__ import annotations

import io
import re
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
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

from playwright.sync_api import Page, expect  # noqa: E402

pytestmark = pytest.mark.browser

SEQUENCE = "review-plot"
SCREENSHOT = "/tmp/arborist-review.png"
SCENE_TIMEOUT_MS = 90_000  # software WebGL on a shared 2-core machine
COMMAND_TIMEOUT_S = 300


def _cli(server: Server, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=REPO_ROOT,
        env=_server_env(server.data_dir),
        capture_output=True,
        text=True,
        timeout=COMMAND_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def clustered_sequence(arborist_server: Server, tmp_path_factory: pytest.TempPathFactory) -> int:
    """The id of a small simulated sequence, fused and clustered once, in the server's data dir."""
    folder = tmp_path_factory.mktemp("review-sim") / "plot"
    _cli(
        arborist_server, "simulate", str(folder), "--seed", "4", "--layout", "rows",
        "--plot-size-m", "16", "--frames", "240", "--stride", "8", "--width", "320",
        "--height", "180", "--no-drift", "--workers", "1",
    )  # fmt: skip
    out = _cli(arborist_server, "ingest", str(folder), "--name", SEQUENCE)
    match = re.search(r"\(id (\d+)\)", out)
    assert match, out
    _cli(arborist_server, "fuse", SEQUENCE, "--max-range-m", "6", "--voxel-m", "0.03")
    _cli(arborist_server, "cluster", SEQUENCE)
    return int(match.group(1))


def login(page: Page) -> None:
    response = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert response.ok, response.text()


def clusters(page: Page, sequence_id: int) -> dict[int, dict[str, Any]]:
    response = page.request.get(f"/api/sequences/{sequence_id}/clusters")
    assert response.ok, response.text()
    return {c["id"]: c for c in response.json()["data"]}


def wait_for(check: Callable[[], Any], what: str, timeout_s: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}", pytrace=False)
        time.sleep(0.25)


def selected_cluster(page: Page) -> int | None:
    value = page.get_by_label("Cluster", exact=True).input_value()
    head = value.split(" ", 1)[0]
    return int(head[1:]) if head.startswith("#") and head[1:].isdigit() else None


HIDE_DOM = "body * { visibility: hidden !important; } canvas { visibility: visible !important; }"


def canvas_pixels(page: Page) -> np.ndarray:
    """What the 3-D view's canvas shows (RGB), with every DOM overlay (GUI, toasts) hidden."""
    from PIL import Image

    style = page.add_style_tag(content=HIDE_DOM)
    try:
        shot = page.screenshot()
    finally:
        style.evaluate("node => node.remove()")
    return np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).astype(np.int16)


def colourful_pixels(page: Page) -> int:
    """Canvas pixels with a clearly saturated colour: points coloured by status, boxes, trajectory."""
    rgb = canvas_pixels(page)
    return int(np.count_nonzero(rgb.max(axis=2) - rgb.min(axis=2) > 60))


def free_points_box(server: Server, sequence_id: int) -> tuple[float, ...]:
    """A 1 x 1 m box (world) around the densest spot of free non-ground points of the latest run."""
    from sqlmodel import Session, col, select

    from app.db.engine import make_engine
    from app.models import ClusterSet, Sequence
    from app.services.storage import current_labels_key, sequence_store
    from app.settings import Settings
    from pipeline.io.layout import MAP_POINTS_KEY, clusterset_ground_key

    settings = Settings(data_dir=server.data_dir)
    engine = make_engine(settings.resolved_database_url)
    try:
        with Session(engine) as session:
            sequence = session.get(Sequence, sequence_id)
            run = session.exec(
                select(ClusterSet)
                .where(ClusterSet.sequence_id == sequence_id)
                .order_by(col(ClusterSet.id).desc())
            ).first()
            assert sequence is not None and run is not None and run.id is not None
            store = sequence_store(server.data_dir, sequence)
            points = np.asarray(store.read(MAP_POINTS_KEY), dtype=np.float64)
            labels = np.asarray(store.read(current_labels_key(run)))
            ground = np.asarray(store.read(clusterset_ground_key(run.id)), dtype=bool)
    finally:
        engine.dispose()
    free = points[(labels < 0) & ~ground]
    assert len(free) >= 50, f"only {len(free)} free non-ground points to draw a tree from"
    cells = np.floor(free[:, :2]).astype(np.int64)
    keys, counts = np.unique(cells, axis=0, return_counts=True)
    cx, cy = keys[int(np.argmax(counts))] + 0.5
    inside = free[(np.abs(free[:, 0] - cx) <= 0.5) & (np.abs(free[:, 1] - cy) <= 0.5)]
    z_lo, z_hi = float(inside[:, 2].min()), float(inside[:, 2].max())
    return (float(cx), float(cy), (z_lo + z_hi) / 2, 1.0, 1.0, max(0.2, z_hi - z_lo + 0.1))


def test_review_view_needs_a_login(page: Page, clustered_sequence: int) -> None:
    page.goto(f"/sequences/{clustered_sequence}/review")
    page.wait_for_url(re.compile(r"/login\?next="))
    assert f"next=/sequences/{clustered_sequence}/review" in page.url


def test_review_in_the_browser(
    page: Page, page_errors: list[str], arborist_server: Server, clustered_sequence: int
) -> None:
    sid = clustered_sequence
    login(page)
    before = clusters(page, sid)
    proposed = sorted(i for i, c in before.items() if c["status"] == "proposed")
    others = sorted(i for i, c in before.items() if c["status"] in ("proposed", "candidate"))
    assert proposed and len(others) >= 2, f"need clusters to review: {before}"

    # The dashboard links to the view and shows the counts.
    page.goto("/")
    row = page.locator(f'#sequences-table tr[data-sequence-id="{sid}"]')
    expect(row.locator("a[data-action=review]")).to_have_attribute(
        "href", f"/sequences/{sid}/review"
    )
    expect(row.locator(".review-counts")).to_have_text(
        f"0 reviewed · {len(proposed)} remaining", timeout=10_000
    )
    served = page.request.get(f"/sequences/{sid}/review")
    assert served.ok, f"{served.status} {served.text()[:300]}\n{arborist_server.log_tail()}"
    row.locator("a[data-action=review]").click()
    page.wait_for_url(re.compile(rf"/sequences/{sid}/review$"))

    # viser's GUI arrives over the proxied websocket; then the scene is drawn.
    expect(page.get_by_role("button", name="Accept", exact=True)).to_be_visible(
        timeout=SCENE_TIMEOUT_MS
    )
    expect(page.locator("#arborist-review-keys")).to_be_visible()
    wait_for(lambda: colourful_pixels(page) > 500, "coloured points in the view", 90)

    # Keyboard: "?" shows the help; n selects the first unreviewed cluster, a accepts it.
    page.locator("body").press("?")
    expect(page.locator("#review-keys-help")).to_be_visible()
    page.keyboard.press("Escape")
    expect(page.locator("#review-keys-help")).to_be_hidden()
    page.keyboard.press("n")
    first = wait_for(lambda: selected_cluster(page), "a selected cluster after 'n'")
    assert first in proposed
    page.keyboard.press("a")
    wait_for(
        lambda: clusters(page, sid)[first]["status"] == "accepted", f"cluster {first} accepted"
    )

    # The Delete button, on a cluster picked in the dropdown.
    victim = next(i for i in others if i != first)
    page.get_by_label("Cluster", exact=True).click()
    page.get_by_role("option", name=re.compile(rf"^#{victim} ")).click()
    wait_for(lambda: selected_cluster(page) == victim, f"cluster {victim} selected")
    page.get_by_role("button", name="Delete", exact=True).click()
    wait_for(
        lambda: clusters(page, sid)[victim]["status"] == "deleted", f"cluster {victim} deleted"
    )

    # Draw a missed tree: Draw box, type the box, Add tree from box.
    box = free_points_box(arborist_server, sid)
    page.get_by_role("button", name="Draw box", exact=True).click()
    labels = ("Box x", "Box y", "Box z", "Box dx", "Box dy", "Box dz")
    for label, value in zip(labels, box, strict=True):
        field = page.get_by_label(label, exact=True)
        field.fill(f"{value:.3f}")
        field.press("Enter")
    expect(page.get_by_label("Box dz", exact=True)).to_have_value(re.compile(r"^\d"))
    page.wait_for_timeout(500)  # the last input's update reaches the server
    page.get_by_role("button", name="Add tree from box", exact=True).click()
    drawn = wait_for(
        lambda: [c for i, c in clusters(page, sid).items() if i not in before],
        "a new cluster from the box",
    )
    assert len(drawn) == 1
    assert drawn[0]["status"] == "accepted" and drawn[0]["point_count"] > 0
    assert abs(drawn[0]["box"]["cx"] - box[0]) < 0.6 and abs(drawn[0]["box"]["cy"] - box[1]) < 0.6

    progress = page.request.get(f"/api/sequences/{sid}/review/progress").json()
    assert progress["accepted"] >= 2 and progress["deleted"] >= 1
    page.screenshot(path=SCREENSHOT)
    rgb = canvas_pixels(page)
    assert float(rgb.std()) > 5.0, "the rendered view is blank"
    assert colourful_pixels(page) > 500
    assert page_errors == []
