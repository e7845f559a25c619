"""Every built-in job kind says what it does (a progress message) before it does any work."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.jobs.builtin import register_builtin
from app.services.job_kinds import all_kinds
from app.settings import Settings

# The smallest valid parameters of each kind (the handler stops at its first progress report).
PARAMS: dict[str, dict[str, Any]] = {
    "sequence.ingest": {"path": "rec", "name": "walk"},
    "dataset.export": {"name": "kitti-a", "sequences": ["walk"]},
    "model.train": {"name": "bev-a", "exports": ["kitti-a"]},
    "model.detect": {"sequence_id": 1, "model": "baseline"},
    "map.track": {"sequence_id": 1, "model": "baseline"},
    "map.evaluate": {"sequence_id": 1, "models": ["baseline"]},
}


class FirstReport(Exception):
    """Raised by the fake context at the first progress report, before any work."""


class RecordingContext:
    def __init__(self, data_dir: Path) -> None:
        self.job_id = 1
        self.settings = Settings(data_dir=data_dir, executor="serial")
        self.cancelled = False
        self.reports: list[tuple[float, str | None]] = []

    def progress(self, fraction: float, message: str | None = None, *, force: bool = False) -> None:
        self.reports.append((fraction, message))
        raise FirstReport

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f"the handler used ctx.{name} before reporting progress")


def _kinds() -> list[str]:
    register_builtin()
    return sorted(k.name for k in all_kinds() if not k.name.startswith("test."))


@pytest.mark.parametrize("name", _kinds())
def test_first_thing_a_job_does_is_say_what(name: str, tmp_path: Path) -> None:
    kind = next(k for k in all_kinds() if k.name == name)
    params = kind.params_model.model_validate(PARAMS.get(name, {"sequence_id": 1}))
    ctx = RecordingContext(tmp_path / "data")
    with pytest.raises(FirstReport):
        kind.resolve_handler()(ctx, params)
    fraction, message = ctx.reports[0]
    assert fraction <= 0.05
    assert message and len(message.split()) >= 2, message
