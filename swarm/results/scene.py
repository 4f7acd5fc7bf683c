"""What Foxglove draws of a run: the scene, transforms and plot channels built from telemetry.

Foxglove's JSON schemas (``foxglove.SceneUpdate``, ``foxglove.FrameTransform``) and the builder
that turns one control step's telemetry into a scene; positions are turned from NED into
Foxglove's z-up ENU by the ``world`` → ``ned`` transform.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import orjson

from swarm.mission import Mission

RECORDING_FILE = "run.mcap"
RAW_ENCODING = "msgpack"
MISSION_METADATA = "mission"
RUN_METADATA = "run"
RECORDER_METADATA = "recorder"
MISSION_ATTACHMENT = "mission.yaml"
SUMMARY_ATTACHMENT = "summary.json"

SCENE_TOPIC = "/scene"
TF_TOPIC = "/tf"
FORMATION_ERROR_TOPIC = "/plot/formation_error"
SOLVE_TIME_TOPIC = "/plot/solve_time"
LINK_DELAY_TOPIC = "/plot/link_delay"
NED_FRAME = "ned"
WORLD_FRAME = "world"

CHUNK_BYTES = 64 * 1024
"""Uncompressed chunk size: about three control steps of a three-vehicle run (a step is some
18-25 kB, two thirds of it the scene), which is what a recorder killed outright loses."""
FLUSH_EVERY_S = 0.5
STATS_GRACE_S = 5.0
"""Standalone: how long after the stop tick the recorder waits for every process's stats."""
SUMMARY_DRAIN_S = 0.1
"""After the summary arrives: how long late messages are still taken."""

TRAIL_S = 30.0
TRAIL_SAMPLE_S = 0.5
LINK_WINDOW_S = 1.0
REFERENCE_SAMPLE_S = 0.5
BLUEROV2_SIZE_M = (0.46, 0.58, 0.38)
"""Box drawn for a vehicle: length (body x), width (y), height (z) [m], as in the README."""
PALETTE = (
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
)
NED_TO_ENU = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}
"""Rotation of the ``ned`` frame in ``world`` (ENU, z up): π about (1, 1, 0)/√2, i.e. x_E = y_N,
y_N = x_E, z_U = −z_D."""


# ---- Foxglove JSON schemas ---------------------------------------------------------------------
# Written from Foxglove's published schema definitions (foxglove.SceneUpdate, foxglove.FrameTransform
# and the types they use): the same titles, field names, types and required fields.


def _object(title: str | None, properties: dict[str, Any], description: str = "") -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "object", "properties": properties, "required": list(properties)}
    if title:
        schema["title"] = title
    if description:
        schema["description"] = description
    return schema


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_NUMBER = {"type": "number"}
_BOOLEAN = {"type": "boolean"}
_STRING = {"type": "string"}
_TIME = _object("time", {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}})
_DURATION = _object("duration", {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0}})
_VECTOR3 = _object("foxglove.Vector3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_POINT3 = _object("foxglove.Point3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_QUATERNION = _object("foxglove.Quaternion", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER})
_COLOR = _object("foxglove.Color", {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER})
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})
_LINE_TYPE = {
    "title": "foxglove.LineType",
    "oneOf": [
        {"title": "LINE_STRIP", "const": 0},
        {"title": "LINE_LOOP", "const": 1},
        {"title": "LINE_LIST", "const": 2},
    ],
}
_ENTITY = _object(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STRING,
        "id": _STRING,
        "lifetime": _DURATION,
        "frame_locked": _BOOLEAN,
        "metadata": _array(_object("foxglove.KeyValuePair", {"key": _STRING, "value": _STRING})),
        "arrows": _array(
            _object(
                "foxglove.ArrowPrimitive",
                {
                    "pose": _POSE,
                    "shaft_length": _NUMBER,
                    "shaft_diameter": _NUMBER,
                    "head_length": _NUMBER,
                    "head_diameter": _NUMBER,
                    "color": _COLOR,
                },
            )
        ),
        "cubes": _array(
            _object("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
        ),
        "spheres": _array(
            _object("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
        ),
        "cylinders": _array(
            _object(
                "foxglove.CylinderPrimitive",
                {
                    "pose": _POSE,
                    "size": _VECTOR3,
                    "bottom_scale": _NUMBER,
                    "top_scale": _NUMBER,
                    "color": _COLOR,
                },
            )
        ),
        "lines": _array(
            _object(
                "foxglove.LinePrimitive",
                {
                    "type": _LINE_TYPE,
                    "pose": _POSE,
                    "thickness": _NUMBER,
                    "scale_invariant": _BOOLEAN,
                    "points": _array(_POINT3),
                    "color": _COLOR,
                    "colors": _array(_COLOR),
                    "indices": _array({"type": "integer", "minimum": 0}),
                },
            )
        ),
        "triangles": _array(
            _object(
                "foxglove.TriangleListPrimitive",
                {
                    "pose": _POSE,
                    "points": _array(_POINT3),
                    "color": _COLOR,
                    "colors": _array(_COLOR),
                    "indices": _array({"type": "integer", "minimum": 0}),
                },
            )
        ),
        "texts": _array(
            _object(
                "foxglove.TextPrimitive",
                {
                    "pose": _POSE,
                    "billboard": _BOOLEAN,
                    "font_size": _NUMBER,
                    "scale_invariant": _BOOLEAN,
                    "color": _COLOR,
                    "text": _STRING,
                },
            )
        ),
        "models": _array(
            _object(
                "foxglove.ModelPrimitive",
                {
                    "pose": _POSE,
                    "scale": _VECTOR3,
                    "color": _COLOR,
                    "override_color": _BOOLEAN,
                    "url": _STRING,
                    "media_type": _STRING,
                    "data": {"type": "string", "contentEncoding": "base64"},
                },
            )
        ),
    },
    "A visual element in a 3D scene",
)
_DELETION = _object(
    "foxglove.SceneEntityDeletion",
    {
        "timestamp": _TIME,
        "type": {
            "title": "foxglove.SceneEntityDeletionType",
            "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}],
        },
        "id": _STRING,
    },
)
SCENE_UPDATE_SCHEMA = _object(
    "foxglove.SceneUpdate",
    {"deletions": _array(_DELETION), "entities": _array(_ENTITY)},
    "An update to the entities displayed in a 3D scene",
)
FRAME_TRANSFORM_SCHEMA = _object(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": _STRING,
        "child_frame_id": _STRING,
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
    "A transform between two reference frames in 3D space",
)


def plot_schema(title: str, fields: Iterable[str], description: str) -> dict[str, Any]:
    """A flat JSON record: mission time, step, then one nullable number per field."""
    properties: dict[str, Any] = {"t": _NUMBER, "step": {"type": "integer", "minimum": 0}}
    for name in fields:
        properties[name] = {"type": ["number", "null"]}
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": ["t", "step"],
    }


# ---- scene geometry ----------------------------------------------------------------------------


def stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion_from_euler(phi: float, theta: float, psi: float) -> dict[str, float]:
    """Body → NED rotation of the ZYX Euler angles (roll φ, pitch θ, yaw ψ) as a unit quaternion."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


def _point(p: Iterable[float]) -> dict[str, float]:
    x, y, z = (round(float(v), 4) for v in p)
    return {"x": x, "y": y, "z": z}


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}


def _pose(position: Iterable[float], orientation: dict[str, float] | None = None) -> dict[str, Any]:
    return {"position": _point(position), "orientation": orientation or _IDENTITY}


def _sphere(centre: Iterable[float], diameter: float, color: dict[str, float]) -> dict[str, Any]:
    d = round(float(diameter), 6)
    return {"pose": _pose(centre), "size": {"x": d, "y": d, "z": d}, "color": color}


def _line(kind: int, points: list[dict[str, float]], thickness: float, color: dict[str, float]) -> dict:
    return {
        "type": kind,
        "pose": _ORIGIN_POSE,
        "thickness": thickness,
        "scale_invariant": True,
        "points": points,
        "color": color,
        "colors": [],
        "indices": [],
    }


LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2


def _entity(
    entity_id: str, ts: dict[str, int], metadata: Mapping[str, str] | None = None, **primitives
) -> dict:
    entity: dict[str, Any] = {
        "timestamp": ts,
        "frame_id": NED_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        entity[name] = primitives.get(name, [])
    return entity


def _finite_or_none(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


class SceneBuilder:
    """Turns each control step's telemetry into Foxglove messages. Keeps what a step alone does
    not hold: the vehicles' trails and which acoustic links delivered recently."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.order = mission.chain_order()
        self.r_rb = mission.controller.safety_radius_m
        self.colors = {a: PALETTE[i % len(PALETTE)] for i, a in enumerate(self.order)}
        self.trails: dict[str, deque[tuple[float, dict[str, float]]]] = {a: deque() for a in self.order}
        self.last_delivery: dict[tuple[str, str], float] = {}
        samples = np.arange(0.0, mission.duration_s + 1e-9, REFERENCE_SAMPLE_S)
        if samples[-1] < mission.duration_s:
            samples = np.append(samples, mission.duration_s)
        self.reference_path = [_point(pose[:3]) for pose in mission.reference_along(samples)[0]]
        self.links = [f"{a}->{b}" for a in self.order for b in self.order if a != b]

    # -- inputs --
    def note_delivery(self, sender: str, receiver: str, t: float) -> None:
        """A broadcast of ``sender`` reached ``receiver`` at mission time t."""
        self.last_delivery[(sender, receiver)] = t

    def advance(self, t: float, rows: Mapping[str, Mapping[str, Any]]) -> None:
        """Extend the trails with step t's positions (one point every TRAIL_SAMPLE_S)."""
        for agent_id, row in rows.items():
            trail = self.trails.setdefault(agent_id, deque())
            if not trail or t - trail[-1][0] >= TRAIL_SAMPLE_S - 1e-9:
                trail.append((t, _point((row["x"], row["y"], row["z"]))))
            while trail and trail[0][0] < t - TRAIL_S - 1e-9:
                trail.popleft()

    def links_up(self, t: float) -> list[tuple[str, str]]:
        """Vehicle pairs (chain order) with a delivery either way in the last LINK_WINDOW_S."""
        pairs = set()
        for (sender, receiver), heard in self.last_delivery.items():
            if t - heard <= LINK_WINDOW_S + 1e-9:
                pairs.add(tuple(sorted((sender, receiver), key=self._rank)))
        return sorted(pairs, key=lambda p: (self._rank(p[0]), self._rank(p[1])))

    def _rank(self, agent_id: str) -> int:
        return self.order.index(agent_id) if agent_id in self.order else len(self.order)

    # -- outputs --
    def scene_update(self, step: int, t: float, rows: Mapping[str, Mapping[str, Any]], log_ns: int) -> dict:
        """The ``foxglove.SceneUpdate`` of one control step (frame ``ned``): every vehicle (a box
        at its true pose, its safety sphere, its controller target, its trail, its label), the
        obstacles at t, AUV1's reference path, and the acoustic links up."""
        ts = stamp(log_ns)
        info = {"t": f"{t:.3f}", "step": str(step)}
        entities = []
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is None:
                continue
            rgb = self.colors[agent_id]
            position = (row["x"], row["y"], row["z"])
            orientation = quaternion_from_euler(float(row["phi"]), float(row["theta"]), float(row["psi"]))
            size = dict(zip("xyz", BLUEROV2_SIZE_M, strict=True))
            label_at = (row["x"], row["y"], float(row["z"]) - 0.8)  # above it: up is −z in NED
            entities.append(
                _entity(
                    f"vehicle/{agent_id}",
                    ts,
                    {**info, "mode": str(row.get("mode", "")), "status": str(row.get("status", ""))},
                    cubes=[{"pose": _pose(position, orientation), "size": size, "color": _color(rgb)}],
                    texts=[
                        {
                            "pose": _pose(label_at),
                            "billboard": True,
                            "font_size": 14.0,
                            "scale_invariant": True,
                            "color": _color(rgb),
                            "text": agent_id,
                        }
                    ],
                )
            )
            entities.append(
                _entity(
                    f"safety/{agent_id}",
                    ts,
                    info,
                    spheres=[_sphere(position, 2 * self.r_rb, _color(rgb, 0.2))],
                )
            )
            target = (row["target_x"], row["target_y"], row["target_z"])
            if all(_finite_or_none(v) is not None for v in target):
                entities.append(
                    _entity(f"target/{agent_id}", ts, info, spheres=[_sphere(target, 0.15, _color(rgb, 0.8))])
                )
            trail = [p for _, p in self.trails.get(agent_id, ())] + [_point(position)]
            entities.append(
                _entity(
                    f"trail/{agent_id}", ts, info, lines=[_line(LINE_STRIP, trail, 2.0, _color(rgb, 0.7))]
                )
            )
        for j, (centre, radius) in enumerate(self.mission.obstacle_spheres(t)):
            entities.append(
                _entity(
                    f"obstacle/{j}",
                    ts,
                    {**info, "radius_m": f"{radius:g}"},
                    spheres=[_sphere(centre, 2 * radius, _color((0.75, 0.2, 0.2), 0.6))],
                )
            )
        entities.append(
            _entity(
                "reference",
                ts,
                {**info, "of": self.mission.head},
                lines=[_line(LINE_STRIP, self.reference_path, 1.5, _color((0.9, 0.9, 0.9), 0.6))],
            )
        )
        link_points = []
        for a, b in self.links_up(t):
            if a in rows and b in rows:
                link_points += [_point(rows[a][c] for c in "xyz"), _point(rows[b][c] for c in "xyz")]
        entities.append(
            _entity(
                "links",
                ts,
                {**info, "window_s": f"{LINK_WINDOW_S:g}"},
                lines=[_line(LINE_LIST, link_points, 2.0, _color((0.2, 0.9, 0.4), 0.9))]
                if link_points
                else [],
            )
        )
        return {"deletions": [], "entities": entities}

    def frame_transforms(self, rows: Mapping[str, Mapping[str, Any]], log_ns: int) -> list[dict]:
        """``world`` → ``ned`` (so that a 3D panel in ``world`` shows up as up), then ``ned`` → ``<id>``."""
        ts = stamp(log_ns)
        transforms = [
            {
                "timestamp": ts,
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": NED_FRAME,
                "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                "rotation": NED_TO_ENU,
            }
        ]
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is None:
                continue
            transforms.append(
                {
                    "timestamp": ts,
                    "parent_frame_id": NED_FRAME,
                    "child_frame_id": agent_id,
                    "translation": _point((row["x"], row["y"], row["z"])),
                    "rotation": quaternion_from_euler(
                        float(row["phi"]), float(row["theta"]), float(row["psi"])
                    ),
                }
            )
        return transforms

    def formation_error(self, step: int, t: float, rows: Mapping[str, Mapping[str, Any]]) -> dict:
        """‖(target_x, target_y, target_z) − (x, y, z)‖ per agent [m]: the controller's own target."""
        record: dict[str, Any] = {"t": t, "step": step}
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is not None:
                delta = [float(row[f"target_{c}"]) - float(row[c]) for c in "xyz"]
                record[agent_id] = _finite_or_none(math.sqrt(sum(d * d for d in delta)))
        return record

    def solve_time(self, step: int, t: float, rows: Mapping[str, Mapping[str, Any]]) -> dict:
        record: dict[str, Any] = {"t": t, "step": step}
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is not None:
                record[agent_id] = _finite_or_none(row.get("solve_ms"))
        return record


def dumps(message: Any) -> bytes:
    """Compact JSON, through orjson: a scene is about 20 kB a step, which the standard library's
    encoder took 0.5 ms to write and orjson 0.05 ms (the same values; a small number is written
    without an exponent). A number that is not finite is written as ``null``, so the file stays
    valid JSON."""
    return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)


