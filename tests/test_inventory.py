"""Field inventories as ground truth (issue 11 item 7): the user's own columns and units, mapped at
ingest or attached later; a wrong optional inventory is a warning, never a refusal."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import Role
from app.runtime import Runtime
from app.services import evaluation, ingest, inventory, sequences
from app.services.errors import InvalidInput
from app.services.storage import sequence_store
from pipeline.io.formats.inventory import (
    INVENTORY_FILE,
    InventoryMapping,
    parse_inventory,
    read_stored_inventory,
)
from tests.conftest import bearer
from tests.support.folders import make_folder
from tests.test_cli import run_cli

GERMAN = (
    "Baum;Rechts;Hoch;BHD_cm;Art\n"
    "A1;2,0;3,5;30,5;Kiefer\n"
    "A2;7,25;-1,0;24;Fichte\n"
    "\n"
    "A3;4;9;abc;Kiefer\n"
    "A4;5;5;700;Buche\n"
    "A1;1;1;20;Kiefer\n"
    "A5;6;6\n"
)
GERMAN_MAP = InventoryMapping.parse("id=Baum,x=Rechts,y=Hoch,dbh=BHD_cm,species=Art", "cm")


def test_other_column_names_and_centimetres() -> None:
    found = parse_inventory(GERMAN, GERMAN_MAP, name="plot7.csv")
    assert [(t.tree_id, t.x_m, t.y_m, t.species) for t in found.trees] == [
        ("A1", 2.0, 3.5, "Kiefer"),
        ("A2", 7.25, -1.0, "Fichte"),
    ]
    assert [t.dbh_m for t in found.trees] == pytest.approx([0.305, 0.24])
    assert all(math.isnan(t.height_m) for t in found.trees)
    assert found.skipped == (
        "line 5: x, y, dbh and height must be numbers",
        "line 6: dbh 700 cm is outside (0, 5] m",
        "line 7: id 'A1' repeats an earlier tree",
        "line 8: 3 values for 5 columns",
    )
    # Comma-separated, millimetres, a height column, fields named as themselves by default.
    plain = parse_inventory(
        "id,x,y,dbh,height\n7,1.5,2.5,312,17.5\n",
        InventoryMapping(dbh_unit="mm"),
    )
    assert plain.trees[0].dbh_m == pytest.approx(0.312)
    assert plain.trees[0].height_m == 17.5


def test_mapping_and_file_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="unknown inventory field"):
        InventoryMapping.parse("id=tree,girth=G")
    with pytest.raises(ValueError, match="dbh unit must be one of m, cm, mm"):
        InventoryMapping(dbh_unit="inch")
    with pytest.raises(ValueError, match="expected FIELD=COLUMN"):
        InventoryMapping.parse("id")
    with pytest.raises(ValueError, match=r"f\.csv: no column 'DBH' \(for dbh\); the columns are"):
        parse_inventory("id,x,y,d\n1,2,3,4\n", InventoryMapping.parse("dbh=DBH"), name="f.csv")
    with pytest.raises(ValueError, match=r"f\.csv: no column for dbh: map them"):
        parse_inventory("id,x,y,d\n1,2,3,4\n", InventoryMapping(), name="f.csv")
    with pytest.raises(ValueError, match=r"f\.csv: no usable tree row \(line 2: dbh 0 m"):
        parse_inventory("id,x,y,dbh\n1,2,3,0\n", InventoryMapping(), name="f.csv")


def _ingest(
    runtime: Runtime, session: Session, folder: Path, spec: inventory.InventorySpec | None
) -> tuple[int, list[str]]:
    warnings: list[str] = []
    sequence = ingest.ingest_sequence(
        session, sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir, path=folder, name="walk", actor_id=None,
        warnings=warnings, inventory=spec,
    )  # fmt: skip
    return sequence.id or 0, warnings


def test_inventory_mapped_at_ingest_is_stored(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    folder = make_folder(tmp_path / "rec", frames=2, with_gt=False)
    csv_path = tmp_path / "plot7.csv"
    csv_path.write_text(GERMAN, encoding="utf-8")
    spec = inventory.InventorySpec(
        path=str(csv_path),
        columns={"id": "Baum", "x": "Rechts", "y": "Hoch", "dbh": "BHD_cm", "species": "Art"},
        dbh_unit="cm",
    )
    sequence_id, warnings = _ingest(runtime, session, folder, spec)
    csv_path.unlink()  # stored: never read again
    assert len(warnings) == 4 and warnings[0].startswith("inventory plot7.csv: skipped line 5")
    summary = inventory.inventory_summary(
        session, data_dir=runtime.settings.data_dir, sequence_id=sequence_id
    )
    assert summary["count"] == 2 and summary["dbh_unit"] == "cm"
    assert summary["source"] == "plot7.csv"
    assert summary["trees"][0] == {
        "id": "A1", "x": 2.0, "y": 3.5, "dbh_m": 0.305, "height_m": None, "species": "Kiefer",
    }  # fmt: skip


def test_broken_inventory_is_a_warning_and_the_recording_is_kept(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    folder = make_folder(tmp_path / "rec", frames=3, with_gt=False)
    csv_path = tmp_path / "broken.csv"
    csv_path.write_text("tree,X,Y\n1,2,3\n", encoding="utf-8")
    spec = inventory.InventorySpec(path=str(csv_path), columns={"dbh": "DBH_cm"}, dbh_unit="cm")
    sequence_id, warnings = _ingest(runtime, session, folder, spec)
    assert len(warnings) == 1
    assert warnings[0].startswith("inventory left out: ")
    assert "no column 'DBH_cm' (for dbh)" in warnings[0]
    sequence = sequences.get_sequence(session, sequence_id=sequence_id)
    assert sequence.frame_count == 3
    assert not (sequence_store(runtime.settings.data_dir, sequence).root / INVENTORY_FILE).exists()
    missing = inventory.InventorySpec(path=str(tmp_path / "nope.csv"))
    folder2 = make_folder(tmp_path / "rec2", frames=1, with_gt=False)
    warnings2: list[str] = []
    kept = ingest.ingest_sequence(
        session, sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir, path=folder2, name="walk2", actor_id=None,
        warnings=warnings2, inventory=missing,
    )  # fmt: skip
    assert kept.frame_count == 1
    assert warnings2 == [f"inventory left out: {tmp_path / 'nope.csv'}: no such inventory file"]


def test_attach_later_replaces_and_a_bad_file_changes_nothing(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    folder = make_folder(tmp_path / "rec", frames=1, with_gt=False)
    sequence_id, _ = _ingest(runtime, session, folder, None)
    summary = inventory.attach_inventory(
        session, data_dir=data_dir, sequence_id=sequence_id, mapping=GERMAN_MAP,
        actor_id=None, text=GERMAN, source="plot7.csv",
    )  # fmt: skip
    assert summary["count"] == 2
    with pytest.raises(InvalidInput, match="no column 'Baum' \\(for id\\)"):
        inventory.attach_inventory(
            session, data_dir=data_dir, sequence_id=sequence_id, mapping=GERMAN_MAP,
            actor_id=None, text="id,x,y,dbh\n1,1,1,1\n",
        )  # fmt: skip
    again = inventory.inventory_summary(session, data_dir=data_dir, sequence_id=sequence_id)
    assert again["count"] == 2 and again["source"] == "plot7.csv"


@pytest.mark.slow
def test_inventory_is_the_evaluation_truth(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    """A simulated walk without its simulator truth, with the simulator's trees as a field
    inventory in other columns and centimetres: the trees each frame shows are the simulator's."""
    import shutil

    from pipeline.evaluation.truth import frame_truth, world_trees
    from pipeline.sim import generate_sequence
    from tests.support.pipeline import SMALL_SIM

    folder = tmp_path / "sim"
    generate_sequence(folder, SMALL_SIM)
    trees = world_trees(folder)
    expected = frame_truth(folder, method="points")
    lines = ["nr,east,north,d_cm"] + [
        f"T{i},{x:.6f},{y:.6f},{100 * d:.6f}"
        for i, x, y, d in zip(trees.ids, trees.x_m, trees.y_m, trees.diameter_m, strict=True)
    ]
    (tmp_path / "field.csv").write_text("\n".join(lines) + "\n")
    shutil.rmtree(folder / "ground_truth")
    spec = inventory.InventorySpec(
        path=str(tmp_path / "field.csv"),
        columns={"id": "nr", "x": "east", "y": "north", "dbh": "d_cm"},
        dbh_unit="cm",
    )
    sequence_id, warnings = _ingest(runtime, session, folder, spec)
    assert warnings == []
    sequence = sequences.get_sequence(session, sequence_id=sequence_id)
    truth = evaluation.sequence_truth(
        session, data_dir=runtime.settings.data_dir, sequence=sequence
    )
    assert truth.source == evaluation.FIELD_INVENTORY
    assert sorted(truth.frames) == sorted(expected)
    shown = sum(len(f) for f in truth.frames.values())
    assert shown > 20
    for index, frame in truth.frames.items():
        np.testing.assert_allclose(frame.trees, expected[index].trees, atol=1e-5)
    stored = read_stored_inventory(sequence_store(runtime.settings.data_dir, sequence).root)
    assert stored is not None and len(stored[0]) == len(trees)


def test_inventory_api_roles_and_shapes(
    client: TestClient, users: dict[Role, object], tmp_path: Path
) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    from app.db.engine import session_scope

    folder = make_folder(tmp_path / "rec", frames=1, with_gt=False)
    with session_scope(runtime.engine) as s:
        sequence_id, _ = _ingest(runtime, s, folder, None)
    url = f"/api/sequences/{sequence_id}/inventory"
    lead, viewer = bearer(client, "lead"), bearer(client, "viewer")
    assert client.get(url, headers=viewer).status_code == 404
    body = {
        "csv": GERMAN,
        "filename": "plot7.csv",
        "columns": {"id": "Baum", "x": "Rechts", "y": "Hoch", "dbh": "BHD_cm", "species": "Art"},
        "dbh_unit": "cm",
    }
    assert client.put(url, json=body, headers=bearer(client, "annotator")).status_code == 403
    response = client.put(url, json=body, headers=lead)
    assert response.status_code == 200, response.text
    assert response.json()["count"] == 2 and len(response.json()["skipped"]) == 4
    got = client.get(url, headers=viewer).json()
    assert [t["id"] for t in got["trees"]] == ["A1", "A2"]
    bad = client.put(url, json={**body, "columns": {"id": "nope"}}, headers=lead)
    assert bad.status_code == 422
    assert "no column 'nope' (for id)" in str(bad.json()["detail"])
    assert client.put(url, json={**body, "dbh_unit": "inch"}, headers=lead).status_code == 422


def test_cli_ingest_with_inventory_and_attach(tmp_path: Path) -> None:
    data = tmp_path / "data"
    folder = make_folder(tmp_path / "rec", frames=2, with_gt=False)
    csv_path = tmp_path / "plot7.csv"
    csv_path.write_text(GERMAN, encoding="utf-8")
    result = run_cli(
        data, "ingest", str(folder), "--name", "walk", "--inventory", str(csv_path),
        "--inventory-columns", "id=Baum,x=Rechts,y=Hoch,dbh=BHD_cm,species=Art",
        "--inventory-units", "cm",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "warning: inventory plot7.csv: skipped line 6: dbh 700 cm" in result.stderr
    shown = run_cli(data, "inventory", "show", "walk")
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout.splitlines()[2:] == [
        "A1,2.000,3.500,0.3050,,Kiefer",
        "A2,7.250,-1.000,0.2400,,Fichte",
    ]
    broken = tmp_path / "broken.csv"
    broken.write_text("a,b\n1,2\n")
    result = run_cli(
        data, "ingest", str(make_folder(tmp_path / "rec2", frames=1, with_gt=False)),
        "--name", "walk2", "--inventory", str(broken),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "warning: inventory left out:" in result.stderr
    result = run_cli(data, "inventory", "attach", "walk2", str(broken))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1].startswith("error: ")
