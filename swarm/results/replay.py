"""``swarm replay``: a run's results again, from its recording alone.

Reads ``run.mcap`` with mcap's streaming reader (in file order, which is the order the recorder
received the messages in; a file whose recorder was killed is read up to its last complete
chunk and reported as truncated), takes the mission from the recording's metadata (or its
``mission.yaml`` attachment), and feeds the recorded ``telemetry/<id>`` messages, decoded by
``swarm.wire``, through the launcher's own rule (one row per step, in order) into
``swarm.results.TimeSeriesWriter``: the CSVs come out byte for byte as the live run wrote them.
The summary is then computed from them as for a live run; the emulator's links and every
process's counters come from the recorded ``stats/<role>/<id>`` messages; what only the
launcher knew (pids, exit codes, wall time, how much was flown) is carried from the recorded
summary.json when the recording holds one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from swarm import wire
from swarm.mission import Mission, load_mission
from swarm.results import MISSION_FILE, TimeSeriesWriter
from swarm.results.scene import (
    MISSION_ATTACHMENT,
    MISSION_METADATA,
    RAW_ENCODING,
    RUN_METADATA,
    SUMMARY_ATTACHMENT,
)
from swarm.wire.parts import Parts

JUDGED_KEYS = ("mission", "team", "agents")
"""The parts of summary.json computed from the time series (the rest describes the processes)."""
CARRIED_KEYS = ("wall_s", "processes", "exit_codes", "complete", "interrupted", "mission_time_reached_s")
"""Launcher-only facts, carried from the recorded summary.json (how much of the mission was flown
and whether a signal stopped it are the launcher's account too)."""


@dataclass
class Recording:
    """What replay needs from a run.mcap."""

    path: Path
    mission_text: str | None = None
    run_info: dict[str, str] = field(default_factory=dict)
    summary_text: str | None = None
    raw: list[tuple[str, bytes]] = field(default_factory=list)
    """(topic, payload) of the raw telemetry/ and stats/ channels, in file order."""
    topics: dict[str, int] = field(default_factory=dict)
    """Every channel's topic → number of messages read."""
    truncated: str | None = None
    """Why reading stopped early (a recorder killed mid-run), or None for a complete file."""


def read_recording(path: Path, raw_prefixes: tuple[str, ...] = ("telemetry/", "stats/")) -> Recording:
    recording = Recording(Path(path))
    channels: dict[int, Channel] = {}
    mission_attachment = None
    finished = False
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                    recording.topics.setdefault(record.topic, 0)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        continue
                    recording.topics[channel.topic] += 1
                    if channel.message_encoding == RAW_ENCODING and channel.topic.startswith(raw_prefixes):
                        recording.raw.append((channel.topic, bytes(record.data)))
                elif isinstance(record, Metadata):
                    if record.name == MISSION_METADATA and "yaml" in record.metadata:
                        recording.mission_text = record.metadata["yaml"]
                    elif record.name == RUN_METADATA:
                        recording.run_info = dict(record.metadata)
                elif isinstance(record, Attachment):
                    if record.name == MISSION_ATTACHMENT:
                        mission_attachment = bytes(record.data).decode("utf-8")
                    elif record.name == SUMMARY_ATTACHMENT:
                        recording.summary_text = bytes(record.data).decode("utf-8")
            finished = True
        except Exception as exc:  # noqa: BLE001 - any damage past the last complete record ends the read
            recording.truncated = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if finished and not recording.topics and recording.mission_text is None:
        raise ValueError(f"{path}: not a swarm recording (no channels, no mission)")
    if recording.mission_text is None:
        recording.mission_text = mission_attachment
    if recording.mission_text is None:
        raise ValueError(f"{path}: the recording holds no mission (metadata {MISSION_METADATA!r})")
    return recording


@dataclass
class ReplayOutcome:
    out_dir: Path
    mission: Mission
    steps: dict[str, int]
    extra: dict[str, Any]
    """Keys for summary.json beside mission/team/agents."""
    recorded_summary: dict[str, Any] | None
    truncated: str | None


def replay_recording(path: Path, out_dir: Path) -> ReplayOutcome:
    """Write ``out_dir/mission.yaml`` and ``out_dir/timeseries/*.csv`` from a recording; return
    the summary keys that do not come from the time series."""
    recording = read_recording(path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MISSION_FILE).write_text(recording.mission_text or "", encoding="utf-8")
    mission = load_mission(out_dir / MISSION_FILE)
    order = mission.chain_order()
    recorded = dict.fromkeys(order, 0)
    stats: dict[str, dict] = {}
    stats_parts: Parts[wire.Stats] = Parts()
    dropped = 0
    with TimeSeriesWriter(out_dir, order, len(mission.obstacles)) as writer:
        # the launcher's rule (swarm.runtime.launcher), message by message
        for topic, payload in recording.raw:
            try:
                message = wire.decode(payload)
            except wire.WireError:
                dropped += 1
                continue
            if isinstance(message, wire.Telemetry) and message.sender in recorded:
                if topic != f"telemetry/{message.sender}" or message.step != recorded[message.sender]:
                    dropped += 1
                    continue
                writer.add_agent_row(message.sender, message.row)
                if message.sender == order[0]:
                    writer.add_obstacle_row(message.step, message.t, mission.obstacle_spheres(message.t))
                recorded[message.sender] += 1
            elif isinstance(message, wire.Stats) and topic.startswith("stats/"):
                try:
                    whole = stats_parts.add(topic, message)  # counters sent in parts
                except wire.WireError:
                    dropped += 1
                    continue
                if whole is not None:
                    stats[f"{topic.split('/')[-2]}/{message.sender}"] = whole.stats
            else:
                dropped += 1
    if dropped:
        stats["launcher"] = {"dropped": dropped}
    recorded_summary = json.loads(recording.summary_text) if recording.summary_text else None
    extra: dict[str, Any] = {
        "mode": recording.run_info.get("mode", "lockstep"),
        "links": stats.get("emulator/emulator", {}).get("links", {}),
        "process_stats": stats,
        "replayed_from": str(Path(path)),
    }
    if recording.truncated:
        extra["replay_truncated"] = recording.truncated
    if recorded_summary:
        extra.update({k: recorded_summary[k] for k in CARRIED_KEYS if k in recorded_summary})
    return ReplayOutcome(out_dir, mission, recorded, extra, recorded_summary, recording.truncated)


def summary_differences(replayed: dict[str, Any], recorded: dict[str, Any]) -> list[str]:
    """Paths (``agents.auv2.solver.median_ms``) where the judged parts of two summaries differ.
    A figure the recorded summary does not have at all is one added to the summary since the
    recording was made: it is not a difference (a figure the replay lacks is)."""
    differences: list[str] = []

    def walk(a: Any, b: Any, where: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                if key not in b:
                    continue
                walk(a.get(key, "<absent>"), b[key], f"{where}.{key}" if where else key)
        elif a != b:
            differences.append(f"{where}: replayed {a!r}, recorded {b!r}")

    for key in JUDGED_KEYS:
        walk(replayed.get(key), recorded.get(key), key)
    return differences
