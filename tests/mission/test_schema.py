"""The mission file's JSON Schema and reference page (``swarm schema``): the committed copies are
what the mission models generate now, their descriptions are the models' attribute docstrings,
and every shipped mission names the committed schema on its first line and loads."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from swarm.cli import app
from swarm.mission import Mission, load_mission
from swarm.mission.reference import (
    REFERENCE_FILE,
    SCHEMA_COMMENT,
    SCHEMA_FILE,
    mission_json_schema,
    reference_markdown,
    schema_text,
)
from tests.support.repo import REPO_ROOT

REGENERATE = f"swarm schema --out {SCHEMA_FILE} --markdown {REFERENCE_FILE}"
SHIPPED = sorted(
    path
    for path in (REPO_ROOT / "mission_files").rglob("*.yaml")
    if "campaign" not in path.relative_to(REPO_ROOT / "mission_files").parts  # generator specs
)


def test_the_committed_schema_is_what_the_models_generate() -> None:
    committed = (REPO_ROOT / SCHEMA_FILE).read_text(encoding="utf-8")
    assert committed == schema_text(), f"{SCHEMA_FILE} is out of date: {REGENERATE}"


def test_the_committed_reference_page_is_what_the_models_generate() -> None:
    committed = (REPO_ROOT / REFERENCE_FILE).read_text(encoding="utf-8")
    assert committed == reference_markdown(), f"{REFERENCE_FILE} is out of date: {REGENERATE}"


def test_the_descriptions_are_the_attribute_docstrings() -> None:
    schema = mission_json_schema()
    assert Mission.model_fields["seed"].description == schema["properties"]["seed"]["description"]
    assert schema["properties"]["seed"]["description"].startswith("Seeds every random process")
    preset = schema["$defs"]["LinkSettings"]["properties"]["preset"]["description"]
    assert preset.startswith("``ideal``: the paper's proximity graph")  # link_emulator.settings
    horizon = schema["$defs"]["ControllerSpec"]["properties"]["horizon"]["description"]
    assert horizon.startswith("N, prediction steps")  # swarm.mission.controller
    page = reference_markdown()
    assert "| `seed` | integer | `0` | ≥ 0 | Seeds every random process" in page
    assert "| `horizon` | integer | `20` | ≥ 2, ≤ 200 | N, prediction steps" in page


def test_a_file_that_extends_another_needs_none_of_the_required_keys() -> None:
    schema = mission_json_schema()
    required = Mission.model_json_schema()["required"]
    assert "required" not in schema
    assert schema["anyOf"] == [{"required": ["extends"]}, {"required": required}]
    assert schema["properties"]["extends"]["type"] == "string"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda path: str(path.relative_to(REPO_ROOT / "mission_files")))
def test_every_shipped_mission_names_the_schema_and_loads(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    first = text.splitlines()[0]
    assert first.startswith(SCHEMA_COMMENT), f"{path}: first line {first!r}"
    named = (path.parent / first.removeprefix(SCHEMA_COMMENT)).resolve()
    assert named == (REPO_ROOT / SCHEMA_FILE).resolve() and named.is_file()
    load_mission(path)  # the models the schema is generated from accept it
    data = yaml.safe_load(text)
    schema = mission_json_schema()
    assert set(data) <= set(schema["properties"]), set(data) - set(schema["properties"])
    if "extends" not in data:
        assert set(Mission.model_json_schema()["required"]) <= set(data)


def test_every_shipped_mission_validates_against_the_json_schema() -> None:
    jsonschema = pytest.importorskip("jsonschema")  # not a dependency: checked where it is installed

    schema = mission_json_schema()
    for path in SHIPPED:
        jsonschema.validate(yaml.safe_load(path.read_text(encoding="utf-8")), schema)


def test_swarm_schema_writes_the_schema_and_the_page(tmp_path: Path) -> None:
    runner = CliRunner()
    printed = runner.invoke(app, ["schema"])
    assert printed.exit_code == 0, printed.output
    assert printed.stdout == schema_text()

    schema_path, page_path = tmp_path / "mission.schema.json", tmp_path / "missions.md"
    written = runner.invoke(app, ["schema", "--out", str(schema_path), "--markdown", str(page_path)])
    assert written.exit_code == 0, written.output
    assert written.stdout == ""
    assert schema_path.read_text(encoding="utf-8") == schema_text()
    assert page_path.read_text(encoding="utf-8") == reference_markdown()
