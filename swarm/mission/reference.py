"""The mission file's JSON Schema and its reference page, both generated from the pydantic models
(``swarm schema``), so that an editor's completion, the page and the validation never disagree.

The descriptions are the models' attribute docstrings (``use_attribute_docstrings`` on
``swarm.strict.Strict``). The schema is ``Mission.model_json_schema()`` with what the loader
(``swarm.mission.loader``) adds to a file: an ``extends`` key, and a file with ``extends`` may
leave out the keys the other file holds, so the top level's required keys are required only
without it. The shipped missions name the committed copy (``SCHEMA_FILE``) on their first line,
for the YAML language server; ``tests/test_schema.py`` checks that both committed files are what
this module generates.
"""

from __future__ import annotations

import json
from typing import Any

from swarm.mission.schema import Mission

SCHEMA_FILE = "mission_files/mission.schema.json"
"""The committed JSON Schema, relative to the repository's root."""
REFERENCE_FILE = "docs/missions.md"
"""The committed reference page, relative to the repository's root."""
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
"""The dialect pydantic writes."""
SCHEMA_COMMENT = "# yaml-language-server: $schema="
"""How a mission file names its schema on its first line (then the path, relative to the file)."""

EXTENDS = {
    "description": "Another mission file (its path relative to this one) that this file's keys are "
    "applied over, section by section: mappings merge key by key, anything else (a list, a "
    "value) is replaced. A file that extends another may leave out what that one holds.",
    "title": "Extends",
    "type": "string",
}


def mission_json_schema() -> dict[str, Any]:
    """The JSON Schema of a mission file."""
    schema = Mission.model_json_schema()
    required = schema.pop("required")
    schema["properties"] = {"extends": EXTENDS, **schema["properties"]}
    schema["anyOf"] = [{"required": ["extends"]}, {"required": required}]
    return {"$schema": JSON_SCHEMA_DIALECT, **schema}


def schema_text() -> str:
    """``mission_json_schema()`` as the committed file holds it."""
    return json.dumps(mission_json_schema(), indent=2, ensure_ascii=False) + "\n"


# ---- the reference page --------------------------------------------------------------------

INTRODUCTION = """\
A mission file is YAML, validated against these models before anything runs: a key that is not
listed here is an error, and so is a number that is not finite, or `true`/`false` where a number
is meant. Positions are [m; NED world],
velocities [m/s; NED world], angles [rad] and times [s] from mission start unless a field says
otherwise. `swarm validate MISSION` checks a file; `--set KEY=VALUE` overrides one setting for
one run (`swarm simulate`, `swarm run` and every command that loads a mission). A command given no
`--set` takes its overrides from `SWARM_SET`, space-separated (`SWARM_SET="duration_s=15
link.preset=modem"`): that is how docker compose gives every container the same ones.

Editors with the YAML language server complete and check mission files against the JSON Schema
[`mission_files/mission.schema.json`](../mission_files/mission.schema.json), which every shipped
mission names on its first line (`# yaml-language-server: $schema=...`, the path relative to the
file)."""


def _anchor(name: str) -> str:
    return f"#{name.lower()}"


def _ref_name(schema: dict[str, Any]) -> str | None:
    ref = schema.get("$ref")
    return ref.rsplit("/", 1)[-1] if ref else None


def _type(schema: dict[str, Any]) -> str:
    """A property's type in words: ``number``, ``list of number``, a link to a model's section."""
    name = _ref_name(schema)
    if name is not None:
        return f"[{name}]({_anchor(name)})"
    if "anyOf" in schema:
        return " or ".join(_type(option) for option in schema["anyOf"])
    kind = schema.get("type")
    if kind == "array":
        if "prefixItems" in schema:
            return "[" + ", ".join(_type(item) for item in schema["prefixItems"]) + "]"
        return f"list of {_type(schema.get('items', {}))}"
    if kind == "object" and isinstance(schema.get("additionalProperties"), dict):
        return f"mapping of string to {_type(schema['additionalProperties'])}"
    if kind == "string" and "format" in schema:
        return f"string ({schema['format']})"
    return str(kind) if kind else "any"


def _literal(value: Any) -> str:
    return f"`{json.dumps(value, ensure_ascii=False)}`"


def _items(n: int) -> str:
    return f"{n} item" if n == 1 else f"{n} items"


def _allowed(schema: dict[str, Any]) -> str:
    """A property's allowed values or bounds in words; empty when any value of its type is."""
    if "anyOf" in schema:
        return "; ".join(filter(None, (_allowed(option) for option in schema["anyOf"])))
    if "enum" in schema:
        return ", ".join(_literal(value) for value in schema["enum"])
    if "const" in schema:
        return _literal(schema["const"])
    bounds = [
        f"{sign} {schema[key]:g}"
        for key, sign in (
            ("minimum", "≥"),
            ("exclusiveMinimum", ">"),
            ("maximum", "≤"),
            ("exclusiveMaximum", "<"),
        )
        if key in schema
    ]
    low, high = schema.get("minItems"), schema.get("maxItems")
    if low is not None and low == high:
        bounds.append(f"exactly {_items(low)}")
    else:
        bounds += [f"at least {_items(low)}"] if low is not None else []
        bounds += [f"at most {_items(high)}"] if high is not None else []
    if "pattern" in schema:
        bounds.append(f"matches `{schema['pattern']}`")
    return ", ".join(bounds)


def _default(schema: dict[str, Any], required: bool) -> str:
    if required:
        return "required"
    if "default" not in schema:
        return ""
    value = schema["default"]
    if isinstance(value, dict) and _ref_name(schema):
        return "its fields' defaults"
    return _literal(value)


def _cell(text: str) -> str:
    """Text in one table cell: one line, its pipes not taken for column bounds."""
    return " ".join(text.split()).replace("|", "\\|")


def _children(schema: dict[str, Any], path: str) -> list[tuple[str, str]]:
    """The models a property refers to, with where they sit in a file (``team[]``,
    ``formation[].vectors.<id>``)."""
    name = _ref_name(schema)
    if name is not None:
        return [(name, path)]
    found = []
    for option in schema.get("anyOf", []):
        found += _children(option, path)
    if "items" in schema:
        found += _children(schema["items"], f"{path}[]")
    if isinstance(schema.get("additionalProperties"), dict):
        found += _children(schema["additionalProperties"], f"{path}.<id>")
    return found


def _models_in_order(defs: dict[str, Any]) -> list[tuple[str, list[str]]]:
    """Every model reachable from the top level, depth first in field order, with the places in
    a file where it sits."""
    places: dict[str, list[str]] = {}
    order: list[str] = []

    def visit(model: dict[str, Any], prefix: str) -> None:
        for field, schema in model.get("properties", {}).items():
            for name, path in _children(schema, f"{prefix}{field}"):
                first = name not in places
                places.setdefault(name, []).append(path)
                if first:
                    order.append(name)
                    visit(defs[name], f"{path}.")

    visit(Mission.model_json_schema(), "")
    return [(name, places[name]) for name in order]


def _field_table(model: dict[str, Any], required: list[str]) -> list[str]:
    lines = ["| field | type | default | allowed | description |", "|---|---|---|---|---|"]
    for field, schema in model.get("properties", {}).items():
        cells = (
            f"`{field}`",
            _type(schema),
            _default(schema, field in required),
            _allowed(schema),
            schema.get("description", ""),
        )
        lines.append("| " + " | ".join(_cell(cell) for cell in cells) + " |")
    return lines


def reference_markdown() -> str:
    """The reference page of the mission file, section by section, every field with its type,
    default, allowed values or bounds and description."""
    schema = mission_json_schema()
    defs = schema["$defs"]
    required = Mission.model_json_schema()["required"]
    lines = [
        "<!-- Generated by `swarm schema --markdown docs/missions.md`; do not edit by hand. -->",
        "",
        "# Mission files",
        "",
        "Generated by `swarm schema --markdown docs/missions.md` from the pydantic models of "
        "`swarm/mission/` and `link_emulator/settings.py` (their docstrings are the descriptions); "
        "do not edit it by hand.",
        "",
        INTRODUCTION,
        "",
        "## Mission",
        "",
        "The top level of the file.",
    ]
    if schema.get("description"):
        lines += ["", schema["description"]]
    lines += ["", *_field_table(schema, required)]
    for name, places in _models_in_order(defs):
        model = defs[name]
        where = ", ".join(f"`{place}`" for place in places)
        lines += ["", f"## {name}", "", f"In a mission file: {where}."]
        if model.get("description"):
            lines += ["", model["description"]]
        lines += ["", *_field_table(model, model.get("required", []))]
    return "\n".join(lines) + "\n"
