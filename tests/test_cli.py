"""The ``arborist`` command line, run as a real process."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text

from app.db.engine import make_engine
from pipeline.mapping.refine import RefineConfig
from tests.conftest import database_url

ROOT = Path(__file__).resolve().parents[1]


def run_cli(
    data_dir: Path, *args: str, stdin: str | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, ARBORIST_DATA_DIR=str(data_dir))
    return subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=ROOT,
        env=env,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_help_lists_the_commands(tmp_path: Path) -> None:
    result = run_cli(tmp_path, "--help")
    assert result.returncode == 0
    for command in ("serve", "worker", "demo", "db", "user", "jobs"):
        assert command in result.stdout


def test_user_add_generated_and_stdin_passwords(tmp_path: Path) -> None:
    generated = run_cli(tmp_path, "user", "add", "alice", "--role", "lead")
    assert generated.returncode == 0, generated.stderr
    assert "created user alice (role lead" in generated.stdout
    password_line = [ln for ln in generated.stdout.splitlines() if ln.startswith("password: ")]
    assert len(password_line) == 1
    assert len(password_line[0].split(": ", 1)[1]) >= 16

    from_stdin = run_cli(
        tmp_path,
        "user",
        "add",
        "bob",
        "--role",
        "viewer",
        "--password-stdin",
        stdin="bobs-password-1\n",
    )
    assert from_stdin.returncode == 0, from_stdin.stderr
    assert "password:" not in from_stdin.stdout

    duplicate = run_cli(tmp_path, "user", "add", "bob", "--password-stdin", stdin="whatever-123\n")
    assert duplicate.returncode == 1
    assert "user 'bob' already exists" in duplicate.stderr
    short = run_cli(tmp_path, "user", "add", "carol", "--password-stdin", stdin="short\n")
    assert short.returncode == 1
    assert "at least 8 characters" in short.stderr
    bad_role = run_cli(tmp_path, "user", "add", "dave", "--role", "god")
    assert bad_role.returncode == 2
    listing = run_cli(tmp_path, "user", "list")
    assert listing.stdout.splitlines()[0].split() == ["ID", "USERNAME", "ROLE", "ACTIVE"]
    assert [ln.split()[1] for ln in listing.stdout.splitlines()[2:]] == ["alice", "bob"]


def test_db_upgrade_current_downgrade(tmp_path: Path) -> None:
    up = run_cli(tmp_path, "db", "upgrade")
    assert up.returncode == 0, up.stderr
    assert "database at revision 0006_review_tasks" in up.stdout
    current = run_cli(tmp_path, "db", "current")
    assert "current: 0006_review_tasks" in current.stdout
    down = run_cli(tmp_path, "db", "downgrade", "base")
    assert "database at revision base" in down.stdout


def test_out_of_date_database_is_refused_with_a_hint(tmp_path: Path) -> None:
    assert run_cli(tmp_path, "db", "upgrade").returncode == 0
    engine = make_engine(database_url(tmp_path))
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = 'zzzz'"))
    engine.dispose()
    result = run_cli(tmp_path, "user", "list")
    assert result.returncode == 1
    assert "revision zzzz" in result.stderr


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def server(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    port = _free_port()
    env = dict(os.environ, ARBORIST_DATA_DIR=str(tmp_path), ARBORIST_EXECUTOR="serial")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli.main", "serve", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if proc.poll() is not None:
            pytest.fail(f"server exited: {proc.stdout.read() if proc.stdout else ''}")
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("server did not answer /api/health")
    yield base, tmp_path
    proc.terminate()
    proc.wait(timeout=20)


def test_serve_end_to_end(server: tuple[str, Path]) -> None:
    base, data_dir = server
    assert httpx.get(f"{base}/api/health").json()["status"] == "ok"
    login_page = httpx.get(f"{base}/login")
    assert login_page.status_code == 200
    assert "<form" in login_page.text
    anonymous = httpx.get(f"{base}/api/sequences")
    assert anonymous.status_code == 401
    assert anonymous.json() == {"detail": "not authenticated"}
    added = run_cli(
        data_dir,
        "user",
        "add",
        "erin",
        "--role",
        "lead",
        "--password-stdin",
        stdin="erins-password\n",
    )
    assert added.returncode == 0, added.stderr
    login = httpx.post(
        f"{base}/api/auth/login", json={"username": "erin", "password": "erins-password"}
    )
    assert login.status_code == 200
    token = login.json()["token"]
    listing = httpx.get(f"{base}/api/sequences", headers={"Authorization": f"Bearer {token}"})
    assert listing.status_code == 200
    assert listing.json() == {"data": [], "count": 0}


@pytest.mark.parametrize("sensor", ["analytic", "stereo"])
def test_simulate_then_ingest(tmp_path: Path, sensor: str) -> None:
    out = tmp_path / "sim"
    args = ("simulate", str(out), "--frames", "10", "--stride", "5", "--width", "160",
            "--height", "90", "--trees", "8", "--plot-size-m", "20", "--seed", "3",
            "--sensor", sensor)  # fmt: skip
    made = run_cli(tmp_path, *args)
    assert made.returncode == 0, made.stderr
    assert "wrote 2 frames and 8 trees" in made.stdout
    again = run_cli(tmp_path, *args)
    assert again.returncode == 1
    assert "not empty" in again.stderr
    bad = run_cli(tmp_path, "simulate", str(tmp_path / "x"), "--plot-size-m", "5")
    assert bad.returncode == 2
    assert "plot_size_m" in bad.stderr
    ingested = run_cli(tmp_path / "data", "ingest", str(out), "--name", "sim")
    assert ingested.returncode == 0, ingested.stderr
    assert "2 frames, format folder" in ingested.stdout
    gt = tmp_path / "data" / "sequences" / "1" / "ground_truth" / "trees.csv"
    assert gt.read_text() == (out / "ground_truth" / "trees.csv").read_text()
    assert (out / "left").is_dir() == (sensor == "stereo")


def test_pipeline_commands_end_to_end(tmp_path: Path) -> None:
    data = tmp_path / "data"
    out = tmp_path / "sim"
    sim = ("simulate", str(out), "--frames", "160", "--stride", "8", "--width", "320",
           "--height", "180", "--layout", "rows", "--plot-size-m", "16", "--no-drift")  # fmt: skip
    assert run_cli(tmp_path, *sim).returncode == 0
    steps = [
        (("ingest", str(out), "--name", "w"), "20 frames"),
        (("fuse", "w", "--max-range-m", "6"), "map of w:"),
        (("cluster", "w", "--min-cluster-points", "300"), "candidates (ground: ransac"),
        (("review", "w", "--accept-proposed"), "accepted"),
        (("labels", "w"), "boxes in"),
        (("sparsify", "w"), "sparsified w"),
        (("export", "w", "--out", "kitti"), "exported kitti"),
        (("baseline", "w", "--min-cluster-points", "300"), "detections in 20 frames"),
    ]
    for args, expected in steps:
        result = run_cli(data, *args)
        assert result.returncode == 0, (args, result.stderr)
        assert expected in result.stdout, (args, result.stdout)
    assert (data / "exports" / "kitti" / "ImageSets" / "train.txt").read_text().count("\n") == 20
    sparse_files = sorted((data / "sequences" / "1").rglob("sparse/*.npy"))
    assert len(sparse_files) == 20
    sparse_before = [f.read_bytes() for f in sparse_files]
    one_pass = run_cli(data, "labels", "w", "--sparsify")
    assert one_pass.returncode == 0, one_pass.stderr
    assert "boxes in" in one_pass.stdout and "sparsified w:" in one_pass.stdout
    assert [f.read_bytes() for f in sparse_files] == sparse_before  # same scans, one pass
    trajectory = data / "sequences" / "1" / "trajectory"
    poses_before = (trajectory / "poses.npy").read_bytes()
    assert not (trajectory / "poses_refined.npy").exists()
    refined = run_cli(
        data, "fuse", "w", "--max-range-m", "6", "--refine-poses", "--refine-gain", "0.5"
    )
    assert refined.returncode == 0, refined.stderr
    assert (trajectory / "poses_refined.npy").is_file()
    assert (trajectory / "poses.npy").read_bytes() == poses_before
    with make_engine(database_url(data)).connect() as conn:
        params = conn.execute(text("SELECT map_params FROM sequence")).scalar_one()
    recorded = json.loads(params) if isinstance(params, str) else params
    assert recorded["refine_poses"] is True and recorded["refined"] is True
    assert recorded["refine"]["voxel_m"] == RefineConfig().voxel_m
    assert recorded["refine"]["correction_gain"] == 0.5
    bad = run_cli(data, "fuse", "w", "--voxel-m", "0")
    assert bad.returncode == 2 and "--voxel-m should be greater than 0" in bad.stderr
    bad_gain = run_cli(data, "fuse", "w", "--refine-poses", "--refine-gain", "0")
    assert bad_gain.returncode == 2 and "--refine-gain should be greater than 0" in bad_gain.stderr
    missing = run_cli(data, "labels", "nope")
    assert missing.returncode == 1
    assert "no sequence named 'nope'" in missing.stderr
    again = run_cli(data, "export", "w", "--out", "kitti")
    assert again.returncode == 1
