"""Watching a run live and a recording again: ``swarm run --live`` and ``swarm serve`` seen by a
real WebSocket client speaking the Foxglove protocol (``tests.support.foxglove_ws``), whose
decoded vehicle poses are checked against the run's time series."""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

import pytest

from swarm.results import load_run
from swarm.results.scene import PLOT_GROUPS, PLOT_TOPIC, POSITION_DECIMALS, SCENE_TOPIC, TF_TOPIC
from tests.support.foxglove_ws import Watched, free_port, watch
from tests.support.protobuf import decode
from tests.support.repo import PAPER, REPO_ROOT, SWARM_CLI
from tests.support.runs import check_recording

DURATION_S = 3.0
FIXTURE = REPO_ROOT / "tests" / "results" / "data" / "pre_sdk_run.mcap"
"""A 2 s paper mission recorded before the recorder used the Foxglove SDK (JSON scenes)."""


def _end(process: subprocess.Popen) -> None:
    """A process the test gave up on: SIGTERM first, so that ``swarm run`` ends the processes it
    started (a SIGKILL would leave them behind), then SIGKILL."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _scene_poses(watched: Watched, json_scene: bool = False) -> list[dict[str, tuple[float, ...]]]:
    """Per scene message: vehicle id → (step, x, y, z) of its box, as the client decodes it."""
    data = watched.schema_data(SCENE_TOPIC)
    name = watched.by_topic(SCENE_TOPIC)["schemaName"]
    poses = []
    for _, payload in watched.messages.get(SCENE_TOPIC, []):
        scene = json.loads(payload) if json_scene else decode(name, data, payload)
        found = {}
        for entity in scene["entities"]:
            if entity["id"].startswith("vehicle/"):
                position = entity["cubes"][0]["pose"]["position"]
                step = int({kv["key"]: kv["value"] for kv in entity["metadata"]}["step"])
                found[entity["id"].split("/", 1)[1]] = (step, position["x"], position["y"], position["z"])
        poses.append(found)
    return poses


def _check_against_time_series(watched: Watched, run_dir: Path, json_scene: bool = False) -> None:
    """One scene per control step, in order, every vehicle's pose equal to its time series at
    the recorded precision; and the transforms to each vehicle the same."""
    run = load_run(run_dir)
    n_steps = len(run.agents[run.mission.head]["step"])
    poses = _scene_poses(watched, json_scene)
    assert len(poses) == n_steps, f"{len(poses)} scenes for {n_steps} steps"
    for k, found in enumerate(poses):
        assert set(found) == set(run.agents)
        for agent_id, (step, x, y, z) in found.items():
            series = run.agents[agent_id]
            assert step == k
            expected = tuple(round(float(series[c][k]), POSITION_DECIMALS) for c in "xyz")
            assert (x, y, z) == pytest.approx(expected, abs=1e-12), (agent_id, k)
    if json_scene:
        return
    tf_name = watched.by_topic(TF_TOPIC)["schemaName"]
    tf_data = watched.schema_data(TF_TOPIC)
    per_step = [decode(tf_name, tf_data, payload)["transforms"] for _, payload in watched.messages[TF_TOPIC]]
    assert len(per_step) == n_steps, "one FrameTransforms message per step"
    assert all(len(step) == 1 + len(run.agents) for step in per_step)
    transforms = [frame for step in per_step for frame in step]
    for agent_id, series in run.agents.items():
        mine = [f for f in transforms if f["child_frame_id"] == agent_id]
        assert len(mine) == n_steps and all(f["parent_frame_id"] == "ned" for f in mine)
        for k, frame in enumerate(mine):
            expected = {c: round(float(series[c][k]), POSITION_DECIMALS) for c in "xyz"}
            assert frame["translation"] == pytest.approx(expected, abs=1e-12)


def _wants_every_scene(n_steps: int):
    return lambda w: (
        len(w.messages.get(SCENE_TOPIC, [])) >= n_steps and len(w.messages.get(TF_TOPIC, [])) >= n_steps
    )


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Watched]:
    """``swarm run --live`` of a 3 s paper mission, watched from its first step (the run waits
    for the client's subscription)."""
    out = tmp_path_factory.mktemp("live") / "run"
    port = free_port()
    argv = [*SWARM_CLI, "run", str(PAPER), "--set", f"duration_s={DURATION_S:g}", "--out", str(out)]
    argv += ["--no-plots", "--live", "--live-port", str(port), "--live-wait-client", "100"]
    run = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        watched = watch(f"ws://127.0.0.1:{port}", [SCENE_TOPIC, TF_TOPIC], connect_s=120, total_s=600)
        stdout, stderr = run.communicate(timeout=600)
    finally:
        _end(run)
    assert run.returncode == 0, stdout[-3000:] + stderr[-3000:]
    return out, watched


def test_swarm_run_live_serves_server_info_channels_and_a_scene_per_step(
    live_run: tuple[Path, Watched],
) -> None:
    out, watched = live_run
    assert watched.server_info is not None and watched.server_info["name"] == "dnmpc-swarm"
    topics = {c["topic"]: c for c in watched.channels.values()}
    for topic in (SCENE_TOPIC, TF_TOPIC, PLOT_TOPIC):
        assert topic in topics, topic
    assert topics[SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
    assert topics[SCENE_TOPIC]["encoding"] == "protobuf"
    assert topics[TF_TOPIC]["schemaName"] == "foxglove.FrameTransforms"
    plot_fields = json.loads(topics[PLOT_TOPIC]["schema"])["properties"]
    assert set(PLOT_GROUPS) <= set(plot_fields), "a group per plot of the layout"
    for agent_id in ("auv1", "auv2", "auv3"):  # the per-vehicle channels, as recorded
        assert topics[f"telemetry/{agent_id}"]["encoding"] == "msgpack"
        assert f"truth/{agent_id}" in topics
    assert watched.subscribed == {SCENE_TOPIC, TF_TOPIC}
    _check_against_time_series(watched, out)
    check_recording(out)  # the recording of a live run, read back with the mcap reader


def test_swarm_serve_plays_the_recording_the_same_way(live_run: tuple[Path, Watched]) -> None:
    out, live = live_run
    port = free_port()
    argv = [*SWARM_CLI, "serve", str(out), "--speed", "4", "--live-port", str(port), "--wait-client", "60"]
    serve = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        n_steps = round(DURATION_S / 0.1)
        watched = watch(
            f"ws://127.0.0.1:{port}", [SCENE_TOPIC, TF_TOPIC], _wants_every_scene(n_steps), connect_s=60
        )
        _, stderr = serve.communicate(timeout=120)
    finally:
        _end(serve)
    assert serve.returncode == 0, stderr[-3000:]
    assert {c["topic"] for c in watched.channels.values()} == {c["topic"] for c in live.channels.values()}
    _check_against_time_series(watched, out)
    # the same bytes as the live run served, at the same log times
    assert watched.messages[SCENE_TOPIC] == live.messages[SCENE_TOPIC]


def test_swarm_serve_plays_a_recording_made_before_the_sdk(tmp_path: Path) -> None:
    """Old recordings (JSON scenes, hand-written schemas) are served as they were recorded."""
    replayed = tmp_path / "replayed"
    done = subprocess.run(
        [*SWARM_CLI, "replay", str(FIXTURE), "--out", str(replayed), "--no-plots"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    port = free_port()
    argv = [*SWARM_CLI, "serve", str(FIXTURE), "--speed", "8", "--live-port", str(port)]
    serve = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        watched = watch(f"ws://127.0.0.1:{port}", [SCENE_TOPIC], connect_s=60, total_s=120)
        serve.communicate(timeout=120)
    finally:
        _end(serve)
    assert serve.returncode == 0
    assert watched.by_topic(SCENE_TOPIC)["schemaEncoding"] == "jsonschema"
    _check_against_time_series(watched, replayed, json_scene=True)


def test_a_busy_live_port_is_refused_at_once_naming_the_port(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for command in (
            ["run", str(PAPER), "--set", "duration_s=1", "--out", str(tmp_path / "r"), "--live"],
            ["serve", str(FIXTURE)],
        ):
            done = subprocess.run(
                [*SWARM_CLI, *command, "--live-port", str(port)],
                cwd=REPO_ROOT,
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert done.returncode == 2, done.stderr[-2000:]
            said = " ".join(done.stderr.split())  # as the console wrapped it
            assert f"--live-port {port}" in said and "in use" in said.lower(), said
    assert not (tmp_path / "r" / "run.mcap").exists(), "nothing started"


def test_swarm_simulate_live_serves_a_scene_per_step(tmp_path: Path) -> None:
    steps = 8
    port = free_port()
    argv = [*SWARM_CLI, "simulate", str(PAPER), "--steps", str(steps), "--out", str(tmp_path / "sim")]
    argv += ["--no-plots", "--live", "--live-port", str(port), "--live-wait-client", "100"]
    simulate = subprocess.Popen(
        argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        watched = watch(f"ws://127.0.0.1:{port}", [SCENE_TOPIC, TF_TOPIC], connect_s=120, total_s=600)
        _, stderr = simulate.communicate(timeout=600)
    finally:
        _end(simulate)
    assert simulate.returncode == 0, stderr[-3000:]
    assert "telemetry/auv1" in {c["topic"] for c in watched.channels.values()}
    _check_against_time_series(watched, tmp_path / "sim")
