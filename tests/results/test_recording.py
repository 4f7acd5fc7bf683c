"""The recorder (run.mcap) and replay: the Foxglove scene builder, a file cut short by a kill, and
a real `swarm run` whose recording alone gives back its time series and summary."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from swarm import wire
from swarm.mission import Mission, load_mission
from swarm.results import AGENT_COLUMNS
from swarm.results.recording import McapRecording
from swarm.results.replay import read_recording
from swarm.results.scene import (
    SCENE_TOPIC,
    SceneBuilder,
    quaternion_from_euler,
)
from swarm.runtime.launcher import process_commands
from swarm.sim.world import obstacles_at
from swarm.wire.keys import RECORDER_ID, Keys
from tests.support.repo import PAPER, REPO_ROOT, SWARM_CLI
from tests.support.runs import check_recording, check_replay, decode_foxglove


def telemetry_row(step: int, t: float, position: tuple[float, float, float], yaw: float = 0.0) -> dict:
    row: dict[str, float | str] = dict.fromkeys(AGENT_COLUMNS, 0.0)
    row.update(step=float(step), t=t, x=position[0], y=position[1], z=position[2], psi=yaw)
    row.update(target_x=position[0] + 3.0, target_y=position[1] + 4.0, target_z=position[2])
    row.update(status="Solve_Succeeded", mode="track", solve_ms=150.0, leader_msg_age_s=math.nan)
    return row


def test_scene_update_has_every_entity_at_its_size_in_the_sdks_schemas(
    paper_mission: Mission,
) -> None:
    mission = paper_mission
    builder = SceneBuilder(mission)
    positions = {"auv1": (-3.0, -3.0, -3.0), "auv2": (0.0, 0.0, 0.0), "auv3": (0.0, -7.0, 1.0)}
    t = 0.0
    for k in range(40):  # 4 s: the trails get a point every 0.5 s
        t = 0.1 * k
        rows = {a: telemetry_row(k, t, (p[0] + 0.5 * t, p[1], p[2])) for a, p in positions.items()}
        builder.advance(t, rows)
    builder.note_delivery("auv1", "auv2", t - 0.1)
    builder.note_delivery("auv3", "auv2", t - 2.0)  # older than the 1 s window: not drawn
    update = builder.scene_update(39, t, rows, log_ns=1_700_000_000_123_456_789)
    scene = decode_foxglove(update.get_schema(), update.encode())
    entities = {e["id"]: e for e in scene["entities"]}
    for agent_id in positions:
        for kind in ("vehicle", "safety", "target", "trail"):
            assert f"{kind}/{agent_id}" in entities
        (cube,) = entities[f"vehicle/{agent_id}"]["cubes"]
        position = cube["pose"]["position"]
        assert [position[c] for c in "xyz"] == pytest.approx([rows[agent_id][c] for c in "xyz"], abs=1e-4)
        (sphere,) = entities[f"safety/{agent_id}"]["spheres"]
        r_rb = mission.controller.safety_radius_m
        assert sphere["size"] == {"x": 2 * r_rb, "y": 2 * r_rb, "z": 2 * r_rb}
        assert sphere["color"]["a"] < 0.5, "safety spheres are translucent"
        (trail,) = entities[f"trail/{agent_id}"]["lines"]
        assert trail["type"] == 0 and len(trail["points"]) == 8 + 1  # 0, 0.5, …, 3.5 s, then now
    for j, obstacle in enumerate(obstacles_at(mission, t)):
        (sphere,) = entities[f"obstacle/{j}"]["spheres"]
        assert sphere["size"]["x"] == pytest.approx(2 * obstacle.radius)
        assert sphere["pose"]["position"]["x"] == pytest.approx(obstacle.position[0], abs=1e-4)
    (reference,) = entities["reference"]["lines"]
    assert len(reference["points"]) == int(mission.duration_s / 0.5) + 1
    assert reference["points"][0] == {"x": -3.0, "y": -3.0, "z": 2.0}  # η_r(0) of the paper
    (links,) = entities["links"]["lines"]
    assert links["type"] == 2 and len(links["points"]) == 2, "one link up: auv1-auv2"
    assert entities["vehicle/auv1"]["timestamp"] == {"seconds": 1_700_000_000, "nanos": 123_456_789}
    assert all(e["frame_id"] == "ned" for e in scene["entities"])

    message = builder.frame_transforms(rows, 5)
    transforms = decode_foxglove(message.get_schema(), message.encode())["transforms"]
    assert transforms[1]["translation"] == {c: round(rows["auv1"][c], 4) for c in "xyz"}
    assert [(f["parent_frame_id"], f["child_frame_id"]) for f in transforms] == [
        ("world", "ned"),
        ("ned", "auv1"),
        ("ned", "auv2"),
        ("ned", "auv3"),
    ]
    plots = builder.plots(39, t, rows, {"auv1_to_auv2": 0.3})
    assert (plots["t"], plots["step"], plots["link_delay"]) == (t, 39, {"auv1_to_auv2": 0.3})
    error = plots["formation_error"]
    assert error["auv2"] == pytest.approx(5.0)
    distance = plots["leader_distance"]
    assert distance["d_c"] == mission.communication_range_m and "auv1" not in distance
    assert distance["auv3"] == pytest.approx(math.dist(positions["auv3"], positions["auv2"]))


def test_scenes_of_consecutive_steps_draw_each_steps_own_obstacles_and_metadata(
    paper_mission: Mission,
) -> None:
    """A step's scene reuses what has not changed since the last (a still obstacle's sphere):
    a moving obstacle is still drawn where it is at each step, and every entity carries its
    own step's time."""
    mission = paper_mission
    moving = [j for j, ob in enumerate(mission.obstacles) if any(ob.velocity)]
    still = [j for j, ob in enumerate(mission.obstacles) if not any(ob.velocity)]
    assert moving and still, "the paper mission has both"
    builder = SceneBuilder(mission)
    rows = {a: telemetry_row(0, 0.0, (float(i), 0.0, 0.0)) for i, a in enumerate(mission.chain_order())}
    for step, t in ((0, 0.0), (50, 5.0), (100, 10.0)):
        update = builder.scene_update(step, t, rows, log_ns=1_000 + step)
        entities = {e["id"]: e for e in decode_foxglove(update.get_schema(), update.encode())["entities"]}
        for j, obstacle in enumerate(obstacles_at(mission, t)):
            (sphere,) = entities[f"obstacle/{j}"]["spheres"]
            drawn = [sphere["pose"]["position"][c] for c in "xyz"]
            assert drawn == pytest.approx(list(obstacle.position), abs=1e-4), (step, j)
        for entity in entities.values():
            metadata = {kv["key"]: kv["value"] for kv in entity["metadata"]}
            assert (metadata["t"], metadata["step"]) == (f"{t:.3f}", str(step)), entity["id"]
        assert {kv["key"] for kv in entities["obstacle/0"]["metadata"]} == {"t", "step", "radius_m"}
        assert {kv["key"] for kv in entities["vehicle/auv1"]["metadata"]} == {"t", "step", "mode", "status"}


def _matrix(q: dict[str, float]) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_quaternions_are_the_models_rotation_and_world_is_ned_turned_z_up() -> None:
    from agents.vehicle.model import body_to_ned
    from swarm.results.scene import NED_TO_ENU

    for angles in [(0.0, 0.0, math.pi / 2), (0.3, -0.2, 2.0), (-1.0, 0.9, -3.0)]:
        q = quaternion_from_euler(*angles)
        assert np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) == pytest.approx(1.0)
        np.testing.assert_allclose(_matrix(q), body_to_ned(np.array(angles)), atol=1e-12)
    to_world = _matrix(NED_TO_ENU)  # world (ENU): x east, y north, z up
    np.testing.assert_allclose(to_world @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # north
    np.testing.assert_allclose(to_world @ [0, 1, 0], [1, 0, 0], atol=1e-12)  # east
    np.testing.assert_allclose(to_world @ [0, 0, 1], [0, 0, -1], atol=1e-12)  # down


def test_a_killed_recorder_leaves_every_completed_chunk_readable(
    tmp_path: Path, paper_mission: Mission
) -> None:
    mission = paper_mission
    keys = Keys("unit")
    path = tmp_path / "run.mcap"
    recording = McapRecording(path, mission, PAPER.read_text(), keys, chunk_bytes=16 * 1024)
    n_steps, flushed = 30, 27

    def step(k: int) -> None:
        for agent_id in mission.chain_order():
            message = wire.Telemetry(agent_id, k, 0.1 * k, telemetry_row(k, 0.1 * k, (0.1 * k, 0.0, 0.0)))
            recording.record(keys.telemetry(agent_id), wire.encode(message), 1_000 + k)

    for k in range(flushed):
        step(k)
    recording.flush()  # what the recorder does twice a second
    for k in range(flushed, n_steps):
        step(k)
    # As a kill leaves it: no summary section, no footer, the last chunk still in memory.
    cut = read_recording(path)
    assert cut.truncated is not None
    assert cut.mission_text == PAPER.read_text()
    assert [topic for topic, _ in cut.raw[:3]] == ["telemetry/auv1", "telemetry/auv2", "telemetry/auv3"]
    recording.close()
    whole = read_recording(path)
    assert whole.truncated is None
    assert len(whole.raw) == n_steps * 3
    assert whole.topics[SCENE_TOPIC] == n_steps
    # Everything up to the last flush is there; only what came after it was lost.
    lost = sum(whole.topics.values()) - sum(cut.topics.values())
    assert 0 < lost and len(cut.raw) >= flushed * 3 and cut.topics[SCENE_TOPIC] >= flushed


def test_the_launcher_starts_the_recorder_first_and_the_coordinator_waits_for_it(
    paper_mission: Mission,
) -> None:
    mission = paper_mission
    args = (PAPER, mission, "r1", "tcp/127.0.0.1:7447", False)
    recorded = process_commands(*args, record_to=Path("/tmp/out"))
    assert list(recorded)[0] == RECORDER_ID
    assert recorded[RECORDER_ID][recorded[RECORDER_ID].index("swarm.cli") + 1] == "record"
    assert "--with-recorder" in recorded["coordinator"]
    plain = process_commands(*args)
    assert RECORDER_ID not in plain and "--with-recorder" not in plain["coordinator"]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("recorded") / "run"
    argv = [*SWARM_CLI, "run", str(PAPER), "--set", "duration_s=1.5", "--out", str(out), "--no-plots"]
    done = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_swarm_run_writes_a_recording_with_the_scene_per_step_and_the_mission(recorded_run: Path) -> None:
    assert load_mission(recorded_run / "mission.yaml").n_steps == 15
    check_recording(recorded_run)


def test_replay_gives_back_the_time_series_and_summary_and_report_reads_it(
    recorded_run: Path, tmp_path: Path
) -> None:
    check_replay(recorded_run, tmp_path / "replay")


def _standalone_recorder(out: Path, endpoint: str, run_id: str) -> subprocess.Popen:
    argv = [*SWARM_CLI, "record", "--mission", str(PAPER), "--run-id", run_id, "--connect", endpoint]
    return subprocess.Popen([*argv, "--out", str(out)], cwd=REPO_ROOT, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("ending", ["stop tick", "SIGTERM"])
def test_a_standalone_recorder_ends_on_the_stop_tick_or_sigterm_with_a_finished_file(
    tmp_path: Path,
    ending: str,
    paper_mission: Mission,
    loopback_router: str,
    loopback_session: zenoh.Session,
) -> None:
    import signal
    import time

    from swarm.wire.keys import RECORDER_ID

    mission = paper_mission
    keys = Keys(f"standalone-{ending.split()[0].lower()}")
    session = loopback_session
    recorder = _standalone_recorder(tmp_path, loopback_router, keys.run_id)
    try:
        deadline = time.monotonic() + 60
        while not any(r.ok for r in session.liveliness().get(keys.alive("recorder", RECORDER_ID))):
            assert recorder.poll() is None and time.monotonic() < deadline, (
                "the recorder never announced itself"
            )
            time.sleep(0.05)
        for k in range(3):
            for agent_id in mission.chain_order():
                row = telemetry_row(k, 0.1 * k, (0.1 * k, 0.0, 0.0))
                session.put(keys.telemetry(agent_id), wire.encode(wire.Telemetry(agent_id, k, 0.1 * k, row)))
        session.put(keys.tx("auv1"), b"not msgpack at all")  # recorded as it travelled, counted
        if ending == "stop tick":
            session.put(keys.tick, wire.encode(wire.Tick("coordinator", 3, 0.3, stop=True)))
            processes = [("coordinator", "coordinator"), ("emulator", "emulator")]
            for role, process_id in processes + [("agent", a) for a in mission.chain_order()]:
                stats = wire.Stats(process_id, 3, 0.3, {"steps": 3})
                session.put(keys.stats(role, process_id), wire.encode(stats))
        else:
            time.sleep(1.0)
            recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    log = recorder.stderr.read() if recorder.stderr else ""
    assert recorder.returncode == 0, log
    with open(tmp_path / "run.mcap", "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()  # a finished file: summary section and footer
        assert summary is not None
        by_topic = {c.topic: c.id for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        assert counts[by_topic[SCENE_TOPIC]] == 3
        assert counts[by_topic["acoustic/tx/auv1"]] == 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["recorder"]["invalid"] == "1"
        assert metadata["recorder"]["ended_by"] == (
            "stop tick and stats" if ending == "stop tick" else "stopped by signal"
        )


PRE_SDK_RECORDING = Path(__file__).parent / "data" / "pre_sdk_run.mcap"
"""``swarm run mission_files/paper.yaml --set duration_s=2`` recorded before the recorder wrote
through the Foxglove SDK: hand-written JSON schemas, JSON scenes, publish_time = mission time."""


def test_replay_and_report_read_a_recording_made_before_the_sdk(tmp_path: Path) -> None:
    with open(PRE_SDK_RECORDING, "rb") as stream:
        summary = make_reader(stream).get_summary()
        scene = next(c for c in summary.channels.values() if c.topic == SCENE_TOPIC)
        assert summary.schemas[scene.schema_id].encoding == "jsonschema", "the old format"
    out = tmp_path / "replay"
    argv = [*SWARM_CLI, "replay", str(PRE_SDK_RECORDING), "--out", str(out), "--no-plots"]
    done = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "equals the recorded one" in done.stderr
    assert load_mission(out / "mission.yaml").n_steps == 20
    rows = (out / "timeseries" / "auv2.csv").read_text().splitlines()
    assert len(rows) == 1 + 20
    report = subprocess.run(
        [*SWARM_CLI, "report", str(out)], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300
    )
    assert report.returncode == 0, report.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["mission"]


def test_the_foxglove_layout_in_docs_is_the_one_the_sdk_builds(paper_mission: Mission) -> None:
    from swarm.results.layout import layout_json

    kept = (REPO_ROOT / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    regenerate = "python -m swarm.results.layout > docs/foxglove-layout.json"
    assert kept == layout_json(paper_mission), regenerate
    layout = json.loads(kept)
    panels = []

    def walk(node: dict) -> None:
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(layout["content"])
    assert [p["panelType"] for p in panels] == ["ThreeDee", "Plot", "Plot", "Plot", "Plot"]
    distances = [s["value"] for s in panels[-1]["config"]["paths"]]
    assert distances == [f"/plot.leader_distance.{a}" for a in ("auv2", "auv3", "d_c")]


def test_summary_differences_leave_out_figures_added_since_the_recording() -> None:
    """A recording made before a figure was added to the summary still replays to its summary;
    a figure the replay lost, or a changed one, is a difference."""
    from swarm.results.replay import summary_differences

    recorded = {"team": {"steps": 20}, "agents": {"auv1": {"solver": {"failures": 0}}}}
    newer = {"team": {"steps": 20}, "agents": {"auv1": {"solver": {"failures": 0, "fallback_fraction": 0.0}}}}
    assert summary_differences(newer, recorded) == []
    assert summary_differences(recorded, newer) == [
        "agents.auv1.solver.fallback_fraction: replayed '<absent>', recorded 0.0"
    ]
    changed = {"team": {"steps": 21}, "agents": {"auv1": {"solver": {"failures": 0}}}}
    assert summary_differences(changed, recorded) == ["team.steps: replayed 21, recorded 20"]
