"""What Foxglove draws of a run: the scene, transforms and plot channels built from telemetry.

The builder turns one control step's telemetry into the Foxglove SDK's own message types
(``foxglove.messages.SceneUpdate``, ``FrameTransforms``: protobuf, with the SDK's schemas), and
into one JSON record for the plot channel (its JSON schema is ours, ``plot_schema``). A step is
three messages (scene, transforms, plots), not one per vehicle and per plot: what a live viewer
pays for is mostly per message.
Positions are turned from NED into Foxglove's z-up ENU by the ``world`` → ``ned`` transform.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import orjson
from foxglove.messages import (
    Color,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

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
PLOT_TOPIC = "/plot"
"""One JSON record per step, a group of fields per plot: a Foxglove message path reaches a value
as ``/plot.formation_error.auv2`` (``plot_path``)."""
FORMATION_ERROR = "formation_error"
SOLVE_TIME = "solve_time"
LINK_DELAY = "link_delay"
LEADER_DISTANCE = "leader_distance"
PLOT_GROUPS = (FORMATION_ERROR, SOLVE_TIME, LINK_DELAY, LEADER_DISTANCE)
NED_FRAME = "ned"
WORLD_FRAME = "world"

CHUNK_BYTES = 64 * 1024
"""Uncompressed chunk size: about three control steps of a three-vehicle run (a step is some
a few kB in protobuf, most of it the scene), which is what a recorder killed outright loses."""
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


def plot_path(group: str, field: str) -> str:
    """The Foxglove message path of one plotted value: ``/plot.formation_error.auv2``."""
    return f"{PLOT_TOPIC}.{group}.{field}"


def plot_schema(groups: Mapping[str, tuple[Iterable[str], str]]) -> dict[str, Any]:
    """The plot record: mission time, step, then per group (name → (fields, description)) an
    object of one nullable number per field."""
    properties: dict[str, Any] = {"t": {"type": "number"}, "step": {"type": "integer", "minimum": 0}}
    for group, (fields, description) in groups.items():
        properties[group] = {
            "type": "object",
            "description": description,
            "properties": {name: {"type": ["number", "null"]} for name in fields},
        }
    return {
        "title": "swarm.plot.Step",
        "description": "one control step's plotted figures",
        "type": "object",
        "properties": properties,
        "required": ["t", "step", *groups],
    }


# ---- scene geometry ----------------------------------------------------------------------------


def stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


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


POSITION_DECIMALS = 4
"""Positions in the scene and the transforms are rounded to 0.1 mm (the recorded precision):
the trails and the reference path then compress well."""


def _xyz(p: Iterable[float]) -> tuple[float, float, float]:
    x, y, z = p
    return (
        round(float(x), POSITION_DECIMALS),
        round(float(y), POSITION_DECIMALS),
        round(float(z), POSITION_DECIMALS),
    )


def _point(p: Iterable[float]) -> Point3:
    x, y, z = _xyz(p)
    return Point3(x=x, y=y, z=z)


def _vector(p: Iterable[float]) -> Vector3:
    x, y, z = _xyz(p)
    return Vector3(x=x, y=y, z=z)


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _quaternion(q: Mapping[str, float] | None = None) -> Quaternion:
    q = q or {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    return Quaternion(x=q["x"], y=q["y"], z=q["z"], w=q["w"])


def _pose(position: Iterable[float], orientation: Mapping[str, float] | None = None) -> Pose:
    return Pose(position=_vector(position), orientation=_quaternion(orientation))


def _sphere(centre: Iterable[float], diameter: float, color: Color) -> SpherePrimitive:
    d = round(float(diameter), 6)
    return SpherePrimitive(pose=_pose(centre), size=Vector3(x=d, y=d, z=d), color=color)


LINE_STRIP, LINE_LOOP, LINE_LIST = (
    LinePrimitiveLineType.LineStrip,
    LinePrimitiveLineType.LineLoop,
    LinePrimitiveLineType.LineList,
)


_ORIGIN = _pose((0.0, 0.0, 0.0))
_NO_TRANSLATION = Vector3(x=0.0, y=0.0, z=0.0)
_NED_IN_WORLD = _quaternion(NED_TO_ENU)


def _line(kind: LinePrimitiveLineType, points: list[Point3], thickness: float, color: Color) -> LinePrimitive:
    return LinePrimitive(
        type=kind,
        pose=_ORIGIN,
        thickness=thickness,
        scale_invariant=True,
        points=points,
        color=color,
    )


_FOREVER = Duration(sec=0, nsec=0)


def _pairs(metadata: Mapping[str, str]) -> list[KeyValuePair]:
    return [KeyValuePair(key=k, value=v) for k, v in metadata.items()]


def _entity(entity_id: str, ts: Timestamp, metadata: list[KeyValuePair], **primitives) -> SceneEntity:
    """``metadata``: the entity's key-value pairs (``_pairs``), which the entities of one step
    share (the SDK copies them into each)."""
    return SceneEntity(
        timestamp=ts,
        frame_id=NED_FRAME,
        id=entity_id,
        lifetime=_FOREVER,
        frame_locked=False,
        metadata=metadata,
        **primitives,
    )


def link_field(sender: str, receiver: str) -> str:
    """The link-delay plot's field of a link: ``auv1_to_auv2`` (a plain name, which a Foxglove
    message path reaches as ``/plot.link_delay.auv1_to_auv2``)."""
    return f"{sender}_to_{receiver}"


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
        self.trails: dict[str, deque[tuple[float, Point3]]] = {a: deque() for a in self.order}
        self.last_delivery: dict[tuple[str, str], float] = {}
        samples = np.arange(0.0, mission.duration_s + 1e-9, REFERENCE_SAMPLE_S)
        if samples[-1] < mission.duration_s:
            samples = np.append(samples, mission.duration_s)
        self.reference_path = [_point(pose[:3]) for pose in mission.reference_along(samples)[0]]
        # What a step's scene shares with the last one, built once: the SDK copies a primitive
        # into each message, so one object serves every step, and the recorder builds only what
        # moved.
        self._styles = {
            a: (_color(rgb), _color(rgb, 0.2), _color(rgb, 0.8), _color(rgb, 0.7))
            for a, rgb in self.colors.items()
        }
        """Agent → colours of its box and label, safety sphere, target and trail."""
        self._box = Vector3(x=BLUEROV2_SIZE_M[0], y=BLUEROV2_SIZE_M[1], z=BLUEROV2_SIZE_M[2])
        self._reference_line = _line(LINE_STRIP, self.reference_path, 1.5, _color((0.9, 0.9, 0.9), 0.6))
        self._obstacle_color = _color((0.75, 0.2, 0.2), 0.6)
        self._link_color = _color((0.2, 0.9, 0.4), 0.9)
        self._obstacles: dict[int, tuple[tuple[float, float, float, float], SpherePrimitive]] = {}
        """Obstacle index → (rounded centre and radius, its sphere) as last drawn: a still
        obstacle's sphere is drawn again from it."""
        self.links = [link_field(a, b) for a in self.order for b in self.order if a != b]
        self.leaders = {v.id: v.leader for v in mission.team if v.leader is not None}
        """Follower → its leader: the pairs of the leader-distance plot."""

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
    def scene_update(
        self, step: int, t: float, rows: Mapping[str, Mapping[str, Any]], log_ns: int
    ) -> SceneUpdate:
        """The ``foxglove.SceneUpdate`` of one control step (frame ``ned``): every vehicle (a box
        at its true pose, its safety sphere, its controller target, its trail, its label), the
        obstacles at t, AUV1's reference path, and the acoustic links up."""
        ts = stamp(log_ns)
        info = _pairs({"t": f"{t:.3f}", "step": str(step)})
        entities = []
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is None:
                continue
            body_color, safety_color, target_color, trail_color = self._styles[agent_id]
            position = (row["x"], row["y"], row["z"])
            orientation = quaternion_from_euler(float(row["phi"]), float(row["theta"]), float(row["psi"]))
            label_at = (row["x"], row["y"], float(row["z"]) - 0.8)  # above it: up is −z in NED
            status = _pairs({"mode": str(row.get("mode", "")), "status": str(row.get("status", ""))})
            entities.append(
                _entity(
                    f"vehicle/{agent_id}",
                    ts,
                    info + status,
                    cubes=[
                        CubePrimitive(pose=_pose(position, orientation), size=self._box, color=body_color)
                    ],
                    texts=[
                        TextPrimitive(
                            pose=_pose(label_at),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=body_color,
                            text=agent_id,
                        )
                    ],
                )
            )
            entities.append(
                _entity(
                    f"safety/{agent_id}",
                    ts,
                    info,
                    spheres=[_sphere(position, 2 * self.r_rb, safety_color)],
                )
            )
            target = (row["target_x"], row["target_y"], row["target_z"])
            if all(_finite_or_none(v) is not None for v in target):
                entities.append(
                    _entity(f"target/{agent_id}", ts, info, spheres=[_sphere(target, 0.15, target_color)])
                )
            trail = [p for _, p in self.trails.get(agent_id, ())] + [_point(position)]
            entities.append(
                _entity(f"trail/{agent_id}", ts, info, lines=[_line(LINE_STRIP, trail, 2.0, trail_color)])
            )
        for j, (centre, radius) in enumerate(self.mission.obstacle_spheres(t)):
            entities.append(
                _entity(
                    f"obstacle/{j}",
                    ts,
                    info + _pairs({"radius_m": f"{radius:g}"}),
                    spheres=[self._obstacle_sphere(j, centre, radius)],
                )
            )
        entities.append(
            _entity("reference", ts, info + _pairs({"of": self.mission.head}), lines=[self._reference_line])
        )
        link_points = []
        for a, b in self.links_up(t):
            if a in rows and b in rows:
                link_points += [_point(rows[a][c] for c in "xyz"), _point(rows[b][c] for c in "xyz")]
        entities.append(
            _entity(
                "links",
                ts,
                info + _pairs({"window_s": f"{LINK_WINDOW_S:g}"}),
                lines=[_line(LINE_LIST, link_points, 2.0, self._link_color)] if link_points else [],
            )
        )
        return SceneUpdate(deletions=[], entities=entities)

    def _obstacle_sphere(self, j: int, centre: Iterable[float], radius: float) -> SpherePrimitive:
        """Obstacle j's sphere: the last one drawn while it has not moved or changed size."""
        drawn = (*_xyz(centre), radius)
        last = self._obstacles.get(j)
        if last is not None and last[0] == drawn:
            return last[1]
        sphere = _sphere(drawn[:3], 2 * radius, self._obstacle_color)
        self._obstacles[j] = (drawn, sphere)
        return sphere

    def frame_transforms(self, rows: Mapping[str, Mapping[str, Any]], log_ns: int) -> FrameTransforms:
        """``world`` → ``ned`` (so that a 3D panel in ``world`` shows up as up), then ``ned`` → ``<id>``,
        in one message."""
        ts = stamp(log_ns)
        transforms = [
            FrameTransform(
                timestamp=ts,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=NED_FRAME,
                translation=_NO_TRANSLATION,
                rotation=_NED_IN_WORLD,
            )
        ]
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is None:
                continue
            transforms.append(
                FrameTransform(
                    timestamp=ts,
                    parent_frame_id=NED_FRAME,
                    child_frame_id=agent_id,
                    translation=_vector((row["x"], row["y"], row["z"])),
                    rotation=_quaternion(
                        quaternion_from_euler(float(row["phi"]), float(row["theta"]), float(row["psi"]))
                    ),
                )
            )
        return FrameTransforms(transforms=transforms)

    def plots(
        self,
        step: int,
        t: float,
        rows: Mapping[str, Mapping[str, Any]],
        delays: Mapping[str, float | None],
    ) -> dict[str, Any]:
        """The plot record of one step (``plot_schema``); ``delays``: link field → age [s] of the
        broadcast its receiver took this step."""
        return {
            "t": t,
            "step": step,
            FORMATION_ERROR: self.formation_error(rows),
            SOLVE_TIME: self.solve_time(rows),
            LINK_DELAY: dict(delays),
            LEADER_DISTANCE: self.leader_distance(rows),
        }

    def leader_distance(self, rows: Mapping[str, Mapping[str, Any]]) -> dict[str, float | None]:
        """Each follower's true distance to its leader [m] (field ``<follower>``), with d_c beside
        them (field ``d_c``): the connectivity the controller is to keep."""
        record: dict[str, Any] = {"d_c": self.mission.communication_range_m}
        for follower, leader in self.leaders.items():
            a, b = rows.get(follower), rows.get(leader)
            if a is not None and b is not None:
                delta = [float(a[c]) - float(b[c]) for c in "xyz"]
                record[follower] = _finite_or_none(math.sqrt(sum(d * d for d in delta)))
        return record

    def formation_error(self, rows: Mapping[str, Mapping[str, Any]]) -> dict[str, float | None]:
        """‖(target_x, target_y, target_z) − (x, y, z)‖ per agent [m]: the controller's own target."""
        record: dict[str, Any] = {}
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is not None:
                delta = [float(row[f"target_{c}"]) - float(row[c]) for c in "xyz"]
                record[agent_id] = _finite_or_none(math.sqrt(sum(d * d for d in delta)))
        return record

    def solve_time(self, rows: Mapping[str, Mapping[str, Any]]) -> dict[str, float | None]:
        """The NMPC step's wall time per agent [ms]."""
        record: dict[str, Any] = {}
        for agent_id in self.order:
            row = rows.get(agent_id)
            if row is not None:
                record[agent_id] = _finite_or_none(row.get("solve_ms"))
        return record


def dumps(message: Any) -> bytes:
    """Compact JSON, through orjson: a scene is about 20 kB a step, which orjson writes about ten
    times faster than the standard library's encoder (the same values; a small number is written
    without an exponent). A number that is not finite is written as ``null``, so the file stays
    valid JSON."""
    return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
