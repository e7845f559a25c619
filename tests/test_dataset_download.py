"""``GET /api/datasets/{id}/download``: the export folder as a streamed tar, leads and admins only."""

from __future__ import annotations

import io
import os
import tarfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db.engine import session_scope
from app.models import Dataset, Role, User
from app.runtime import Runtime
from app.services import dataset_archive
from app.services.errors import Conflict, NotFound
from tests.conftest import bearer

FILES = {
    "manifest.json": b'{"frames": 2}\n',
    "ImageSets/train.txt": b"000000\n000001\n",
    "training/label_2/000000.txt": b"Tree 0.00 0 0 0 0 0 0 12.0 0.3 0.3 1 2 3 0\n",
    "training/velodyne/000000.bin": bytes(range(256)) * 9 + b"tail",  # 2308 bytes: 5 blocks
    "training/velodyne/000001.bin": b"",
}


def _write_export(folder: Path) -> None:
    for relative, data in FILES.items():
        path = folder / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    (folder / "training" / "calib").mkdir(parents=True)  # an empty folder travels too


def _dataset(client: TestClient, name: str = "kitti-a") -> tuple[int, Path]:
    """A dataset row whose export folder (relative to the data dir, as exports record it) holds
    :data:`FILES`."""
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    folder = runtime.settings.exports_dir / name
    _write_export(folder)
    with session_scope(runtime.engine) as s:
        row = Dataset(name=name, path=f"exports/{name}", frame_count=2, label_count=1)
        s.add(row)
        s.commit()
        s.refresh(row)
        assert row.id is not None
        return row.id, folder


def _read_tar(body: bytes) -> dict[str, bytes | None]:
    """Member name -> bytes (None for a directory)."""
    found: dict[str, bytes | None] = {}
    with tarfile.open(fileobj=io.BytesIO(body), mode="r:") as tar:
        for info in tar.getmembers():
            assert info.isdir() or info.isfile(), info.name
            handle = tar.extractfile(info) if info.isfile() else None
            found[info.name] = handle.read() if handle is not None else None
    return found


def test_lead_downloads_the_folder_member_for_member(
    client: TestClient, users: dict[Role, User]
) -> None:
    dataset_id, folder = _dataset(client)
    response = client.get(f"/api/datasets/{dataset_id}/download", headers=bearer(client, "lead"))
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/x-tar"
    assert response.headers["content-disposition"] == 'attachment; filename="kitti-a.tar"'
    assert int(response.headers["content-length"]) == len(response.content)
    members = _read_tar(response.content)
    on_disk: dict[str, bytes | None] = {"kitti-a": None}
    for path in sorted(folder.rglob("*")):
        name = "kitti-a/" + path.relative_to(folder).as_posix()
        on_disk[name] = None if path.is_dir() else path.read_bytes()
    assert members == on_disk
    assert members["kitti-a/training/velodyne/000000.bin"] == FILES["training/velodyne/000000.bin"]
    assert "kitti-a/training/calib" in members


def test_admin_may_download_annotator_and_viewer_may_not(
    client: TestClient, users: dict[Role, User]
) -> None:
    dataset_id, _ = _dataset(client)
    url = f"/api/datasets/{dataset_id}/download"
    assert client.get(url, headers=bearer(client, "admin")).status_code == 200
    for role in ("annotator", "viewer"):
        response = client.get(url, headers=bearer(client, role))
        assert response.status_code == 403, role
        assert "kitti-a" not in response.text


def test_session_cookie_works_like_the_other_routes(
    client: TestClient, users: dict[Role, User]
) -> None:
    dataset_id, _ = _dataset(client)
    login = client.post(
        "/api/auth/login", json={"username": "lead", "password": "correct-horse-battery"}
    )
    assert login.status_code == 200
    assert client.cookies.get("arborist_session")
    response = client.get(f"/api/datasets/{dataset_id}/download")
    assert response.status_code == 200
    assert "kitti-a/manifest.json" in _read_tar(response.content)


def test_deleted_export_is_a_clear_404(client: TestClient, users: dict[Role, User]) -> None:
    dataset_id, folder = _dataset(client)
    for path in sorted(folder.rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    folder.rmdir()
    headers = bearer(client, "lead")
    response = client.get(f"/api/datasets/{dataset_id}/download", headers=headers)
    assert response.status_code == 404
    assert response.json()["detail"] == (
        "the export folder of dataset 'kitti-a' (exports/kitti-a) is gone: it was deleted from "
        "disk; export the dataset again"
    )
    missing = client.get(f"/api/datasets/{dataset_id + 1}/download", headers=headers)
    assert missing.status_code == 404
    assert missing.json()["detail"] == f"dataset {dataset_id + 1} not found"


def test_a_symlink_in_the_export_refuses_the_download(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    dataset_id, folder = _dataset(client)
    secret = tmp_path / "secret.txt"
    secret.write_text("do not send")
    (folder / "training" / "leak.txt").symlink_to(secret)
    response = client.get(f"/api/datasets/{dataset_id}/download", headers=bearer(client, "lead"))
    assert response.status_code == 409
    assert response.json()["detail"] == (
        "the export folder kitti-a holds 'training/leak.txt', which is a symbolic link; "
        "refusing to archive it"
    )
    assert "do not send" not in response.text


def test_an_export_folder_that_is_a_symlink_is_refused(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    elsewhere = tmp_path / "elsewhere"
    _write_export(elsewhere)
    runtime.settings.exports_dir.mkdir(parents=True, exist_ok=True)
    (runtime.settings.exports_dir / "linked").symlink_to(elsewhere, target_is_directory=True)
    with session_scope(runtime.engine) as s:
        row = Dataset(name="linked", path="exports/linked")
        s.add(row)
        s.commit()
        s.refresh(row)
        dataset_id = row.id
    response = client.get(f"/api/datasets/{dataset_id}/download", headers=bearer(client, "lead"))
    assert response.status_code == 409
    assert response.json()["detail"] == "the export folder of dataset 'linked' is a symbolic link"


def test_a_recorded_path_outside_the_data_folders_is_refused(tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    _write_export(outside)
    row = Dataset(name="outside", path=str(outside))
    data_dir = tmp_path / "data"
    with pytest.raises(Conflict, match="lies outside the data folders"):
        dataset_archive.plan_archive(row, data_dir=data_dir, export_roots=[data_dir / "exports"])
    archive = dataset_archive.plan_archive(row, data_dir=data_dir, export_roots=[tmp_path])
    assert archive.folder == outside.resolve()


def _plan(tmp_path: Path) -> dataset_archive.DatasetArchive:
    folder = tmp_path / "exports" / "toy"
    _write_export(folder)
    row = Dataset(name="toy", path="exports/toy")
    return dataset_archive.plan_archive(row, data_dir=tmp_path, export_roots=[])


def test_chunks_are_bounded_and_add_up_to_the_planned_size(tmp_path: Path) -> None:
    archive = _plan(tmp_path)
    assert [m.relative for m in archive.members] == [
        "",
        "ImageSets",
        "ImageSets/train.txt",
        "manifest.json",
        "training",
        "training/calib",
        "training/label_2",
        "training/label_2/000000.txt",
        "training/velodyne",
        "training/velodyne/000000.bin",
        "training/velodyne/000001.bin",
    ]
    chunks = list(archive.chunks(chunk_bytes=100))
    # file contents come in pieces of at most 100 bytes; headers and padding are a few blocks
    assert max(len(c) for c in chunks) <= 3 * tarfile.BLOCKSIZE
    big = FILES["training/velodyne/000000.bin"]
    assert sum(1 for c in chunks if c and c in big and len(c) == 100) == len(big) // 100
    body = b"".join(chunks)
    assert len(body) == archive.size_bytes
    assert body == b"".join(archive.chunks())  # the same bytes whatever the chunk size
    assert _read_tar(body)["toy/training/velodyne/000000.bin"] == big
    with pytest.raises(ValueError, match="chunk_bytes must be at least 1"):
        next(archive.chunks(chunk_bytes=0))


def test_a_file_changed_after_planning_stops_the_stream(tmp_path: Path) -> None:
    archive = _plan(tmp_path)
    (archive.folder / "manifest.json").write_bytes(b"{}")
    with pytest.raises(Conflict, match=r"manifest\.json: changed while the archive was being sent"):
        b"".join(archive.chunks())


def test_a_file_swapped_for_a_link_after_planning_is_not_followed(tmp_path: Path) -> None:
    archive = _plan(tmp_path)
    target = archive.folder / "manifest.json"
    secret = tmp_path / "secret"
    secret.write_bytes(FILES["manifest.json"])  # same size: only O_NOFOLLOW stops it
    os.unlink(target)
    target.symlink_to(secret)
    with pytest.raises(Conflict, match=r"manifest\.json: cannot be read any more"):
        b"".join(archive.chunks())


def test_missing_folder_is_not_found(tmp_path: Path) -> None:
    row = Dataset(name="gone", path="exports/gone")
    with pytest.raises(NotFound, match="is gone: it was deleted from disk"):
        dataset_archive.plan_archive(row, data_dir=tmp_path, export_roots=[])
