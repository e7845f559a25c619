"""CLI errors are one plain sentence (no pydantic URLs, flags named as spelled); tables have
headers. Run through :func:`app.cli.main.main`, the ``arborist`` entry point: as a real process
where the whole path matters, in-process otherwise."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from app.cli.common import error_sentence, table
from app.cli.main import main
from app.db.engine import session_scope
from app.models import Job, JobStatus
from app.runtime import Runtime
from app.settings import Settings, get_settings

ROOT = Path(__file__).resolve().parents[1]
Cli = Callable[..., tuple[int, str, str]]


def run_cli(data_dir: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    return subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=ROOT,
        env={**clean, "ARBORIST_DATA_DIR": str(data_dir), **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture
def cli(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> Iterator[Cli]:
    """``cli(*args) -> (exit code, stdout, stderr)`` of ``main(args)`` in this process."""
    monkeypatch.setenv("ARBORIST_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()

    def run(*args: str) -> tuple[int, str, str]:
        capsys.readouterr()
        try:
            main(list(args))
        except SystemExit as exc:
            code = int(exc.code or 0)
        out, err = capsys.readouterr()
        return code, out, err

    yield run
    get_settings.cache_clear()


def assert_plain(text: str) -> None:
    assert "pydantic" not in text
    assert "http" not in text
    assert "Traceback" not in text
    assert "Value error" not in text


def test_bad_choice_is_one_sentence_from_the_real_entry_point(tmp_path: Path) -> None:
    result = run_cli(tmp_path, "cluster", "walk", "--ground", "bogus")
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.splitlines() == [
        "error: Invalid value for '--ground': 'bogus' is not one of 'ransac', 'terrain'.",
        "Try 'arborist cluster --help' for help.",
    ]


def test_simulate_into_a_full_folder_names_the_overwrite_flag(tmp_path: Path) -> None:
    out = tmp_path / "walk"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    result = run_cli(tmp_path, "simulate", str(out), "--frames", "1")
    assert result.returncode == 1
    assert result.stderr.strip() == f"error: {out} is not empty: pass --overwrite to replace it"
    assert "overwrite=True" not in result.stderr
    assert (out / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


@pytest.mark.parametrize(
    ("args", "sentence"),
    [
        (("cluster", "w", "--eps-m", "-1"), "--eps-m should be greater than 0 (got -1.0)"),
        (("cluster", "w", "--eps-m", "3"), "--eps-m should be less than or equal to 2 (got 3.0)"),
        (
            ("sparsify", "w", "--lines", "0"),
            "--lines should be greater than or equal to 1 (got 0)",
        ),
        (
            ("fuse", "w", "--refine-gain", "1.5"),
            "--refine-gain should be less than or equal to 1 (got 1.5)",
        ),
        (("fuse", "w", "--voxel-m", "0"), "--voxel-m should be greater than 0 (got 0.0)"),
        (
            ("labels", "w", "--max-range-m", "-2"),
            "--max-range-m should be greater than 0 (got -2.0)",
        ),
        (
            ("baseline", "w", "--min-cluster-points", "0"),
            "--min-cluster-points should be greater than or equal to 1 (got 0)",
        ),
    ],
)
def test_parameter_errors_name_the_flag(cli: Cli, args: tuple[str, ...], sentence: str) -> None:
    code, out, err = cli(*args)
    assert (code, out) == (2, "")
    assert err == f"error: {sentence}\n"


def test_export_name_errors_name_the_flag(cli: Cli) -> None:
    code, _, err = cli("export", "w", "--out", "kitti", "--dataset-name", "bad name")
    assert code == 2
    assert err.startswith("error: --dataset-name should match pattern ")
    assert err.rstrip().endswith("(got 'bad name')")
    assert_plain(err)


def test_usage_errors_are_plain(cli: Cli) -> None:
    code, _, err = cli("cluster", "w", "--eps-m", "wide")
    assert code == 2
    assert err.splitlines() == [
        "error: '--eps-m' should be a valid number, unable to parse string as a number",
        "Try 'arborist cluster --help' for help.",
    ]
    assert_plain(err)
    code, _, err = cli("user", "add", "ann", "--role", "boss")
    assert code == 2
    assert err.splitlines()[0] == (
        "error: Invalid value for '--role': 'boss' is not one of 'admin', 'lead', 'annotator', "
        "'viewer'."
    )
    code, _, err = cli("jobs", "list", "--bogus")
    assert code == 2
    assert err.splitlines() == [
        "error: No such option: --bogus",
        "Try 'arborist jobs list --help' for help.",
    ]


def test_bad_user_name_is_one_sentence(cli: Cli) -> None:
    code, out, err = cli("user", "add", "bad name!")
    assert code == 1
    assert err == "error: USERNAME should match pattern '^[A-Za-z0-9_.@-]+$' (got 'bad name!')\n"
    assert "password" not in out


def test_a_bad_setting_names_its_environment_variable(tmp_path: Path) -> None:
    result = run_cli(tmp_path, "user", "list", ARBORIST_PORT="eighty")
    assert result.returncode == 1
    assert result.stderr.strip() == (
        "error: ARBORIST_PORT should be a valid integer, unable to parse string as an integer "
        "(got 'eighty')"
    )


def test_error_sentence_of_a_validation_error() -> None:
    from app.services.clustering import ClusterParams

    with pytest.raises(ValueError, match="validation errors for ClusterParams") as caught:
        ClusterParams(eps_m=-1, min_samples=0)
    assert error_sentence(caught.value, {"min_samples": "--core"}) == (
        "--eps-m should be greater than 0 (got -1); "
        "--core should be greater than or equal to 1 (got 0)"
    )
    assert error_sentence(ValueError("plain words")) == "plain words"


def test_user_list_is_a_table_with_headers(cli: Cli) -> None:
    assert cli("user", "list")[1] == "no users\n"
    for name, role in (("ann", "annotator"), ("lee", "lead")):
        assert cli("user", "add", name, "--role", role)[0] == 0
    code, out, _ = cli("user", "list")
    assert code == 0
    assert out.splitlines() == [
        "ID  USERNAME  ROLE       ACTIVE",
        "--  --------  ---------  ------",
        " 1  ann       annotator  yes",
        " 2  lee       lead       yes",
    ]


def test_jobs_list_is_a_table_with_headers(cli: Cli, tmp_path: Path) -> None:
    assert cli("jobs", "list")[1] == "no jobs\n"
    runtime = Runtime.open(Settings(data_dir=tmp_path / "data"))
    try:
        with session_scope(runtime.engine) as session:
            session.add(
                Job(kind="map.fuse", status=JobStatus.succeeded, progress=1.0, message="done")
            )
            session.add(Job(kind="map.cluster", status=JobStatus.queued))
            session.commit()
    finally:
        runtime.close()
    code, out, _ = cli("jobs", "list")
    assert code == 0
    assert out.splitlines() == [
        "ID  KIND         STATUS     PROGRESS  MESSAGE",
        "--  -----------  ---------  --------  -------",
        " 2  map.cluster  queued         0.0%",
        " 1  map.fuse     succeeded    100.0%  done",
    ]
    code, out, _ = cli("jobs", "list", "--status", "queued")
    assert out.splitlines()[2:] == [" 2  map.cluster  queued      0.0%"]
    assert cli("jobs", "list", "--status", "failed")[1] == "no failed jobs\n"


def test_table_of_no_rows_is_the_header() -> None:
    assert table(["A", "LONGER"], []) == "A  LONGER\n-  ------"


def test_a_bad_setting_outside_open_runtime_is_one_sentence(
    cli: Cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ARBORIST_ORPHAN_GRACE_S", "soon")
    code, _, err = cli("storage", "gc")
    assert code == 2
    assert err == (
        "error: ARBORIST_ORPHAN_GRACE_S should be a valid number, unable to parse string as a "
        "number (got 'soon')\n"
    )


def test_no_arguments_print_the_help_not_an_error(cli: Cli) -> None:
    for args in ((), ("jobs",)):
        code, out, err = cli(*args)
        assert code == 2
        assert err == ""
        assert out.startswith(f"Usage: arborist {' '.join(args)}".rstrip() + " [OPTIONS] COMMAND")
        assert "error" not in out
