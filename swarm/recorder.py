"""The recorder (``swarm record``, started by ``swarm run``): the whole run as it travelled, in one MCAP.

It subscribes to the run's whole key space (``swarm/<run>/**``) and streams ``DIR/run.mcap``:

- every message exactly as it travelled, on one channel per key: the topic is the key without
  its ``swarm/<run>/`` prefix (``telemetry/auv1``, ``acoustic/rx/auv2``, ``clock/tick``, …; the
  full key is in the channel's metadata), message encoding ``msgpack`` (``swarm.wire``), no
  schema. ``log_time`` is the wall-clock receive time [ns since the Unix epoch];
  ``publish_time`` is the message's mission time t [ns] (0 for a message that fails to decode,
  which is still recorded and counted);
- what Foxglove draws, in Foxglove's JSON schemas (schema encoding ``jsonschema``, message
  encoding ``json``): ``/scene`` (``foxglove.SceneUpdate``), one message per control step, sent
  when every agent's telemetry of that step has arrived; ``/tf`` (``foxglove.FrameTransform``):
  ``ned`` → ``<id>`` per vehicle and ``world`` → ``ned`` (NED turned into Foxglove's z-up ENU),
  every step; plain JSON channels for plots: ``/plot/formation_error``, ``/plot/solve_time``,
  ``/plot/link_delay``. Their ``log_time`` is the receive time of the telemetry that completed
  the step, their ``publish_time`` the step's mission time; header timestamps are the log time,
  so that they agree with Foxglove's playback clock (mission time is a field of every plot
  message and in each entity's metadata);
- the mission: its YAML text as metadata ``mission`` (key ``yaml``) and as the attachment
  ``mission.yaml``, written first; run facts as metadata ``run``; at the end the launcher's
  ``summary.json`` as an attachment (handed over on ``swarm/<run>/recorder/summary``, see
  ``swarm.run``) and the recorder's own counters as metadata ``recorder``.

The file is written as the run goes: chunks of ``CHUNK_BYTES`` (zstd), the file flushed to the
OS twice a second. SIGTERM or the coordinator's stop tick end it properly (``finish()``: summary
section, indexes, footer). A recorder killed outright leaves a file without a summary section:
every chunk completed before the kill is readable by a streaming reader (``swarm replay`` does
so and says the recording is truncated), only the chunk being filled (and the last ``BATCH_S``
of samples, still queued) is lost.
"""

from __future__ import annotations

import math
import queue
import sys
import time
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from swarm import wire
from swarm.bus import BusConfig
from swarm.keys import Keys
from swarm.mission import Mission
from swarm.node import Node, in_receiving_thread
from swarm.priority import yield_cpu
from swarm.world import obstacles_at

RECORDER_ID = "recorder"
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
        for j, obstacle in enumerate(obstacles_at(self.mission, t)):
            entities.append(
                _entity(
                    f"obstacle/{j}",
                    ts,
                    {**info, "radius_m": f"{obstacle.radius:g}"},
                    spheres=[_sphere(obstacle.position, 2 * obstacle.radius, _color((0.75, 0.2, 0.2), 0.6))],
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


# ---- the file ----------------------------------------------------------------------------------


class McapRecording:
    """One run's MCAP file, written as messages come (no Zenoh here: ``record`` takes raw samples)."""

    def __init__(
        self,
        path: Path,
        mission: Mission,
        mission_text: str,
        keys: Keys,
        run_info: Mapping[str, str] | None = None,
        chunk_bytes: int = CHUNK_BYTES,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.mission = mission
        self.keys = keys
        self.order = mission.chain_order()
        self.builder = SceneBuilder(mission)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="dnmpc-swarm recorder (mcap-python)")
        now = time.time_ns()
        self._writer.add_metadata(MISSION_METADATA, {"yaml": mission_text, "name": mission.name})
        self._writer.add_metadata(
            RUN_METADATA, {"run_id": keys.run_id, "prefix": keys.prefix, **(run_info or {})}
        )
        self._writer.add_attachment(now, now, MISSION_ATTACHMENT, "application/yaml", mission_text.encode())
        self._channels: dict[str, int] = {}
        scene = self._writer.register_schema("foxglove.SceneUpdate", "jsonschema", dumps(SCENE_UPDATE_SCHEMA))
        tf = self._writer.register_schema(
            "foxglove.FrameTransform", "jsonschema", dumps(FRAME_TRANSFORM_SCHEMA)
        )
        self._scene = self._writer.register_channel(SCENE_TOPIC, "json", scene)
        self._tf = self._writer.register_channel(TF_TOPIC, "json", tf)
        links = self.builder.links
        plots = {
            FORMATION_ERROR_TOPIC: ("swarm.plot.FormationError", self.order, "controller target error [m]"),
            SOLVE_TIME_TOPIC: ("swarm.plot.SolveTime", self.order, "NMPC solve time [ms]"),
            LINK_DELAY_TOPIC: (
                "swarm.plot.LinkDelay",
                links,
                "age of each delivered broadcast when its receiver's step takes it [s], per link",
            ),
        }
        self._plots = {}
        for topic, (title, fields, description) in plots.items():
            schema = self._writer.register_schema(
                title, "jsonschema", dumps(plot_schema(title, fields, description))
            )
            self._plots[topic] = self._writer.register_channel(topic, "json", schema)
        # Telemetry per agent, until every agent has reached a step.
        self._pending: dict[str, dict[int, dict]] = {a: {} for a in self.order}
        self._last_step = dict.fromkeys(self.order, -1)
        self._carry: dict[str, dict] = {}
        self._delays: dict[int, dict[str, float]] = {}
        self.next_scene_step = 0
        self.stop_seen = False
        self.stats_seen: set[str] = set()
        self.summary_attached = False
        self.counts: Counter[str] = Counter()
        self._closed = False
        self._flushed_at = time.monotonic()
        self.flush()

    @property
    def expected_stats(self) -> set[str]:
        return {"coordinator/coordinator", "emulator/emulator"} | {f"agent/{a}" for a in self.order}

    def topic_of(self, key: str) -> str:
        prefix = self.keys.prefix + "/"
        return key[len(prefix) :] if key.startswith(prefix) else key

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._writer.register_channel(
                self.topic_of(key),
                RAW_ENCODING,
                0,
                {"key": key, "wire_schema_version": str(wire.SCHEMA_VERSION)},
            )
            self._channels[key] = channel
        return channel

    def record(self, key: str, payload: bytes, log_ns: int) -> None:
        """One sample as it travelled; then what it means for the scene."""
        try:
            message: wire.RuntimeMessage | None = wire.decode(payload)
        except wire.WireError:
            message = None
            self.counts["invalid"] += 1
        publish_ns = int(round(max(message.t, 0.0) * 1e9)) if message is not None else 0
        self._writer.add_message(self._channel(key), log_ns, payload, publish_ns)
        self.counts["messages"] += 1
        self.counts["bytes"] += len(payload)
        if message is None:
            return
        try:
            self._interpret(key, message, log_ns)
        except (KeyError, TypeError, ValueError) as exc:  # a row the scene cannot use: keep recording
            self.counts["scene_errors"] += 1
            if self.counts["scene_errors"] == 1:
                print(f"recorder: cannot draw {key}: {type(exc).__name__}: {exc}", file=sys.stderr)

    def _interpret(self, key: str, message: wire.RuntimeMessage, log_ns: int) -> None:
        source = Keys.last_chunk(key)
        if isinstance(message, wire.Telemetry):
            if key == self.keys.telemetry(message.sender) and message.sender in self._pending:
                self._on_telemetry(message, log_ns)
        elif isinstance(message, wire.Delivery):
            if key == self.keys.rx(source) and source == message.receiver:
                self._on_delivery(message)
        elif isinstance(message, wire.Tick):
            if key == self.keys.tick and message.stop:
                self.stop_seen = True
        elif isinstance(message, wire.Stats):
            role = key.split("/")[-2]
            self.stats_seen.add(f"{role}/{message.sender}")

    def _on_delivery(self, message: wire.Delivery) -> None:
        for sender, payload in message.items:
            self.builder.note_delivery(sender, message.receiver, message.t)
            try:
                broadcast = wire.decode(payload)
            except wire.WireError:
                continue
            age = round(message.t - broadcast.t, 9)  # mission times: k·dt, rounded to whole ns
            self._delays.setdefault(message.step, {})[f"{sender}->{message.receiver}"] = age

    def _on_telemetry(self, message: wire.Telemetry, log_ns: int) -> None:
        agent_id = message.sender
        if message.step < self.next_scene_step or message.step <= self._last_step[agent_id]:
            self.counts["telemetry_out_of_order"] += 1
            return
        self._pending[agent_id][message.step] = dict(message.row)
        self._last_step[agent_id] = message.step
        while min(self._last_step.values()) >= self.next_scene_step:
            step = self.next_scene_step
            self.next_scene_step += 1  # first: a step that cannot be drawn is not retried
            self._emit_step(step, log_ns)

    def _emit_step(self, step: int, log_ns: int) -> None:
        rows = {}
        for agent_id in self.order:
            row = self._pending[agent_id].pop(step, None) or self._carry.get(agent_id)
            if row is not None:
                rows[agent_id] = self._carry[agent_id] = row
        t = (
            float(rows[self.order[0]]["t"])
            if self.order[0] in rows
            else step * self.mission.timing.control_dt_s
        )
        publish_ns = int(round(max(t, 0.0) * 1e9))
        builder = self.builder
        builder.advance(t, rows)
        self._writer.add_message(
            self._scene, log_ns, dumps(builder.scene_update(step, t, rows, log_ns)), publish_ns
        )
        for transform in builder.frame_transforms(rows, log_ns):
            self._writer.add_message(self._tf, log_ns, dumps(transform), publish_ns)
        self._writer.add_message(
            self._plots[FORMATION_ERROR_TOPIC],
            log_ns,
            dumps(builder.formation_error(step, t, rows)),
            publish_ns,
        )
        self._writer.add_message(
            self._plots[SOLVE_TIME_TOPIC], log_ns, dumps(builder.solve_time(step, t, rows)), publish_ns
        )
        delays: dict[str, Any] = {"t": t, "step": step}
        for s in sorted(d for d in self._delays if d <= step):
            delays.update({link: _finite_or_none(v) for link, v in self._delays.pop(s).items()})
        self._writer.add_message(self._plots[LINK_DELAY_TOPIC], log_ns, dumps(delays), publish_ns)
        self.counts["scenes"] += 1

    def attach_summary(self, text: bytes) -> None:
        now = time.time_ns()
        self._writer.add_attachment(now, now, SUMMARY_ATTACHMENT, "application/json", bytes(text))
        self.summary_attached = True

    def flush(self, every_s: float = 0.0) -> None:
        """Hand what is written to the OS (at most every ``every_s``)."""
        if time.monotonic() - self._flushed_at >= every_s:
            self._file.flush()
            self._flushed_at = time.monotonic()

    def close(self, extra: Mapping[str, Any] | None = None) -> None:
        """Write the recorder's counters, the summary section and the footer; closing twice is harmless."""
        if self._closed:
            return
        self._closed = True
        counters = {k: str(v) for k, v in sorted(self.counts.items())}
        counters.update({k: str(v) for k, v in (extra or {}).items()})
        counters["channels"] = str(len(self._channels))
        counters["steps"] = str(self.next_scene_step)
        counters["summary_attached"] = str(self.summary_attached).lower()
        try:
            self._writer.add_metadata(RECORDER_METADATA, counters)
            self._writer.finish()
        finally:
            self._file.close()


# ---- the process -------------------------------------------------------------------------------


RECORDER_NICENESS = 10
BATCH_S = 0.05
"""The recorder takes what has arrived, then sleeps this long: it wakes 20 times a second instead
of once per message (some 16 a control step), which on a 2-core machine is CPU the vehicles get
back (paper mission: about 0.5 s of the recorder's 4-5 s). Samples wait in its queue meanwhile."""


def _yield_cpu() -> None:
    """Once subscribed, run at a lower CPU priority: nobody waits for the recorder after the first
    tick, so on a busy machine it takes the gaps the lockstep leaves (it needs a few ms a step)
    rather than time from the solvers. Its queue absorbs the delay. Where it leads its session
    (``swarm run`` starts it in one of its own), the session's autogroup is lowered too."""
    yield_cpu(RECORDER_NICENESS)


def run_recorder(
    mission: Mission,
    mission_path: Path,
    keys: Keys,
    bus: BusConfig,
    out_dir: Path,
    realtime: bool = False,
    await_summary_s: float = 0.0,
) -> int:
    """Record the run until its stop tick (then wait for the stats, or for the launcher's summary
    when ``await_summary_s`` > 0), or until SIGTERM; finish the file in every case."""
    mission_text = Path(mission_path).read_text(encoding="utf-8")
    samples: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
    cpu_started = time.process_time()
    run_info = {"mode": "realtime" if realtime else "lockstep", "started_ns": str(time.time_ns())}
    with Node("recorder", RECORDER_ID, keys, bus) as node:
        recording = McapRecording(Path(out_dir) / RECORDING_FILE, mission, mission_text, keys, run_info)
        handover = keys.recorder_summary
        summary_done = False
        subscriber = node.session.declare_subscriber(
            keys.all,
            in_receiving_thread(
                lambda s: samples.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns()))
            ),
        )
        reason = "stopped by signal"

        def take(item: tuple[str, bytes, int]) -> None:
            nonlocal summary_done
            key, payload, log_ns = item
            if key == handover:
                if payload and not recording.summary_attached:
                    recording.attach_summary(payload)
                summary_done = True
            else:
                recording.record(key, payload, log_ns)

        try:
            node.announce()
            _yield_cpu()
            stop_at: float | None = None
            while not node.stopping:
                try:
                    take(samples.get(timeout=0.1))
                    while True:
                        take(samples.get_nowait())
                except queue.Empty:
                    pass
                recording.flush(FLUSH_EVERY_S)
                if summary_done:
                    reason = "summary received"
                    break
                if recording.stop_seen and stop_at is None:
                    stop_at = time.monotonic()
                if stop_at is not None:
                    waited = time.monotonic() - stop_at
                    if await_summary_s > 0 and waited > await_summary_s:
                        reason = f"no summary {await_summary_s:g} s after the stop tick"
                        break
                    if await_summary_s <= 0 and (
                        recording.expected_stats <= recording.stats_seen or waited > STATS_GRACE_S
                    ):
                        reason = "stop tick and stats"
                        break
                time.sleep(BATCH_S)
            deadline = time.monotonic() + (SUMMARY_DRAIN_S if not node.stopping else 0.0)
            while True:  # what is already in the queue, and late messages for a moment
                try:
                    take(samples.get(timeout=max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    break
        finally:
            subscriber.undeclare()
            while True:
                try:
                    take(samples.get_nowait())
                except queue.Empty:
                    break
            recording.close({"cpu_s": f"{time.process_time() - cpu_started:.3f}", "ended_by": reason})
        counts = dict(recording.counts)
        print(
            f"recorder: {reason}; {counts.get('messages', 0)} messages, {recording.next_scene_step} steps, "
            f"{counts.get('invalid', 0)} invalid, summary "
            f"{'attached' if recording.summary_attached else 'absent'} -> {recording.path}",
            file=sys.stderr,
        )
    return 0
