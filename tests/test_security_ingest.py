"""Ingest: symbolic links, echoed contents, NUL bytes, names, size and value limits (issue 15)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.db.engine import session_scope
from app.main import create_app
from app.models import Role
from app.runtime import Runtime
from app.services import ingest as ingest_service
from app.services.errors import InvalidInput
from app.settings import Settings
from pipeline.ingest.limits import IngestLimits
from tests.conftest import bearer, make_user
from tests.support.folders import make_folder

SECRET = 'db_password: "hunter2-SECRET-do-not-echo'


@pytest.fixture
def api(tmp_path: Path) -> Iterator[tuple[TestClient, dict[str, str], Path]]:
    """A client with a small points limit, a lead's headers and the import folder."""
    settings = Settings(
        data_dir=tmp_path / "data",
        executor="serial",
        import_roots=[tmp_path / "incoming"],
        max_points_per_frame=100,
    )
    (tmp_path / "incoming").mkdir()
    with TestClient(create_app(settings, start_worker=False)) as client:
        runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
        with session_scope(runtime.engine) as s:
            make_user(s, "lead", Role.lead)
        yield client, bearer(client, "lead"), tmp_path / "incoming"


def _post(client: TestClient, headers: dict[str, str], path: str, name: str) -> tuple[int, str]:
    response = client.post(
        "/api/sequences/ingest", json={"path": path, "name": name}, headers=headers
    )
    return response.status_code, str(response.json().get("detail"))


def _ingest(runtime: Runtime, session: Session, path: Path, **kwargs: object) -> None:
    ingest_service.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=path,
        name=path.name,
        actor_id=None,
        **kwargs,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("target", ["calibration.yaml", "poses.txt"])
def test_symlink_out_of_the_import_folder_is_refused_without_echo(
    api: tuple[TestClient, dict[str, str], Path], tmp_path: Path, target: str
) -> None:
    client, lead, incoming = api
    src = make_folder(incoming / "rec", frames=2)
    secret = tmp_path / "secret.yaml"
    secret.write_text(SECRET + "\n")
    (src / target).unlink()
    (src / target).symlink_to(secret)
    status, detail = _post(client, lead, str(src), "rec")
    assert status == 422
    assert "symbolic link resolves outside" in detail and target in detail
    assert "hunter2" not in detail


def test_symlink_inside_the_import_folder_is_accepted(
    api: tuple[TestClient, dict[str, str], Path],
) -> None:
    client, lead, incoming = api
    src = make_folder(incoming / "rec", frames=2)
    shared = incoming / "shared"
    shared.mkdir()
    (src / "calibration.yaml").rename(shared / "calibration.yaml")
    (src / "calibration.yaml").symlink_to(shared / "calibration.yaml")
    assert _post(client, lead, str(src), "rec")[0] == 202


def test_cli_ingest_confines_links_to_the_recording(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    src = make_folder(tmp_path / "rec", frames=2)
    (tmp_path / "elsewhere.txt").write_text((src / "poses.txt").read_text())
    (src / "poses.txt").unlink()
    (src / "poses.txt").symlink_to(tmp_path / "elsewhere.txt")
    with pytest.raises(InvalidInput, match=r"poses\.txt: symbolic link resolves outside"):
        _ingest(runtime, session, src)
    assert list(runtime.settings.sequences_dir.iterdir()) == []


def test_linked_folder_inside_is_walked_too(tmp_path: Path) -> None:
    from pipeline.ingest.confine import check_confined

    root = tmp_path / "incoming"
    (root / "rec").mkdir(parents=True)
    (root / "other").mkdir()
    (root / "other" / "leak").symlink_to(tmp_path)
    (root / "rec" / "pointcloud").symlink_to(root / "other")
    with pytest.raises(ValueError, match="leak: symbolic link resolves outside"):
        check_confined(root / "rec", root)
    (root / "other" / "leak").unlink()
    (root / "other" / "loop").symlink_to(root / "rec")  # cycles end
    check_confined(root / "rec", root)


@pytest.mark.parametrize(
    "content",
    [SECRET + "\n", 'fx: "hunter2-SECRET-do-not-echo"\n', "fx: [hunter2-SECRET-do-not-echo]\n"],
)
def test_errors_never_quote_more_than_a_short_token(
    runtime: Runtime, session: Session, tmp_path: Path, content: str
) -> None:
    src = make_folder(tmp_path / "rec", frames=2)
    (src / "calibration.yaml").write_text(content)
    with pytest.raises(InvalidInput) as caught:
        _ingest(runtime, session, src)
    detail = caught.value.detail
    assert "calibration.yaml" in detail
    assert "do-not-echo" not in detail and "\n" not in detail


def test_safe_message_escapes_and_shortens() -> None:
    message = ingest_service.safe_message(ValueError("f: got 'abcdefghijklmnopqrstuvwxyz'\x1b[31m"))
    assert message == "f: got 'abcdefghijklmnop...'\\x1b[31m"
    assert ingest_service.safe_message(ValueError("a\nsecond line")) == "a"


def test_nul_bytes_and_dot_names_are_a_422(api: tuple[TestClient, dict[str, str], Path]) -> None:
    client, lead, incoming = api
    src = make_folder(incoming / "rec", frames=2)
    assert _post(client, lead, str(src) + "\x00x", "rec")[0] == 422
    for name in (".", "..", ".hidden"):
        assert _post(client, lead, str(src), name)[0] == 422
    created = client.post("/api/sequences", json={"name": ".."}, headers=lead)
    assert created.status_code == 422


def test_points_limit_is_checked_from_headers_before_queueing(
    api: tuple[TestClient, dict[str, str], Path],
) -> None:
    client, lead, incoming = api
    src = make_folder(incoming / "rec", frames=2)  # 6 x 8 = 48 points: fine
    assert _post(client, lead, str(src), "rec")[0] == 202
    big = make_folder(incoming / "big", frames=2)
    frame = big / "pointcloud" / "000001.npz"
    # A compression bomb: 3 M points of zeros, a few kB on disk.
    np.savez_compressed(frame, points=np.zeros((3_000_000, 3), np.float32))
    assert frame.stat().st_size < 200_000
    status, detail = _post(client, lead, str(big), "big")
    assert status == 422
    assert "000001.npz: 3000000 points in one frame; at most 100" in detail


def test_recording_bytes_limit(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    src = make_folder(tmp_path / "rec", frames=3)  # 48 points x (12 + 3) bytes per frame
    with pytest.raises(InvalidInput, match="needs 1440 bytes of stored arrays; at most 1000"):
        _ingest(runtime, session, src, limits=IngestLimits(max_recording_bytes=1000))
    assert list(runtime.settings.sequences_dir.iterdir()) == []


@pytest.mark.parametrize("value", [np.inf, -np.inf, 1e30, 2e6])
def test_absurd_coordinates_are_refused(
    runtime: Runtime, session: Session, tmp_path: Path, value: float
) -> None:
    src = make_folder(tmp_path / "rec", frames=2)
    frame = src / "pointcloud" / "000001.npz"
    with np.load(frame) as data:
        arrays = dict(data)
    arrays["points"][2, 3, 1] = value
    np.savez(frame, **arrays)
    with pytest.raises(InvalidInput, match=r"frame 1: .*(infinite|from the camera)"):
        _ingest(runtime, session, src)
    assert list(runtime.settings.sequences_dir.iterdir()) == []


def test_limits_validate_their_parameters() -> None:
    with pytest.raises(ValueError, match="max_points_per_frame"):
        IngestLimits(max_points_per_frame=0)
    with pytest.raises(ValueError, match="max_abs_coordinate_m"):
        IngestLimits(max_abs_coordinate_m=float("nan"))
