"""The container test's check of a compose run's recording (run by tests/containers/e2e.sh inside
the project's image, so it needs only the package: no tests/ imports, no dev extras).

    python check_recording.py RUN_DIR

RUN_DIR holds the recorder's run.mcap. Checked with the project's own readers (mcap's, and
``swarm replay``):

- the mission flown is the recording's own (with the run's ``--set`` overrides applied);
- one ``/scene`` SceneUpdate per control step, and one ``telemetry/<id>`` and ``truth/<id>``
  message per step for every vehicle;
- ``swarm replay`` of the recording exits 0, and its time series hold, for every vehicle and
  step, exactly (to the bit) the states of the recorded telemetry messages.

Prints one line per check and ends with ``recording: OK`` or a non-zero exit.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from swarm import wire
from swarm.mission import load_mission
from swarm.results.scene import MISSION_METADATA, SCENE_TOPIC
from swarm.results.timeseries import STRING_COLUMNS, read_csv_columns

STATE_COLUMNS = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")


def fail(message: str) -> None:
    print(f"recording: FAILED: {message}", flush=True)
    sys.exit(1)


def main(run_dir: Path) -> None:
    recording = run_dir / "run.mcap"
    if not recording.is_file():
        fail(f"{recording}: no such file")
    with open(recording, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            fail(f"{recording}: no summary section (the recorder did not close the file)")
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        counts = summary.statistics.channel_message_counts
        per_topic: dict[str, int] = {}
        for channel in summary.channels.values():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + counts.get(channel.id, 0)
        recorded: dict[str, list[dict]] = {}
        for _, channel, message in reader.iter_messages(topics=None):
            if channel.topic.startswith("telemetry/"):
                decoded = wire.decode(message.data)
                if isinstance(decoded, wire.Telemetry):
                    recorded.setdefault(decoded.sender, []).append(decoded.row)
    mission_file = run_dir / "mission-from-recording.yaml"
    mission_file.write_text(metadata[MISSION_METADATA]["yaml"], encoding="utf-8")
    mission = load_mission(mission_file)
    n_steps = mission.n_steps
    print(f"mission from the recording: {n_steps} steps, team {mission.chain_order()}")
    scenes = per_topic.get(SCENE_TOPIC, 0)
    if scenes != n_steps:
        fail(f"{scenes} {SCENE_TOPIC} messages for {n_steps} steps")
    print(f"{SCENE_TOPIC}: {scenes} SceneUpdates, one per step")
    for agent_id in mission.chain_order():
        for topic in (f"telemetry/{agent_id}", f"truth/{agent_id}"):
            if per_topic.get(topic, 0) != n_steps:
                fail(f"{topic}: {per_topic.get(topic, 0)} messages for {n_steps} steps")
    print(f"telemetry/ and truth/ of every vehicle: {n_steps} messages each")

    replayed = run_dir / "replay"
    argv = [sys.executable, "-m", "swarm.cli", "replay", str(recording), "--out", str(replayed), "--no-plots"]
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode != 0:
        fail(f"swarm replay exited {done.returncode}: {done.stdout[-2000:]}{done.stderr[-2000:]}")
    print("swarm replay: exit 0")
    for agent_id in mission.chain_order():
        columns = read_csv_columns(replayed / "timeseries" / f"{agent_id}.csv", STRING_COLUMNS)
        rows = recorded.get(agent_id, [])
        if len(rows) != n_steps or len(columns["x"]) != n_steps:
            fail(f"{agent_id}: {len(rows)} recorded rows, {len(columns['x'])} replayed, {n_steps} steps")
        for column in STATE_COLUMNS:
            live = np.array([float(row[column]) for row in rows])
            again = np.asarray(columns[column], dtype=float)
            if not np.array_equal(live, again):
                worst = float(np.max(np.abs(live - again)))
                fail(f"{agent_id}.{column}: replay differs from the recording (by up to {worst:g})")
    shape = f"{len(STATE_COLUMNS)} columns x {n_steps} steps x {len(mission.chain_order())} vehicles"
    print(f"replayed states equal the recorded ones exactly ({shape})")
    print("recording: OK", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))
