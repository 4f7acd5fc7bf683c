"""What a finished run leaves, checked alike by the tests that make one: its time series' state
columns, its run.mcap (the Foxglove SDK's schemas, read back with the ``mcap`` reader) and
``swarm replay`` of it."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from swarm import wire
from swarm.mission import Mission, load_mission
from swarm.results import SUMMARY_FILE, TIMESERIES_DIR, load_run
from swarm.results.scene import PLOT_TOPIC, SCENE_TOPIC
from swarm.wire.keys import RECORDER_ID
from tests.support.protobuf import decode
from tests.support.repo import REPO_ROOT, SWARM_CLI

STATE_COLUMNS = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
"""The state's columns in a vehicle's time series."""

def simulate_and_run(mission: Mission, path: Path, out: Path, columns: tuple[str, ...]) -> tuple[Any, Any]:
    """``swarm simulate`` into ``out/simulate`` and a lockstep ``swarm run`` into ``out/run`` of
    the same mission file: every process ends cleanly, every agent records every step, and each
    of ``columns`` is equal in both to 1e-6. Returns (the simulation's result, the run's outcome)
    for the caller's own checks."""
    from swarm.runtime.launcher import run_swarm
    from swarm.sim.simulate import simulate

    simulated = simulate(mission, out / "simulate", mission_path=path)
    outcome = run_swarm(mission, path, out / "run")
    assert all(code == 0 for code in outcome.exit_codes.values()), outcome.exit_codes
    assert outcome.steps_recorded == {a: mission.n_steps for a in mission.chain_order()}
    reference, run = load_run(out / "simulate").agents, load_run(out / "run").agents
    for agent_id in mission.chain_order():
        for column in columns:
            np.testing.assert_allclose(run[agent_id][column], reference[agent_id][column], rtol=0, atol=1e-6)
    return simulated, outcome


_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "number": (int, float),
    "integer": (int,),
    "string": (str,),
    "boolean": (bool,),
    "null": (type(None),),
}


def check_schema(instance: Any, schema: dict[str, Any], where: str = "$") -> None:
    """The part of JSON Schema the Foxglove schemas use (type, properties, required, items,
    oneOf of consts), plus: no property the schema does not name (a misspelt field name fails)."""
    if "oneOf" in schema:
        assert any(instance == option["const"] for option in schema["oneOf"]), f"{where}: {instance!r}"
        return
    kinds = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
    ok = any(
        isinstance(instance, _TYPES[k]) and not (k in ("number", "integer") and isinstance(instance, bool))
        for k in kinds
    )
    assert ok, f"{where}: {instance!r} is not {kinds}"
    if isinstance(instance, float):
        assert math.isfinite(instance), f"{where}: not finite"
    if isinstance(instance, dict):
        properties = schema.get("properties", {})
        missing = [name for name in schema.get("required", []) if name not in instance]
        assert not missing, f"{where}: missing {missing}"
        unknown = sorted(set(instance) - set(properties))
        assert not unknown, f"{where}: fields {unknown} not in {schema.get('title', 'the schema')}"
        for name, value in instance.items():
            check_schema(value, properties[name], f"{where}.{name}")
    if isinstance(instance, list):
        for i, item in enumerate(instance):
            check_schema(item, schema["items"], f"{where}[{i}]")


def decode_foxglove(schema: Any, data: bytes) -> dict[str, Any]:
    """A message of one of the SDK's protobuf schemas (an MCAP schema record or a
    ``foxglove.Schema``) as a dict, every field filled in."""
    assert schema.encoding == "protobuf", schema.encoding
    return decode(schema.name, bytes(schema.data), bytes(data))


def check_recording(recorded_run: Path) -> None:
    """run.mcap: a SceneUpdate per control step (±1 %), telemetry and truth channels per vehicle,
    the mission as metadata and attachment, the summary attached."""
    mission = load_mission(recorded_run / "mission.yaml")
    n_steps = mission.n_steps
    with open(recorded_run / "run.mcap", "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        by_topic = {channel.topic: channel for channel in summary.channels.values()}
        scene = by_topic[SCENE_TOPIC]
        assert summary.schemas[scene.schema_id].name == "foxglove.SceneUpdate"
        assert summary.schemas[scene.schema_id].encoding == "protobuf"
        assert scene.message_encoding == "protobuf"
        assert abs(counts[scene.id] - n_steps) <= max(1, round(0.01 * n_steps))
        assert summary.schemas[by_topic["/tf"].schema_id].name == "foxglove.FrameTransforms"
        for topic in ("/tf", PLOT_TOPIC):  # one message per step each
            assert counts[by_topic[topic].id] == counts[scene.id], topic
        assert by_topic[PLOT_TOPIC].message_encoding == "json"
        for agent_id in mission.chain_order():
            for topic in (f"telemetry/{agent_id}", f"truth/{agent_id}"):
                assert by_topic[topic].message_encoding == "msgpack"
                assert counts[by_topic[topic].id] == n_steps, topic
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["mission"]["yaml"] == (recorded_run / "mission.yaml").read_text()
        assert metadata["recorder"]["summary_attached"] == "true"
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        assert attachments["mission.yaml"].decode() == (recorded_run / "mission.yaml").read_text()
        assert attachments["summary.json"] == (recorded_run / SUMMARY_FILE).read_bytes()
        for _, channel, message in reader.iter_messages(topics=["telemetry/auv2"]):
            decoded = wire.decode(message.data)
            assert isinstance(decoded, wire.Telemetry) and channel.metadata["key"].endswith("/telemetry/auv2")
            break
        steps = []
        for schema, _, message in reader.iter_messages(topics=[SCENE_TOPIC]):
            scene = decode_foxglove(schema, message.data)
            (vehicle,) = [e for e in scene["entities"] if e["id"] == f"vehicle/{mission.head}"]
            steps.append(int({kv["key"]: kv["value"] for kv in vehicle["metadata"]}["step"]))
        assert steps == list(range(len(steps))), "a scene per step, in order"
        for schema, _, message in reader.iter_messages(topics=[PLOT_TOPIC]):
            check_schema(json.loads(message.data), json.loads(schema.data))
    live = json.loads((recorded_run / SUMMARY_FILE).read_text())
    assert RECORDER_ID in live["processes"]


def check_replay(recorded_run: Path, replayed: Path) -> None:
    """``swarm replay`` of run.mcap gives back the live summary and time series, byte for byte."""
    argv = [*SWARM_CLI, "replay", str(recorded_run / "run.mcap"), "--out", str(replayed), "--no-plots"]
    done = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "equals the recorded one" in done.stderr
    live = json.loads((recorded_run / SUMMARY_FILE).read_text())
    again = json.loads((replayed / SUMMARY_FILE).read_text())
    for key in ("mission", "team", "agents", "links", "process_stats", "mode"):
        assert again[key] == live[key], key
    live_files = sorted(p.name for p in (recorded_run / TIMESERIES_DIR).glob("*.csv"))
    assert live_files == ["auv1.csv", "auv2.csv", "auv3.csv", "obstacles.csv"]
    for name in live_files:
        assert (replayed / TIMESERIES_DIR / name).read_bytes() == (
            recorded_run / TIMESERIES_DIR / name
        ).read_bytes()
    report = subprocess.run(
        [*SWARM_CLI, "report", str(replayed)], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300
    )
    assert report.returncode == 0, report.stderr[-3000:]
    assert (replayed / "trajectories_3d.png").exists()
