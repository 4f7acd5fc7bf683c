"""The recorder (``swarm record``, started by ``swarm run``): the whole run as it travelled, in one MCAP.

It subscribes to the run's whole key space (``swarm/<run>/**``) and streams ``DIR/run.mcap``:

- every message exactly as it travelled, on one channel per key: the topic is the key without
  its ``swarm/<run>/`` prefix (``telemetry/auv1``, ``acoustic/rx/auv2``, ``clock/tick``, …; the
  full key is in the channel's metadata), message encoding ``msgpack`` (``swarm.wire``), no
  schema. ``log_time`` is the wall-clock receive time [ns since the Unix epoch];
  ``publish_time`` equals it (the SDK's writer; the mission time t is in the message). A
  message that fails to decode is still recorded, and counted;
- what Foxglove draws, in the Foxglove SDK's own schemas (protobuf): ``/scene``
  (``foxglove.SceneUpdate``), one message per control step, sent when every agent's telemetry
  of that step has arrived; ``/tf`` (``foxglove.FrameTransforms``): ``ned`` → ``<id>`` per
  vehicle and ``world`` → ``ned`` (NED turned into Foxglove's z-up ENU), one message every
  step; the JSON channel ``/plot``, one record per step with a group per plot
  (``formation_error``, ``solve_time``, ``link_delay``, ``leader_distance`` with d_c). Their
  ``log_time`` is the receive time of the telemetry
  that completed the step; header timestamps are the log time, so that they agree with
  Foxglove's playback clock (mission time is a field of every plot message and in each
  entity's metadata);
- the mission: its YAML text as metadata ``mission`` (key ``yaml``) and as the attachment
  ``mission.yaml``, written first; run facts as metadata ``run``; at the end the launcher's
  ``summary.json`` as an attachment (handed over on ``swarm/<run>/recorder/summary``, see
  ``swarm.runtime.launcher``) and the recorder's own counters as metadata ``recorder``.

With ``live`` (``swarm record --live``, ``swarm run --live``) the same channels are served to
Foxglove over a WebSocket as they are recorded (``swarm.runtime.live``).

The file is written as the run goes, by the SDK's MCAP writer: chunks of ``CHUNK_BYTES`` (zstd),
the chunk being filled finished and the file flushed to the OS twice a second. SIGTERM or the
coordinator's stop tick end it properly (``close()``: summary section, indexes, footer). A
recorder killed outright leaves a file without a summary section: every chunk completed before
the kill is readable by a streaming reader (``swarm replay`` does so and says the recording is
truncated), only what came since the last flush (and the last ``BATCH_S`` of samples, still
queued) is lost.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from pathlib import Path

import zenoh

from swarm import wire
from swarm.mission import Mission
from swarm.results.recording import McapRecording
from swarm.results.scene import (
    FLUSH_EVERY_S,
    RECORDING_FILE,
    STATS_GRACE_S,
    SUMMARY_DRAIN_S,
)
from swarm.runtime.bus import BusConfig
from swarm.runtime.live import LiveSettings
from swarm.runtime.node import Node, in_receiving_thread
from swarm.runtime.priority import restore_cpu, yield_cpu
from swarm.wire.keys import RECORDER_ID, Keys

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
    (``swarm run`` starts it in one of its own), the session's autogroup is lowered too, until
    the stop tick arrives (``stop_heard`` in ``run_recorder``)."""
    yield_cpu(RECORDER_NICENESS)


def _is_stop_tick(payload: bytes) -> bool:
    try:
        message = wire.decode(payload)
    except wire.WireError:  # the recording counts it as invalid
        return False
    return isinstance(message, wire.Tick) and message.stop


def run_recorder(
    mission: Mission,
    mission_path: Path,
    keys: Keys,
    bus: BusConfig,
    out_dir: Path,
    realtime: bool = False,
    await_summary_s: float = 0.0,
    live: LiveSettings | None = None,
) -> int:
    """Record the run until its stop tick (then wait for the stats, or for the launcher's summary
    when ``await_summary_s`` > 0), or until SIGTERM; finish the file in every case. With
    ``live``, serve the recording's channels on a WebSocket as they are recorded (a port that
    cannot be bound: exit code 2, before the run can start)."""
    mission_text = Path(mission_path).read_text(encoding="utf-8")
    samples: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
    cpu_started = time.process_time()
    run_info = {"mode": "realtime" if realtime else "lockstep", "started_ns": str(time.time_ns())}
    context = None
    if live is not None:
        import foxglove

        context = foxglove.Context()
        _yield_cpu()  # before the server starts: its threads inherit the lower priority
    with Node("recorder", RECORDER_ID, keys, bus) as node:
        recording = McapRecording(
            Path(out_dir) / RECORDING_FILE,
            mission,
            mission_text,
            keys,
            run_info,
            context=context,
        )
        server = None
        if live is not None and context is not None:
            from swarm.runtime.live import LivePortBusy, start_live_server

            recording.prepare_channels(recording.expected_keys())
            try:  # once the channels exist: a client is told of them all as it connects
                server = start_live_server(context, live.host, live.port)
            except LivePortBusy as exc:
                recording.close({"ended_by": "live port busy"})
                print(f"recorder: {exc}", file=sys.stderr)
                return 2
            print(f"recorder: live on ws://{live.host}:{server.port}", file=sys.stderr)
        handover = keys.recorder_summary
        summary_done = False
        stop_heard = threading.Event()
        """The stop tick has arrived, however long the queue before it: from then on the
        recorder is on the command's critical path (its backlog, the summary, the file's end)
        and runs at the normal priority again."""
        restored = False

        def on_sample(sample: zenoh.Sample) -> None:
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            samples.put((key, payload, time.time_ns()))
            if key == keys.tick and not stop_heard.is_set() and _is_stop_tick(payload):
                stop_heard.set()

        subscriber = node.session.declare_subscriber(keys.all, in_receiving_thread(on_sample))
        reason = "stopped by signal"

        def take(item: tuple[str, bytes, int]) -> None:
            nonlocal summary_done, restored
            if not restored and stop_heard.is_set():
                restored = True
                restore_cpu()
            key, payload, log_ns = item
            if key == handover:
                if payload and not recording.summary_attached:
                    recording.attach_summary(payload)
                summary_done = True
            else:
                recording.record(key, payload, log_ns)

        try:
            if server is not None and live is not None and live.wait_client_s > 0:
                found = server.wait_for_client(live.wait_client_s)
                print(
                    f"recorder: {'a client subscribed' if found else 'no client'}; starting", file=sys.stderr
                )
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
            if server is not None:
                server.stop()
        counts = dict(recording.counts)
        print(
            f"recorder: {reason}; {counts.get('messages', 0)} messages, {recording.next_scene_step} steps, "
            f"{counts.get('invalid', 0)} invalid, summary "
            f"{'attached' if recording.summary_attached else 'absent'} -> {recording.path}",
            file=sys.stderr,
        )
    return 0
