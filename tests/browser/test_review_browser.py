"""The 3-D review view in a real browser, through the app's proxy, against a real ``arborist serve``.

The sequence: a tiny simulated walk (two 64 x 36 frames, so that it ingests) whose provided
``map.ply`` is a small synthetic plot with an exactly known answer (64,000 points: a noisy ground, four
trunk cylinders that clustering proposes as trees, and a sparse scatter of free points, too sparse for
DBSCAN, where a "missed tree" can be drawn), taken through ``arborist ingest``, ``fuse --provided`` and
``cluster`` into the session's server. (A simulated forest map is not used: which of its clusters are
proposed depends on the clustering's trunk checks, which keep improving.)

The test signs in, follows the dashboard's Review link, waits for viser's GUI and a drawn scene
(Chromium renders WebGL in software here), accepts one cluster with the keyboard (n, a), deletes one
with the GUI button after picking it in the dropdown, draws a tree with "Draw box", the Box inputs (metres) and
"Add tree from box", and checks each change in the REST API, and that the canvas is not blank.
"""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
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

from playwright.sync_api import Locator, Page, expect  # noqa: E402

pytestmark = pytest.mark.browser

SEQUENCE = "review-plot"
SCREENSHOT = "/tmp/arborist-review.png"
LAST_SCREENSHOT = "/tmp/arborist-review-last.png"
SCENE_TIMEOUT_MS = 120_000  # software WebGL on a shared 2-core machine
COMMAND_TIMEOUT_S = 300


def _cli(server: Server, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=REPO_ROOT,
        env=_server_env(server.data_dir, server.database_url),
        capture_output=True,
        text=True,
        timeout=COMMAND_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


#: Where the synthetic plot's free points are (world, metres): the box to draw.
SCATTER_BOX = (0.0, 0.0, 1.75, 1.2, 1.2, 1.7)
TRUNKS_XY = ((-4.0, -4.0), (4.0, -4.0), (-4.0, 4.0), (4.0, 4.0))


def synthetic_plot(path: Path) -> None:
    """Write the plot as binary PLY: ground, four trunks and a sparse scatter (see the docstring)."""
    rng = np.random.default_rng(7)
    xy = rng.uniform(-10, 10, size=(40_000, 2))
    parts = [np.column_stack([xy, rng.normal(0, 0.01, len(xy))])]
    for cx, cy in TRUNKS_XY:
        angle, z = rng.uniform(0, 2 * np.pi, 5_980), rng.uniform(0, 4.0, 5_980)
        radius = 0.15 + rng.normal(0, 0.003, len(z))
        parts.append(np.column_stack([cx + radius * np.cos(angle), cy + radius * np.sin(angle), z]))
    centre, size = np.array(SCATTER_BOX[:3]), np.array(SCATTER_BOX[3:])
    parts.append(rng.uniform(-1, 1, size=(80, 3)) * (size / 2 - 0.1) + centre)
    points = np.concatenate(parts).astype("<f4")
    rgb = np.tile(np.array([[90, 110, 70]], dtype=np.uint8), (len(points), 1))
    row = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])  # fmt: skip
    table = np.empty(len(points), dtype=row)
    for i, axis in enumerate("xyz"):
        table[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        table[channel] = rgb[:, i]
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path.write_bytes(header.encode("ascii") + table.tobytes())


@pytest.fixture(scope="module")
def clustered_sequence(arborist_server: Server, tmp_path_factory: pytest.TempPathFactory) -> int:
    """The id of the synthetic plot's sequence, clustered once, in the server's data dir."""
    folder = tmp_path_factory.mktemp("review-sim") / "plot"
    _cli(
        arborist_server, "simulate", str(folder), "--seed", "4", "--frames", "16", "--stride", "8",
        "--width", "64", "--height", "36", "--no-drift", "--workers", "1",
    )  # fmt: skip
    synthetic_plot(folder / "map.ply")
    out = _cli(arborist_server, "ingest", str(folder), "--name", SEQUENCE)
    match = re.search(r"\(id (\d+)\)", out)
    assert match, out
    _cli(arborist_server, "fuse", SEQUENCE, "--provided")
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


LABELLED_ID = """label => {
  const node = [...document.querySelectorAll("label")].find((l) => l.textContent.trim() === label);
  return node && document.getElementById(node.htmlFor) ? node.htmlFor : null;
}"""


def labelled(page: Page, label: str) -> Locator:
    """The viser input whose <label> reads ``label`` (found by its id, not the accessibility tree)."""
    element_id = wait_for(lambda: page.evaluate(LABELLED_ID, label), f"the {label!r} input", 30)
    return page.locator(f'[id="{element_id}"]')


def selected_cluster(page: Page) -> int | None:
    """The cluster id shown in the "Cluster" dropdown ("#12 proposed 345 pts"), or None."""
    head = labelled(page, "Cluster").input_value().split(" ", 1)[0]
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


def test_review_view_needs_a_login(page: Page, clustered_sequence: int) -> None:
    page.goto(f"/sequences/{clustered_sequence}/review")
    page.wait_for_url(re.compile(r"/login\?next="))
    assert f"next=/sequences/{clustered_sequence}/review" in page.url


@pytest.fixture
def last_screenshot(page: Page) -> Iterator[None]:
    """The page as the test left it, passed or failed (LAST_SCREENSHOT), to see what went wrong."""
    yield
    with contextlib.suppress(Exception):
        page.screenshot(path=LAST_SCREENSHOT)


def test_review_in_the_browser(
    page: Page,
    page_errors: list[str],
    arborist_server: Server,
    clustered_sequence: int,
    last_screenshot: None,
) -> None:
    sid = clustered_sequence
    # Software WebGL: the page's main thread can stall for seconds (shader compiles for a new kind of
    # object, such as the draw box's gizmo, on 2 shared cores), so actions get a longer timeout.
    page.set_default_timeout(60_000)
    login(page)
    before = clusters(page, sid)
    proposed = sorted(i for i, c in before.items() if c["status"] == "proposed")
    assert len(proposed) == len(TRUNKS_XY), f"the four trunks should be proposed: {before}"

    # The dashboard links to the view and shows the counts.
    page.goto("/")
    row = page.locator(f'#sequences-table tr[data-sequence-id="{sid}"]')
    expect(row.locator("a[data-action=review]")).to_have_attribute(
        "href", f"/sequences/{sid}/review"
    )
    n = len(proposed)  # the one count, as the review panel and the demo say it
    expect(row.locator(".review-counts")).to_have_text(
        re.compile(rf"^{n} of {n} clusters not reviewed"), timeout=10_000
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
    victim = next(i for i in proposed if i != first)
    labelled(page, "Cluster").click()
    page.get_by_role("option", name=re.compile(rf"^#{victim} ")).click()
    wait_for(lambda: selected_cluster(page) == victim, f"cluster {victim} selected")
    page.get_by_role("button", name="Delete", exact=True).click()
    wait_for(
        lambda: clusters(page, sid)[victim]["status"] == "deleted", f"cluster {victim} deleted"
    )

    # Draw a missed tree: Draw box, type the box, Add tree from box.
    box = SCATTER_BOX
    page.get_by_role("button", name="Draw box", exact=True).click()
    labels = ("Box x (m)", "Box y (m)", "Box z (m)", "Box dx (m)", "Box dy (m)", "Box dz (m)")
    # Keys typed into an input are text, not shortcuts: "d" in Box x deletes nothing.
    labelled(page, "Box x (m)").press("d")
    page.wait_for_timeout(1500)
    assert clusters(page, sid)[first]["status"] == "accepted"
    # One field at a time, each given time to reach the server: the hub echoes the whole box back to
    # all six inputs after each change, and two changes handled at once can revert one of them.
    for _attempt in range(3):
        for label, value in zip(labels, box, strict=True):
            field = labelled(page, label)
            if abs(float(field.input_value() or "nan") - value) < 1e-3:
                continue
            field.fill(f"{value:.3f}")
            field.press("Enter")  # viser sends a number input's value on Enter or blur
            page.wait_for_timeout(700)
        page.wait_for_timeout(1000)
        shown = [float(labelled(page, label).input_value() or "nan") for label in labels]
        if shown == pytest.approx(list(box), abs=1e-3):
            break
    page.get_by_role("button", name="Add tree from box", exact=True).click()
    drawn = wait_for(
        lambda: [c for i, c in clusters(page, sid).items() if i not in before],
        "a new cluster from the box",
    )
    assert len(drawn) == 1
    assert drawn[0]["status"] == "accepted"
    assert drawn[0]["point_count"] == 80, drawn[0]  # exactly the scatter: no ground, no trunk
    drawn_box = [drawn[0]["box"][k] for k in ("cx", "cy", "cz", "dx", "dy", "dz")]
    assert drawn_box == pytest.approx(list(box), abs=0.01), "the Box inputs reach the server"

    progress = page.request.get(f"/api/sequences/{sid}/review/progress").json()
    assert (progress["accepted"], progress["deleted"]) == (2, 1), progress
    assert (progress["reviewed"], progress["remaining"]) == (3, len(TRUNKS_XY) - 2), progress
    page.screenshot(path=SCREENSHOT)
    rgb = canvas_pixels(page)
    assert float(rgb.std()) > 5.0, "the rendered view is blank"
    assert colourful_pixels(page) > 500
    assert page_errors == []
