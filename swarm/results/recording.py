"""The run's MCAP file (``run.mcap``), written through the Foxglove SDK: every message as it
travelled, plus the Foxglove channels.

Every channel is made on one ``foxglove.Context``; the SDK's MCAP writer is a sink of that
context, and so is the live WebSocket server when there is one (``swarm.runtime.live``): a
message is logged once and both get it. The raw channels (message encoding ``msgpack``, no
schema) are made with ``Context._create_channel``, because the SDK's public ``Channel`` takes no
schemaless channel of an encoding other than JSON. The SDK writes a message's ``publish_time``
equal to its ``log_time`` (its ``log`` takes no other); the mission time is in every message.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from swarm import wire
from swarm.mission import Mission
from swarm.results.scene import (
    CHUNK_BYTES,
    FORMATION_ERROR,
    LEADER_DISTANCE,
    LINK_DELAY,
    MISSION_ATTACHMENT,
    MISSION_METADATA,
    PLOT_TOPIC,
    RAW_ENCODING,
    RECORDER_METADATA,
    RUN_METADATA,
    SCENE_TOPIC,
    SOLVE_TIME,
    SUMMARY_ATTACHMENT,
    TF_TOPIC,
    SceneBuilder,
    _finite_or_none,
    dumps,
    link_field,
    plot_schema,
)
from swarm.wire.keys import Keys
from swarm.wire.parts import Parts

# ---- the Foxglove channels --------------------------------------------------------------------


class FoxgloveChannels:
    """The drawn channels on a Foxglove context: ``/scene`` and ``/tf`` (the SDK's protobuf
    schemas) and the JSON ``/plot`` channel, one message each per control step (``step``). The
    recording logs on them, and so does ``swarm simulate --live``, which has no recording."""

    def __init__(self, context: foxglove.Context, builder: SceneBuilder) -> None:
        self.builder = builder
        order = builder.order
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self._tf = FrameTransformsChannel(TF_TOPIC, context=context)
        groups = {
            FORMATION_ERROR: (order, "controller target error [m]"),
            SOLVE_TIME: (order, "NMPC solve time [ms]"),
            LINK_DELAY: (
                builder.links,
                "age of each delivered broadcast when its receiver's step takes it [s], per link",
            ),
            LEADER_DISTANCE: (
                [*builder.leaders, "d_c"],
                "each follower's true distance to its leader [m], and d_c, the communication range",
            ),
        }
        self._plot = foxglove.Channel(PLOT_TOPIC, schema=plot_schema(groups), context=context).base

    def step(
        self,
        step: int,
        t: float,
        rows: Mapping[str, Mapping[str, Any]],
        delays: Mapping[str, float | None],
        log_ns: int,
    ) -> None:
        """Step ``step`` (mission time t): the agents' telemetry rows, the link delays taken since
        the last step, logged at ``log_ns``."""
        builder = self.builder
        builder.advance(t, rows)
        self._scene.log(builder.scene_update(step, t, rows, log_ns), log_time=log_ns)
        self._tf.log(builder.frame_transforms(rows, log_ns), log_time=log_ns)
        self._plot.log(dumps(builder.plots(step, t, rows, delays)), log_ns)


# ---- the file ----------------------------------------------------------------------------------


def write_options(chunk_bytes: int = CHUNK_BYTES) -> MCAPWriteOptions:
    """zstd chunks of ``chunk_bytes``, compressed in the writing thread (``compression_threads=0``:
    the recorder is not to take a core from the vehicles' solvers)."""
    return MCAPWriteOptions(
        compression=MCAPCompression.Zstd, profile="", chunk_size=chunk_bytes, compression_threads=0
    )


class McapRecording:
    """One run's MCAP file, written as messages come (no Zenoh here: ``record`` takes raw samples).
    ``context``: the Foxglove context to log on (the live server's, when there is one); a fresh
    one otherwise."""

    def __init__(
        self,
        path: Path,
        mission: Mission,
        mission_text: str,
        keys: Keys,
        run_info: Mapping[str, str] | None = None,
        chunk_bytes: int = CHUNK_BYTES,
        context: foxglove.Context | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.mission = mission
        self.keys = keys
        self.order = mission.chain_order()
        self.builder = SceneBuilder(mission)
        self.context = context if context is not None else foxglove.Context()
        self._writer = foxglove.open_mcap(
            self.path, allow_overwrite=True, context=self.context, writer_options=write_options(chunk_bytes)
        )
        now = time.time_ns()
        self._writer.write_metadata(MISSION_METADATA, {"yaml": mission_text, "name": mission.name})
        self._writer.write_metadata(
            RUN_METADATA, {"run_id": keys.run_id, "prefix": keys.prefix, **(run_info or {})}
        )
        self._writer.attach(
            log_time=now,
            create_time=now,
            name=MISSION_ATTACHMENT,
            media_type="application/yaml",
            data=mission_text.encode(),
        )
        self._channels: dict[str, Any] = {}
        self.foxglove = FoxgloveChannels(self.context, self.builder)
        # Telemetry per agent, until every agent has reached a step.
        self._pending: dict[str, dict[int, dict]] = {a: {} for a in self.order}
        self._last_step = dict.fromkeys(self.order, -1)
        self._carry: dict[str, dict] = {}
        self._delays: dict[int, dict[str, float]] = {}
        self.next_scene_step = 0
        self.stop_seen = False
        self.stats_seen: set[str] = set()
        self._stats_parts: Parts[wire.Stats] = Parts()
        self.summary_attached = False
        self.counts: Counter[str] = Counter()
        self._closed = False
        self._flushed_at = time.monotonic()
        self._writer.flush()  # the mission on disk before the first message

    @property
    def expected_stats(self) -> set[str]:
        return {"coordinator/coordinator", "emulator/emulator"} | {f"agent/{a}" for a in self.order}

    def expected_keys(self) -> list[str]:
        """The keys a run of this mission publishes on (but ``recorder/summary``): the raw
        channels that can be made before the first message."""
        keys, order = self.keys, self.order
        found = [keys.tick, keys.command(self.mission.head)]
        for agent_id in order:
            found += [keys.done(agent_id), keys.tx(agent_id), keys.rx(agent_id), keys.truth(agent_id)]
            found += [keys.telemetry(agent_id), keys.stats("agent", agent_id)]
        found += [keys.stats("coordinator", "coordinator"), keys.stats("emulator", "emulator")]
        return found

    def prepare_channels(self, keys: list[str]) -> None:
        """Make these keys' raw channels now, not at their first message. The live server is
        started after this: a client subscribing to a channel the moment the SDK advertises it
        can be refused ("unknown channel", seen under load), so the server is to know the
        channels before any client connects."""
        for key in keys:
            self._channel(key)

    def topic_of(self, key: str) -> str:
        prefix = self.keys.prefix + "/"
        return key[len(prefix) :] if key.startswith(prefix) else key

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            channel = self.context._create_channel(
                self.topic_of(key),
                message_encoding=RAW_ENCODING,
                schema=None,
                metadata={"key": key, "wire_schema_version": str(wire.SCHEMA_VERSION)},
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
        self._channel(key).log(payload, log_ns)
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
            try:
                whole = self._stats_parts.add(key, message)  # counters sent in parts
            except wire.WireError:
                return
            if whole is not None:
                self.stats_seen.add(f"{key.split('/')[-2]}/{message.sender}")

    def _on_delivery(self, message: wire.Delivery) -> None:
        for sender, payload in message.items:
            self.builder.note_delivery(sender, message.receiver, message.t)
            try:
                broadcast = wire.decode(payload)
            except wire.WireError:
                continue
            age = round(message.t - broadcast.t, 9)  # mission times: k·dt, rounded to whole ns
            self._delays.setdefault(message.step, {})[link_field(sender, message.receiver)] = age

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
        delays: dict[str, float | None] = {}
        for s in sorted(d for d in self._delays if d <= step):
            delays.update({link: _finite_or_none(v) for link, v in self._delays.pop(s).items()})
        self.foxglove.step(step, t, rows, delays, log_ns)
        self.counts["scenes"] += 1

    def attach_summary(self, text: bytes) -> None:
        now = time.time_ns()
        self._writer.attach(
            log_time=now,
            create_time=now,
            name=SUMMARY_ATTACHMENT,
            media_type="application/json",
            data=bytes(text),
        )
        self.summary_attached = True

    def flush(self, every_s: float = 0.0) -> None:
        """Finish the chunk being filled and hand the file to the OS (at most every ``every_s``):
        what a recorder killed outright loses is then at most that long."""
        if time.monotonic() - self._flushed_at >= every_s:
            self._writer.flush()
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
            self._writer.write_metadata(RECORDER_METADATA, counters)
        finally:
            self._writer.close()
