"""Download of an export from the dashboard's Datasets list in a real browser (see conftest.py)."""

from __future__ import annotations

import re
import tarfile
from pathlib import Path

import pytest

from app.db.engine import make_engine
from tests.browser.conftest import LEAD_NAME, LEAD_PASSWORD, Server, require_browser

require_browser()

from playwright.sync_api import Page, expect  # noqa: E402
from sqlmodel import Session  # noqa: E402

from app.models import Dataset  # noqa: E402

pytestmark = pytest.mark.browser

NAME = "browser-download"
FILES = {
    "manifest.json": b'{"frames": 1}\n',
    "ImageSets/train.txt": b"000000\n",
    "training/label_2/000000.txt": b"Tree 0.00 0 0 0 0 0 0 1.0 0.3 0.3 1 2 3 0\n",
    "training/velodyne/000000.bin": bytes(range(256)) * 40,
}


def _register_export(server: Server) -> Path:
    """An export folder inside the server's data dir, registered as a dataset."""
    folder = server.data_dir / "exports" / NAME
    if not folder.exists():
        for relative, data in FILES.items():
            path = folder / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        engine = make_engine(server.database_url)
        with Session(engine) as session:
            session.add(Dataset(name=NAME, path=f"exports/{NAME}", frame_count=1, label_count=1))
            session.commit()
        engine.dispose()
    return folder


def _login(page: Page) -> None:
    response = page.request.post(
        "/api/auth/login", data={"username": LEAD_NAME, "password": LEAD_PASSWORD}
    )
    assert response.ok, response.text()


def test_lead_clicks_download_and_gets_the_export_folder(
    page: Page, arborist_server: Server, page_errors: list[str], tmp_path: Path
) -> None:
    folder = _register_export(arborist_server)
    _login(page)
    page.goto("/")
    row = page.locator("#datasets-table tbody tr", has_text=NAME)
    expect(row).to_have_count(1)
    link = row.locator("a[data-action=download]")
    expect(link).to_have_text("Download .tar")
    with page.expect_download() as info:
        link.click()
    download = info.value
    assert download.suggested_filename == f"{NAME}.tar"
    saved = tmp_path / download.suggested_filename
    download.save_as(saved)

    with tarfile.open(saved, mode="r:") as tar:
        members = {m.name: m for m in tar.getmembers()}
        on_disk = {NAME: folder, **{f"{NAME}/{p.relative_to(folder).as_posix()}": p
                                    for p in folder.rglob("*")}}  # fmt: skip
        assert set(members) == set(on_disk)
        for name, path in on_disk.items():
            if path.is_dir():
                assert members[name].isdir(), name
                continue
            handle = tar.extractfile(members[name])
            assert handle is not None, name
            assert handle.read() == path.read_bytes(), name
    assert page_errors == []


def test_annotator_sees_the_list_but_no_download_link(
    page: Page, arborist_server: Server, page_errors: list[str]
) -> None:
    _register_export(arborist_server)
    _login(page)
    me = page.request.get("/api/auth/me").json()
    page.route(
        re.compile(r".*/api/auth/me$"),
        lambda route: route.fulfill(json={**me, "role": "annotator"}),
    )
    page.goto("/")
    row = page.locator("#datasets-table tbody tr", has_text=NAME)
    expect(row).to_have_count(1)
    expect(row).to_contain_text("Leads download")
    expect(row.locator("a[data-action=download]")).to_have_count(0)
    assert page_errors == []
