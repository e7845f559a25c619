"""Models and Evaluations pages in a real browser: training -> live curves -> the model; a
report's plots and tables."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.db.engine import make_engine
from tests.browser.conftest import LEAD_NAME, LEAD_PASSWORD, Server, require_browser
from tests.test_model_runs import tiny_export

require_browser()

from playwright.sync_api import Page, expect  # noqa: E402
from sqlmodel import Session  # noqa: E402

from app.models import Dataset  # noqa: E402

pytestmark = pytest.mark.browser


def _register_export(server: Server) -> str:
    """A tiny KITTI export inside the server's data dir, registered as a dataset."""
    export = tiny_export(server.data_dir / "exports", "browser-tiny")
    engine = make_engine(server.database_url)
    with Session(engine) as session:
        session.add(
            Dataset(
                name="browser-tiny",
                path=str(export.relative_to(server.data_dir)),
                frame_count=3,
                label_count=9,
            )
        )
        session.commit()
    engine.dispose()
    return "browser-tiny"


@pytest.mark.slow
def test_launch_training_watch_curves_then_model_page(
    page: Page, arborist_server: Server, page_errors: list[str]
) -> None:
    dataset = _register_export(arborist_server)
    login = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert login.ok, login.text()
    page.goto("/")
    page.click("nav >> text=Models")
    expect(page).to_have_title("Models · Arborist")
    expect(page.locator("#train-panel")).to_be_visible()
    page.fill("#train-name", "browser-bev")
    page.select_option("#train-datasets", dataset)
    page.fill("#train-epochs", "2")
    page.select_option("#train-device", "cpu")
    page.click("#train-submit")
    # The first launch imports torch in the server (device and config checks): allow for it.
    expect(page.locator("#train-ok")).to_contain_text(
        "Training browser-bev queued as job", timeout=60_000
    )

    row = page.locator("#models-table tbody tr", has_text="browser-bev")
    expect(row).to_have_count(1)
    page.click("#models-table >> text=browser-bev")
    detail = page.locator("#detail")
    expect(detail).to_be_visible()
    # The curves are drawn while it trains: the first epoch's points appear before the end.
    expect(page.locator("#curves polyline[data-series='val_loss']")).to_have_count(
        1, timeout=240_000
    )
    expect(detail).to_have_attribute("data-status", "ready", timeout=240_000)
    expect(page.locator("#curves")).to_have_attribute("data-epochs", "2")
    expect(page.locator("#epochs-table tbody tr")).to_have_count(2)
    expect(row.locator("td").nth(2)).to_have_text("ready")
    expect(row.locator("td").nth(3)).to_have_text("2")
    expect(row.locator("td").nth(7)).to_have_text("cpu")
    expect(page.locator("#detail-download")).to_be_visible()
    expect(page.locator("#detect-form")).to_be_visible()
    download = page.request.get(page.locator("#detail-download").get_attribute("href") or "")
    assert download.ok and len(download.body()) > 0
    assert page_errors == []


@pytest.mark.slow
def test_evaluation_page_shows_the_report_plots_and_tables(
    page: Page, arborist_server: Server, page_errors: list[str], tmp_path: Path
) -> None:
    from app.db.engine import session_scope
    from app.runtime import Runtime
    from app.services import detection, evaluation, ingest
    from app.settings import Settings
    from pipeline.sim import generate_sequence
    from tests.support.pipeline import SMALL_SIM

    source = tmp_path / "sim"
    generate_sequence(source, SMALL_SIM)
    runtime = Runtime.open(
        Settings(data_dir=arborist_server.data_dir, database_url=arborist_server.database_url)
    )
    try:
        with session_scope(runtime.engine) as session:
            sequence = ingest.ingest_sequence(
                session, sequences_dir=runtime.settings.sequences_dir,
                data_dir=arborist_server.data_dir, path=source, name="eval-walk", actor_id=None,
            )  # fmt: skip
            detection.detect(
                session, data_dir=arborist_server.data_dir, sequence_id=sequence.id or 0,
                model="baseline", baseline=detection.BaselineParams(min_cluster_points=300),
                actor_id=None,
            )  # fmt: skip
            report = evaluation.evaluate(
                session, data_dir=arborist_server.data_dir, sequence_id=sequence.id or 0,
                models=["baseline"], track=True, actor_id=None,
            )  # fmt: skip
            report_id = report.id
    finally:
        runtime.close()

    login = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert login.ok, login.text()
    page.goto("/")
    page.click("nav >> text=Evaluations")
    expect(page).to_have_title("Evaluations · Arborist")
    page.click(f"#evals-table >> text=#{report_id}")
    expect(page.locator("#report")).to_have_attribute("data-evaluation-id", str(report_id))
    images = page.locator("#report-plots img")
    expect(images).to_have_count(3)
    for k in range(3):
        image = images.nth(k)
        expect(image).to_be_visible()
        page.wait_for_function(
            "img => img.complete && img.naturalWidth > 100", arg=image.element_handle()
        )
    totals = page.locator("#totals-table tbody tr")
    expect(totals).to_have_count(2)
    expect(totals.nth(0).locator("td").nth(0)).to_have_text("baseline")
    expect(totals.nth(1).locator("td").nth(0)).to_have_text("tracker (baseline)")
    expect(page.locator("#bins-table tbody tr").first).to_be_visible()
    assert page_errors == []
