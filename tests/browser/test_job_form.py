"""The typed job form and job results in a real browser against a real ``arborist serve``.

A lead picks a kind by its description, fills generated fields, sees the server's 422 problem at
the offending field, keeps the chosen sequence across kinds and JSON edits, and launches a job.
The results test mocks ``/api/jobs`` to show summaries, warnings and progress messages.
"""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

from tests.browser.conftest import LEAD_NAME, LEAD_PASSWORD, require_browser

require_browser()  # skip the module without Chromium (fail under CI)

from playwright.sync_api import Page, Route, expect  # noqa: E402

pytestmark = pytest.mark.browser

FINAL = re.compile(r"^(succeeded|failed)$")
CLUSTER_LABEL = "Remove the ground and cluster the map into tree candidates (new run)"


def login(page: Page) -> None:
    response = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert response.ok, response.text()


def job_count(page: Page) -> int:
    response = page.request.get("/api/jobs?limit=1000")
    assert response.ok, response.text()
    return int(response.json()["count"])


def params_json(page: Page) -> Any:
    return json.loads(page.input_value("#launch-params"))


def test_lead_launches_a_job_through_the_typed_form(page: Page, page_errors: list[str]) -> None:
    login(page)
    created = page.request.post("/api/sequences", data={"name": "form-plot", "source": "test"})
    assert created.status == 201, created.text()
    seq_id = created.json()["id"]
    page.goto("/")

    # Kinds are chosen by their description; the internal name stays the value.
    option = page.locator("#launch-kind option[value='map.cluster']")
    expect(option).to_have_text(CLUSTER_LABEL)
    page.select_option("#launch-kind", label=CLUSTER_LABEL)

    # Fields from the schema: a fieldset per group, units from the name, ranges and defaults.
    group = page.locator("fieldset#jf-cluster")
    expect(group.locator("legend")).to_have_text("Cluster")
    eps = page.locator("#jf-cluster--eps_m")
    expect(page.locator("label[for='jf-cluster--eps_m']")).to_have_text("Eps (m)")
    expect(eps).to_have_attribute("type", "number")
    expect(eps).to_have_attribute("max", "2")
    expect(eps).to_have_attribute("step", "any")
    expect(eps).to_have_attribute("placeholder", "0.1")
    expect(page.locator("#jf-cluster--eps_m-help")).to_have_text("range > 0, ≤ 2 · default 0.1")
    expect(page.locator("#jf-cluster--min_samples")).to_have_attribute("step", "1")
    ground = page.locator("#jf-cluster--ground")
    expect(ground.locator("option")).to_have_text(["ransac", "terrain"])
    expect(ground).to_have_value("ransac")
    expect(page.locator("#jf-cluster--trunks")).to_be_checked()
    expect(page.locator("#launch-sequence-field")).to_be_visible()

    # Sequence and a bad value; the advanced view follows the fields.
    page.select_option("#launch-sequence", str(seq_id))
    eps.fill("5")
    page.click("#launch-advanced summary")
    assert params_json(page) == {"sequence_id": seq_id, "cluster": {"eps_m": 5}}

    before = job_count(page)
    page.click("#launch-submit")
    error = page.locator("#jf-cluster--eps_m-error")
    expect(error).to_be_visible()
    expect(error).to_have_text("Input should be less than or equal to 2")
    expect(eps).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#launch-error")).to_contain_text("Check the marked fields.")
    assert job_count(page) == before  # nothing was queued

    # Editing the field clears its error; the JSON drives the fields, and the sequence stays.
    eps.fill("0.3")
    expect(error).to_be_hidden()
    page.fill("#launch-params", '{"cluster": {"eps_m": 0.2, "ground": "terrain"}}')
    expect(eps).to_have_value("0.2")
    expect(ground).to_have_value("terrain")
    expect(page.locator("#launch-sequence")).to_have_value(str(seq_id))
    page.locator("#launch-kind").focus()  # leaving the JSON writes the sequence back into it
    assert params_json(page) == {
        "sequence_id": seq_id,
        "cluster": {"eps_m": 0.2, "ground": "terrain"},
    }
    page.fill("#launch-params", "{")
    expect(page.locator("#launch-json-error")).to_contain_text("not valid JSON")
    expect(eps).to_have_value("0.2")  # fields keep the last valid parameters

    # A group that may be null is off until switched on; groups nest (fuse -> refine).
    page.select_option("#launch-kind", "labels.generate")
    toggle = page.locator("#jf-sparsify-on")
    expect(toggle).not_to_be_checked()
    expect(page.locator("#jf-sparsify--n_lines")).to_be_hidden()
    toggle.check()
    page.fill("#jf-sparsify--n_lines", "64")
    assert params_json(page) == {"sequence_id": seq_id, "sparsify": {"n_lines": 64}}
    toggle.uncheck()
    assert params_json(page) == {"sequence_id": seq_id}
    page.select_option("#launch-kind", "map.fuse")
    expect(page.locator("fieldset#jf-fuse fieldset#jf-fuse--refine legend")).to_have_text("Refine")
    expect(page.locator("#jf-fuse--weighting option")).to_have_text(["uniform", "inverse_variance"])
    page.check("#jf-fuse--refine_poses")
    page.fill("#jf-fuse--refine--iterations", "7")
    assert params_json(page) == {
        "sequence_id": seq_id,
        "fuse": {"refine_poses": True, "refine": {"iterations": 7}},
    }

    # Another kind keeps the chosen sequence; a missing sequence is shown at the sequence field.
    page.select_option("#launch-kind", "storage.verify")
    expect(page.locator("#launch-sequence")).to_have_value(str(seq_id))
    assert params_json(page) == {"sequence_id": seq_id}
    expect(page.locator("#jf-cluster--eps_m")).to_have_count(0)
    page.select_option("#launch-sequence", "")
    page.click("#launch-submit")
    expect(page.locator("#launch-sequence-error")).to_have_text("Field required")
    expect(page.locator("#launch-sequence")).to_have_attribute("aria-invalid", "true")

    page.select_option("#launch-sequence", str(seq_id))
    expect(page.locator("#launch-sequence-error")).to_be_hidden()
    page.click("#launch-submit")
    ok = page.locator("#launch-ok")
    expect(ok).to_contain_text("Check sizes and checksums of every array stored for a sequence")
    job_id = int(re.search(r"#(\d+)", ok.inner_text()).group(1))  # type: ignore[union-attr]
    assert job_count(page) == before + 1
    job = page.request.get(f"/api/jobs/{job_id}").json()
    assert job["kind"] == "storage.verify"
    assert job["params"] == {"sequence_id": seq_id}
    assert job["sequence_id"] == seq_id
    row = page.locator(f'#jobs-table tr[data-job-id="{job_id}"]')
    expect(row).to_be_visible(timeout=5_000)
    expect(row).to_contain_text("sequence form-plot")
    expect(row).to_have_attribute("data-status", FINAL, timeout=20_000)
    assert page_errors == []


def fake_job(job_id: int, status: str, **extra: Any) -> dict[str, Any]:
    job = {
        "id": job_id,
        "kind": "map.cluster",
        "params": {"sequence_id": 1},
        "status": status,
        "progress": 1.0 if status == "succeeded" else 0.3,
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
        "finished_at": "2024-05-01T10:00:09+00:00" if status == "succeeded" else None,
    }
    job.update(extra)
    return job


def test_results_say_what_happened(page: Page, page_errors: list[str]) -> None:
    login(page)
    empty = "0 clusters found: the map has 1,203 non-ground points; check the fusion range"
    jobs = [
        fake_job(804, "running", message="fusing frame 3 of 10"),
        fake_job(803, "running"),
        fake_job(802, "succeeded", message=empty, result={"summary": empty, "clusters": 0}),
        fake_job(801, "succeeded", message="done", result={"summary": "3 proposed, 1 candidates"}),
        fake_job(800, "succeeded", result={"summary": "12 frames", "warning": "2 frames empty"}),
        fake_job(799, "succeeded", result=[1, 2]),  # not an object: nothing to summarise
    ]

    def serve(route: Route) -> None:
        route.fulfill(json={"data": jobs, "count": len(jobs)})

    page.route(re.compile(r".*/api/jobs\?limit=50$"), serve)
    page.goto("/")

    def row(job_id: int) -> Any:
        return page.locator(f'#jobs-table tr[data-job-id="{job_id}"]')

    expect(row(804).locator(".message")).to_have_text("fusing frame 3 of 10")
    expect(row(803).locator(".message")).to_have_text("started; no progress reported yet")
    expect(row(804).locator(".badge")).to_have_text("running")

    zero = row(802)
    expect(zero).to_have_attribute("data-attention", "warning")
    expect(zero).to_have_attribute("data-status", "succeeded")
    expect(zero.locator(".badge")).to_have_text("warning")
    expect(zero.locator(".badge")).to_have_class(re.compile(r"\bbadge-warning\b"))
    expect(zero.locator(".result-summary")).to_have_text(empty)
    expect(zero.locator(".message")).to_be_hidden()  # the same text once, not twice
    amber = zero.locator(".badge").evaluate("(node) => getComputedStyle(node).color")
    green = row(801).locator(".badge").evaluate("(node) => getComputedStyle(node).color")
    assert amber != green

    fine = row(801)
    expect(fine.locator(".badge")).to_have_text("succeeded")
    expect(fine.locator(".result-summary")).to_have_text("3 proposed, 1 candidates")
    expect(fine.locator(".result-warning")).to_be_hidden()
    expect(fine.locator(".message")).to_have_text("done")
    expect(fine.locator(".message")).to_be_visible()
    assert fine.get_attribute("data-attention") is None

    warned = row(800)
    expect(warned.locator(".badge")).to_have_text("warning")
    expect(warned.locator(".result-summary")).to_have_text("12 frames")
    expect(warned.locator(".result-warning")).to_have_text("Warning: 2 frames empty")
    plain = row(799)
    expect(plain.locator(".badge")).to_have_text("succeeded")
    expect(plain.locator(".result-summary")).to_be_hidden()
    assert page_errors == []
