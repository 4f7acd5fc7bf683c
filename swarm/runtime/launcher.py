"""The launcher (``swarm run``): start every process of a run, watch it, stop it, keep its results.

It hosts the run's Zenoh router (a router-mode session on 127.0.0.1, unless ``--router`` names an
existing network to join), starts the coordinator, the link emulator and one process per AUV,
each an OS process of its own (forked from a fork server that has done the imports and never
opens a session, or fresh interpreters: ``swarm.runtime.spawner``), writes the agents' telemetry to the time
series as it arrives, and when the coordinator is done collects every process's counters, stops
whatever is still running (SIGTERM, then SIGKILL, by pid) and writes the summary.

Unless told not to, it starts the recorder (``swarm.runtime.recorder``) first, and the coordinator waits
for it before the clock starts. The recorder is stopped last: once the other processes have
ended and ``finalize`` has written summary.json, the launcher hands that file to the recorder
over Zenoh (``swarm/<run>/recorder/summary``), which attaches it and finishes run.mcap. (An MCAP
file cannot be appended to once finished, and the summary needs every process's counters, so
the recorder is the one process that outlives the summary.)
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from swarm import wire
from swarm.mission import Mission
from swarm.results import SUMMARY_FILE, Run, TimeSeriesWriter
from swarm.runtime.bus import BusConfig, free_loopback_port, open_session
from swarm.runtime.faults import ProcessFaults
from swarm.runtime.interrupt import Interrupt
from swarm.runtime.node import DELIVERY
from swarm.runtime.security import secured_client_config, secured_router_config
from swarm.runtime.spawner import COMMAND_PREFIX, DEFAULT_SPAWN, Child, SpawnMethod, spawn, start_fork_server
from swarm.sim.simulate import write_run_mission
from swarm.sim.world import obstacles_at
from swarm.wire.keys import LAUNCHER_ID, RECORDER_ID, Keys
from swarm.wire.parts import Parts

STOP_GRACE_S = 10.0
EXIT_GRACE_S = 10.0
"""After a complete run, how long the processes get to close their sessions and exit on their own."""
DRAIN_TIMEOUT_S = 30.0
TAKE_EVERY_S = 0.05
"""How often the launcher takes the rows and counters that have arrived, and with them looks at
the run (progress, faults due, an interrupt)."""
CHILD_CHECK_S = 0.1
"""How often, during the run, the launcher looks for a process that exited with an error: not at
every batch of telemetry (a few hundred a second, each a poll of every process)."""
RECORDER_FINISH_S = 30.0
"""How long the recorder may take to finish run.mcap once it has the summary."""
AWAIT_SUMMARY_S = 300.0
"""How long the recorder waits for the summary after the stop tick (the launcher first drains
the telemetry and computes the summary)."""
INTERRUPT_GRACE_S = 5.0
PREPARING_NOTICE_S = 5.0
"""How long the launcher waits for the first step before it says which vehicles are still
building their solvers."""
"""Asked to stop (Ctrl-C): how long the processes get, once the coordinator has stopped the clock,
to finish their step, report and exit on their own before they are sent SIGTERM."""

Progress = Callable[[int, int, float], None]


@dataclass
class RunOutcome:
    out_dir: Path
    steps_recorded: dict[str, int]
    processes: dict[str, int]
    """role → OS pid."""
    exit_codes: dict[str, int | None]
    stats: dict[str, dict] = field(default_factory=dict)
    wall_s: float = 0.0
    killed: set[str] = field(default_factory=set)
    """Agents a ``kill`` fault ended (their exit codes are −9 on purpose)."""
    fault_log: list[dict] = field(default_factory=list)
    interrupted: str | None = None
    """The signal that asked the launcher to stop before the run's end (``SIGINT``), or None."""

    @property
    def live_steps(self) -> int:
        """Steps every agent not killed on purpose recorded."""
        return live_steps(self.steps_recorded, self.killed)


def live_steps(steps_recorded: dict[str, int], killed: set[str]) -> int:
    """The fewest steps recorded by an agent that a ``kill`` fault did not end."""
    return min(count for agent_id, count in steps_recorded.items() if agent_id not in killed)


def new_run_id() -> str:
    return uuid.uuid4().hex[:12]


def process_commands(
    mission_path: Path,
    mission: Mission,
    run_id: str,
    endpoint: str,
    realtime: bool,
    record_to: Path | None = None,
    recorder_flags: Sequence[str] = (),
) -> dict[str, list[str]]:
    """The command line of every process of the run, by role name (same flags as typed by hand),
    in start order: the recorder first when ``record_to`` names its output directory, with
    ``recorder_flags`` added (``--live ...``)."""
    base = list(COMMAND_PREFIX)
    common = ["--mission", str(mission_path), "--run-id", run_id, "--connect", endpoint]
    if realtime:
        common.append("--realtime")
    commands: dict[str, list[str]] = {}
    if record_to is not None:
        wait = ["--await-summary", f"{AWAIT_SUMMARY_S:g}"]
        commands[RECORDER_ID] = [*base, "record", *common, "--out", str(record_to), *wait, *recorder_flags]
    commands["coordinator"] = [*base, "coordinator", *common, *(["--with-recorder"] if record_to else [])]
    commands["link_emulator"] = [*base, "link-emulator", *common]
    for agent_id in mission.chain_order():
        commands[agent_id] = [*base, "agent", "--id", agent_id, *common]
    return commands


def say_who_prepares(session: zenoh.Session, keys: Keys) -> bool:
    """On stderr, the vehicles still building their solvers (their starting tokens), if any: a
    first run compiles them, and nothing moves meanwhile. True if there were any."""
    preparing = sorted(
        Keys.last_chunk(str(reply.ok.key_expr))
        for reply in session.liveliness().get(keys.starting("agent"))
        if reply.ok
    )
    if preparing:
        who = ", ".join(preparing) if len(preparing) <= 6 else f"{len(preparing)} vehicles"
        print(
            f"run: waiting for {who} to prepare their solvers (on a first run with these settings "
            "that includes compiling them into the solver cache, which `swarm compile` does ahead)",
            file=sys.stderr,
        )
    return bool(preparing)


def run_swarm(
    mission: Mission,
    mission_path: Path,
    out_dir: Path,
    realtime: bool = False,
    router: str | None = None,
    progress: Progress | None = None,
    record: bool = True,
    finalize: Callable[[RunOutcome], None] | None = None,
    run_id: str | None = None,
    series_written: Callable[[Run], None] | None = None,
    while_recording_ends: Callable[[], None] | None = None,
    spawn_method: SpawnMethod = DEFAULT_SPAWN,
    recorder_flags: Sequence[str] = (),
    interrupt: Interrupt | None = None,
) -> RunOutcome:
    """Run the mission's processes to the end. ``series_written`` is called as soon as the time
    series are complete and closed, before the processes are waited for, with what
    ``load_run(out_dir)`` would read (``swarm run`` starts the plots there); an exception in it
    is reported, not raised. ``finalize`` is called once the
    run's processes (all but the recorder) have ended, with the session still open: it writes
    summary.json, which is then handed to the recorder for run.mcap. ``while_recording_ends`` is
    called once the recorder has the summary, before it is waited for (``swarm run`` collects
    the plots there, as the recorder finishes run.mcap); an exception in it is reported, not
    raised.

    ``interrupt`` (Ctrl-C, SIGTERM: ``swarm.runtime.interrupt``): once it is requested, the
    coordinator is told to stop (SIGTERM); it ends the clock with a stop tick at the step reached,
    on which every other process finishes the step it is in, reports and exits, fabricating no
    step. Every row that reaches the launcher is written, the summary (``finalize``) and the
    figures as for a whole run, and the recorder finishes run.mcap with that summary. A second
    request sends SIGTERM to every process of the run at once."""
    if spawn_method == "fork-server":
        start_fork_server()  # it imports on the other core while this one sets the run up
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "logs").mkdir(exist_ok=True)
    # Every process loads the run's own copy: the effective mission, overrides included.
    write_run_mission(mission, mission_path, out_dir)
    mission_path = out_dir / "mission.yaml"
    run_id = run_id or new_run_id()
    keys = Keys(run_id)
    security = mission.security
    order = mission.chain_order()
    if router is None:
        port = free_loopback_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        bus: BusConfig = secured_router_config(port, security, keys, order, mission.head)
    else:
        endpoint = router
        bus = secured_client_config(router, security, LAUNCHER_ID)
    session: zenoh.Session = open_session(bus)
    inbox = Inbox(session, [keys.telemetry(), f"{keys.prefix}/stats/**"])
    children: dict[str, Child] = {}
    recorded = {agent_id: 0 for agent_id in order}
    stats: dict[str, dict] = {}
    stats_parts: Parts[wire.Stats] = Parts()
    dropped = 0
    started = time.perf_counter()
    faults = ProcessFaults(mission, children)

    next_take = 0.0

    def drain(writer: TimeSeriesWriter) -> int:
        """Take what has arrived, ``TAKE_EVERY_S`` after the last take: the loop around it then
        runs once per batch, not once per message. Returns how many were taken."""
        nonlocal next_take
        pause = next_take - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        next_take = time.monotonic() + TAKE_EVERY_S
        samples = inbox.take()
        for key, payload in samples:
            take(writer, key, payload)
        return len(samples)

    def take(writer: TimeSeriesWriter, key: str, payload: bytes) -> None:
        nonlocal dropped
        try:
            message = wire.decode(payload)
        except wire.WireError:
            dropped += 1
            return
        if (
            isinstance(message, wire.Telemetry)
            and message.sender in recorded
            and key == keys.telemetry(message.sender)
        ):
            if message.step != recorded[message.sender]:
                dropped += 1  # out of order or repeated: the time series stays one row per step
                return
            writer.add_agent_row(message.sender, message.row)
            if message.sender == order[0]:
                world = obstacles_at(mission, message.t)
                writer.add_obstacle_row(message.step, message.t, [(ob.position, ob.radius) for ob in world])
            recorded[message.sender] += 1
            if progress is not None:
                progress(live_steps(recorded, faults.killed), mission.n_steps, time.perf_counter() - started)
        elif isinstance(message, wire.Stats):
            try:
                whole = stats_parts.add(key, message)  # counters in parts: whole once all are in
            except wire.WireError:
                dropped += 1
                return
            if whole is not None:
                stats[f"{key.split('/')[-2]}/{message.sender}"] = whole.stats
        else:
            dropped += 1

    commands = process_commands(
        mission_path,
        mission,
        run_id,
        endpoint,
        realtime,
        record_to=out_dir if record else None,
        recorder_flags=recorder_flags,
    )
    outcome: RunOutcome | None = None
    try:
        with TimeSeriesWriter(
            out_dir, order, len(mission.obstacles), keep_rows=series_written is not None
        ) as writer:
            for name, argv in commands.items():
                children[name] = spawn(argv, out_dir / "logs" / f"{name}.log", spawn_method)
            run_processes = {n: p for n, p in children.items() if n != RECORDER_ID}
            coordinator = children["coordinator"]
            crashed: list[str] = []

            def all_in() -> bool:
                """Every live step recorded and every process's stats in: nothing more will come,
                so the time series can close without waiting for the coordinator to exit."""
                expected = len(run_processes) - len(faults.killed)  # the recorder reports in run.mcap
                return live_steps(recorded, faults.killed) >= mission.n_steps and len(stats) >= expected

            def owed() -> bool:
                """Something is still to come from processes that have ended: the counters of one
                that exited cleanly, or rows an agent's counters say it sent. Nothing may have
                arrived meanwhile (a busy machine), so an empty inbox does not end the wait."""
                clean = [n for n, p in run_processes.items() if p.poll() == 0 and n not in faults.killed]
                if len(stats) < len(clean):
                    return True
                return any(recorded[a] < _rows_sent(stats.get(f"agent/{a}")) for a in order)

            next_check = 0.0
            stopping = False
            """The coordinator has been told to stop (an interrupt)."""
            urged = False
            """Every process of the run has been told to stop (a second interrupt)."""

            def stop_the_clock() -> None:
                """Have the coordinator end the clock with a stop tick at the step reached, on which
                every other process finishes its step, reports and exits."""
                nonlocal stopping
                stopping = True
                faults.release()  # a frozen vehicle must be able to hear the stop tick
                coordinator.send_signal(signal.SIGTERM)

            def heed_interrupt() -> None:
                nonlocal urged
                if interrupt is None or not interrupt.requested:
                    return
                if not stopping:
                    print(f"run: {interrupt.name}: stopping the clock", file=sys.stderr)
                    stop_the_clock()
                if interrupt.urgent and not urged:
                    urged = True
                    print("run: asked again: stopping every process now", file=sys.stderr)
                    for proc in run_processes.values():
                        if proc.poll() is None:
                            proc.send_signal(signal.SIGTERM)

            told_preparing = False
            next_preparing_check = time.monotonic() + PREPARING_NOTICE_S
            while coordinator.poll() is None and not all_in():
                heed_interrupt()
                drain(writer)
                waiting = not told_preparing and not any(recorded.values())
                if waiting and time.monotonic() > next_preparing_check:
                    # A first run compiles the solvers: say why nothing moves yet, once.
                    next_preparing_check = time.monotonic() + PREPARING_NOTICE_S
                    told_preparing = say_who_prepares(session, keys)
                # No fault goes into a run that is being stopped, nor before the mission clock has
                # started (a first row is in): a vehicle killed while it prepares would never come
                # up, and the coordinator would wait for it instead of losing it.
                if not stopping and any(recorded.values()):
                    faults.poll(live_steps(recorded, faults.killed) * mission.timing.control_dt_s)
                if time.monotonic() < next_check:
                    continue
                next_check = time.monotonic() + CHILD_CHECK_S
                crashed = [
                    n for n, p in children.items() if p.poll() not in (None, 0) and n not in faults.killed
                ]
                if crashed:
                    print(
                        f"run: process(es) {crashed} exited with an error; see {out_dir}/logs/",
                        file=sys.stderr,
                    )
                    break
            if crashed and not stopping:
                # The run cannot complete: the clock is stopped as for an interrupt, so that the
                # others finish their step, report and exit now rather than wait for the crashed one.
                stop_the_clock()
            deadline = time.monotonic() + (INTERRUPT_GRACE_S if stopping else DRAIN_TIMEOUT_S)
            if stopping and coordinator.poll() not in (None, 0):
                deadline = time.monotonic()  # it died before its stop tick: nobody will hear one
            faults.release()
            while time.monotonic() < deadline and not all_in():
                heed_interrupt()
                ended = all(p.poll() is not None for p in run_processes.values())
                if drain(writer) == 0 and ended and not owed():
                    break
            if not stopping and owed():
                print(
                    f"run: rows or counters still missing {DRAIN_TIMEOUT_S:g} s after the run ended: "
                    f"steps recorded {recorded}",
                    file=sys.stderr,
                )
            if stopping:
                # What is still running gets its SIGTERM now; what it sends before it exits (its
                # last row, its counters) is still taken below.
                _stop_all(run_processes)
            while drain(writer):
                pass
        if series_written is not None:
            try:
                series_written(writer.run(out_dir, mission))
            except Exception as exc:  # the run's end must go on: summary, recording, exit codes
                print(f"run: after the time series: {type(exc).__name__}: {exc}", file=sys.stderr)
        if dropped:
            stats["launcher"] = {"dropped": dropped}
        outcome = RunOutcome(
            out_dir=out_dir,
            steps_recorded=recorded,
            processes={name: proc.pid for name, proc in children.items()},
            exit_codes=_stop_all(run_processes, exit_grace_s=0.0 if crashed else EXIT_GRACE_S),
            stats=stats,
            wall_s=time.perf_counter() - started,
            killed=set(faults.killed),
            fault_log=faults.log,
            interrupted=interrupt.name if interrupt is not None and interrupt.requested else None,
        )
        if finalize is not None:
            finalize(outcome)
        if RECORDER_ID in children:
            _hand_over_summary(session, keys, out_dir / SUMMARY_FILE if finalize else None)
            if while_recording_ends is not None:
                try:
                    while_recording_ends()
                except Exception as exc:  # the recording must still be waited for
                    print(f"run: while the recording ends: {type(exc).__name__}: {exc}", file=sys.stderr)
            try:
                children[RECORDER_ID].wait(timeout=RECORDER_FINISH_S)
            except subprocess.TimeoutExpired:
                print(
                    f"run: the recorder did not finish in {RECORDER_FINISH_S:g} s; stopping it",
                    file=sys.stderr,
                )
    finally:
        exit_codes = _stop_all(children)  # whatever is still running (everything, after an error)
        inbox.close()
        session.close()
    assert outcome is not None  # set on every path that does not raise
    outcome.exit_codes = exit_codes
    return outcome


INBOX_CAPACITY = 1 << 16
"""Samples each of the launcher's subscriptions holds until the main loop takes them (every
``TAKE_EVERY_S`` while the run goes): far more than a run sends in that time. A full channel
makes Zenoh wait for room, the router with it, rather than drop a row."""


class Inbox:
    """The launcher's subscriptions, their samples held in Zenoh's own FIFO channels until the main
    loop takes them in a batch (``take``). No Python code runs per sample as it arrives: a callback
    would take the GIL in the thread of Zenoh's that the router this process hosts also forwards
    with, and wake a Python thread for every row of every vehicle. A sample received can still be
    on its way when a process has exited (on a busy machine, thousands of them)."""

    def __init__(self, session: zenoh.Session, key_exprs: Sequence[str]) -> None:
        self._subscribers = [
            session.declare_subscriber(key, zenoh.handlers.FifoChannel(INBOX_CAPACITY)) for key in key_exprs
        ]

    def take(self) -> list[tuple[str, bytes]]:
        """Every sample that has arrived, as (key, payload), in order of arrival per subscription."""
        taken: list[tuple[str, bytes]] = []
        for subscriber in self._subscribers:
            while (sample := subscriber.try_recv()) is not None:
                taken.append((str(sample.key_expr), sample.payload.to_bytes()))
        return taken

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()


def _rows_sent(counters: object) -> int:
    """How many telemetry rows an agent's counters (its ``Stats``) say it published: one a step
    it flew or missed (``steps``); 0 where there are no such counters."""
    steps = counters.get("steps") if isinstance(counters, dict) else None
    return steps if isinstance(steps, int) and not isinstance(steps, bool) else 0


def _hand_over_summary(session: zenoh.Session, keys: Keys, summary_path: Path | None) -> None:
    """Give the recorder summary.json, byte for byte, to attach to run.mcap (empty: none is coming)."""
    payload = summary_path.read_bytes() if summary_path is not None and summary_path.exists() else b""
    session.put(keys.recorder_summary, payload, congestion_control=DELIVERY)


def _stop_all(children: dict[str, Child], exit_grace_s: float = 0.0) -> dict[str, int | None]:
    """Give the children ``exit_grace_s`` to end by themselves (a process that has reported its
    counters is on its way out: a signal then would only turn its clean exit into −15), SIGTERM
    whatever still runs, then SIGKILL what has not ended after a grace period."""
    deadline = time.monotonic() + exit_grace_s
    for proc in children.values():
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for proc in children.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for proc in children.values():
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return {name: proc.returncode for name, proc in children.items()}
