"""The sequence's sparsify record: written by the sparsify services, carried into the export's
manifest, read back by the trainer's input preparation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlmodel import Session

from app.runtime import Runtime
from app.services import exports, labeling, review
from app.services.errors import InvalidInput, StorageCorrupt
from app.services.storage import sequence_store
from pipeline.detectors.training import read_input_preparation
from pipeline.export.sparsify_record import (
    SPARSIFY_RECORD_PATH,
    clear_sparsify_record,
    read_sparsify_record,
    sparsify_from_json,
    write_sparsify_record,
)
from pipeline.sparsify import SparsifyConfig
from pipeline.store.layout import frame_key
from tests.support.pipeline import clustered, simulated_sequence


def test_record_round_trip_replace_and_clear(tmp_path: Path) -> None:
    assert read_sparsify_record(tmp_path) is None
    config = SparsifyConfig(n_lines=64, azimuth_fov_deg=90.0, max_range_m=15.0)
    path = write_sparsify_record(tmp_path, config)
    assert path == tmp_path / SPARSIFY_RECORD_PATH
    assert json.loads(path.read_text()) == {
        "record_version": 1,
        "sparsify": {
            "n_lines": 64, "min_elevation_deg": -35.0, "max_elevation_deg": 35.0,
            "azimuth_fov_deg": 90.0, "n_azimuth_bins": 512, "max_range_m": 15.0,
        },
    }  # fmt: skip
    assert read_sparsify_record(tmp_path) == config
    write_sparsify_record(tmp_path, SparsifyConfig(n_lines=32))
    assert read_sparsify_record(tmp_path) == SparsifyConfig(n_lines=32)
    assert [p.name for p in path.parent.iterdir()] == ["sparsify.json"]  # no temporary left
    clear_sparsify_record(tmp_path)
    clear_sparsify_record(tmp_path)  # none is fine
    assert read_sparsify_record(tmp_path) is None


def test_unreadable_records_raise_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / SPARSIFY_RECORD_PATH
    path.parent.mkdir()
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"sparsify\.json: unreadable sparsify record"):
        read_sparsify_record(tmp_path)
    path.write_text(json.dumps({"record_version": 9, "sparsify": {}}))
    with pytest.raises(ValueError, match="not a sparsify record of version 1"):
        read_sparsify_record(tmp_path)
    path.write_text(json.dumps({"record_version": 1, "sparsify": {"lines": 64}}))
    with pytest.raises(ValueError, match="unreadable sparsify parameters"):
        read_sparsify_record(tmp_path)
    path.write_text(json.dumps({"record_version": 1, "sparsify": {"n_lines": 0}}))
    with pytest.raises(ValueError, match="invalid sparsify parameters: n_lines"):
        read_sparsify_record(tmp_path)


def test_values_are_checked_and_json_integers_become_floats() -> None:
    config = sparsify_from_json({"n_lines": 64, "min_elevation_deg": -30}, where="x")
    assert config == SparsifyConfig(n_lines=64, min_elevation_deg=-30.0)
    assert isinstance(config.min_elevation_deg, float)
    with pytest.raises(ValueError, match="x: sparsify n_lines must be an integer"):
        sparsify_from_json({"n_lines": 64.0}, where="x")
    with pytest.raises(ValueError, match="x: sparsify n_lines must be an integer"):
        sparsify_from_json({"n_lines": True}, where="x")
    with pytest.raises(ValueError, match="x: sparsify max_range_m must be a number"):
        sparsify_from_json({"max_range_m": "15"}, where="x")
    with pytest.raises(ValueError, match="x: unreadable sparsify parameters"):
        sparsify_from_json([64], where="x")


def test_sparsify_export_and_training_agree_on_the_lines(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, min_cluster_points=300)
    review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
    store = sequence_store(data_dir, sequence)
    sid = sequence.id or 0

    def export(name: str) -> Path:
        params = exports.ExportParams(name=name, sequences=[sequence.name])
        exports.export_dataset(session, data_dir=data_dir, params=params, actor_id=None)
        return data_dir / "exports" / name

    # The combined labels + sparsify pass records its parameters ...
    labeling.generate_labels_and_sparsify(
        session, data_dir=data_dir, sequence_id=sid, params=labeling.LabelParams(),
        sparsify=labeling.SparsifyParams(n_lines=64), actor_id=None,
    )  # fmt: skip
    assert read_sparsify_record(store.root) == SparsifyConfig(n_lines=64)
    manifest = json.loads((export("ds64") / "manifest.json").read_text())
    assert manifest["sequences"][0]["sparsify"]["n_lines"] == 64
    prep = read_input_preparation([data_dir / "exports" / "ds64"])
    assert prep.recorded and prep.sparsify == SparsifyConfig(n_lines=64)
    # ... and so does frames.sparsify; sparsifying again replaces the record.
    labeling.sparsify_sequence(
        session, data_dir=data_dir, sequence_id=sid,
        params=labeling.SparsifyParams(n_lines=32, max_range_m=12.0), actor_id=None,
    )  # fmt: skip
    prep = read_input_preparation([export("ds32")])
    assert prep.recorded and prep.sparsify == SparsifyConfig(n_lines=32, max_range_m=12.0)
    # Exports of one sequence sparsified two ways cannot train one model.
    with pytest.raises(ValueError, match="sparsified alike"):
        read_input_preparation([data_dir / "exports" / "ds64", data_dir / "exports" / "ds32"])
    # A damaged record is refused by the export, which writes nothing.
    (store.root / SPARSIFY_RECORD_PATH).write_text("{")
    with pytest.raises(InvalidInput, match=r"unreadable sparsify record.*sparsify 'plot' again"):
        export("broken")
    assert not (data_dir / "exports" / "broken").exists()
    # A pass that fails half-way leaves frames of mixed preparation and no record: the export
    # records none, and training assumes the default and says it was not recorded.
    store.path(frame_key("frames", 3, "points")).unlink()
    with pytest.raises(StorageCorrupt):
        labeling.sparsify_sequence(
            session, data_dir=data_dir, sequence_id=sid,
            params=labeling.SparsifyParams(n_lines=16), actor_id=None,
        )  # fmt: skip
    assert read_sparsify_record(store.root) is None
    manifest = json.loads((export("unknown") / "manifest.json").read_text())
    assert manifest["sequences"][0]["sparsify"] is None
    prep = read_input_preparation([data_dir / "exports" / "unknown"])
    assert not prep.recorded and prep.sparsify == SparsifyConfig()
