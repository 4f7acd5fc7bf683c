"""The run's MCAP file (``run.mcap``): every message as it travelled, plus the Foxglove channels.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from swarm import wire
from swarm.mission import Mission
from swarm.results.scene import (
    CHUNK_BYTES,
    FORMATION_ERROR_TOPIC,
    FRAME_TRANSFORM_SCHEMA,
    LINK_DELAY_TOPIC,
    MISSION_ATTACHMENT,
    MISSION_METADATA,
    RAW_ENCODING,
    RECORDER_METADATA,
    RUN_METADATA,
    SCENE_TOPIC,
    SCENE_UPDATE_SCHEMA,
    SOLVE_TIME_TOPIC,
    SUMMARY_ATTACHMENT,
    TF_TOPIC,
    SceneBuilder,
    _finite_or_none,
    dumps,
    plot_schema,
)
from swarm.wire.keys import Keys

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


