"""Reading a mission file: ``extends`` chains, ``--set`` overrides, validation errors that name the field.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import ValidationError

from swarm.mission.faults import parse_fault
from swarm.mission.schema import Mission


class MissionError(Exception):
    """A mission file that cannot be used; the message names the file and the field."""


def _format_validation_error(path: Path, error: ValidationError) -> str:
    lines = [f"{path}: invalid mission file ({error.error_count()} problem(s))"]
    for item in error.errors():
        location = ".".join(str(part) for part in item["loc"]) or "(top level)"
        message = item["msg"].removeprefix("Value error, ")
        lines.append(f"  {location}: {message}")
    return "\n".join(lines)


def apply_overrides(data: dict, overrides: list[str], source: Path) -> dict:
    """``key.sub=value`` settings (value in YAML) applied over a mission's data, e.g.
    ``controller.leader_prediction=plan`` or ``link={preset: modem}``."""
    data = dict(data)
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep or not path.strip():
            raise MissionError(f"{source}: override {item!r}: expected KEY=VALUE, e.g. link.preset=modem")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise MissionError(f"{source}: override {item!r}: value is not YAML: {exc}") from None
        node = data
        parts = path.strip().split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = {}
            elif not isinstance(child, dict):
                raise MissionError(f"{source}: override {item!r}: {part} is not a section")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return data


def dump_mission(mission: Mission, path: Path) -> None:
    """Write a mission (e.g. one with overrides applied) as a mission file that loads back equal."""
    path.write_text(yaml.safe_dump(mission.model_dump(mode="json"), sort_keys=False))


def _merged(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` over it: mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = (
            _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def _read_mission_data(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """A mission file's mapping, with ``extends: OTHER.yaml`` (relative to the file) resolved: the
    other file's data with this file's over it."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MissionError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise MissionError(f"{path}: a mission file must be a YAML mapping, got {type(data).__name__}")
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise MissionError(f"{path}: extends: expected the path of a mission file, got {base!r}")
    base_path = (path.parent / base).resolve()
    if base_path in seen or base_path == path.resolve():
        raise MissionError(f"{path}: extends: {base} extends itself (through {[str(p) for p in seen]})")
    return _merged(_read_mission_data(base_path, (*seen, path.resolve())), data)


def _security_paths_resolved(data: dict, base: Path) -> dict:
    """The security section's file paths made absolute, relative to the mission file's folder, so
    that the run's copy of the mission (in its output folder) still finds them."""
    security = data.get("security")
    if not isinstance(security, dict):
        return data

    def absolute(value: object) -> object:
        return str(base / value) if isinstance(value, str) and not Path(value).is_absolute() else value

    security = dict(security)
    if "credentials_file" in security:
        security["credentials_file"] = absolute(security["credentials_file"])
    if isinstance(security.get("tls"), dict):
        security["tls"] = {k: absolute(v) if k.endswith("_file") else v for k, v in security["tls"].items()}
    return {**data, "security": security}


def load_mission(
    path: str | Path, overrides: list[str] | None = None, faults: list[str] | None = None
) -> Mission:
    """Read and validate a mission file (with optional ``KEY=VALUE`` overrides and ``--fault``
    faults added to its own); raise MissionError with a readable message."""
    path = Path(path)
    data = _read_mission_data(path)
    data = _security_paths_resolved(data, path.resolve().parent)
    if overrides:
        data = apply_overrides(data, overrides, path)
    if faults:
        try:
            added = [parse_fault(text) for text in faults]
        except ValueError as exc:
            raise MissionError(f"{path}: --fault: {exc}") from None
        data = {**data, "faults": list(data.get("faults") or []) + added}
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(_format_validation_error(path, exc)) from None


def mission_from_dict(data: dict) -> Mission:
    return Mission.model_validate(data)
