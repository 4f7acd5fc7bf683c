"""Faults and bad input in whole runs as separate processes: the swarm keeps flying and loses
nothing. A vehicle killed mid-run (the chain re-attaches, the run completes), garbage published
on every key of a running swarm (same figures as the clean run, every piece of garbage dropped
and counted), intruders against a router that enforces the access rules, and a hung vehicle.

The unit-level checks of the same faults are beside the code they exercise: the fault syntax in
tests/mission/test_faults.py, the channel's outages in tests/link_emulator/test_outages.py, the
rolling commands in tests/sim/test_commander.py, the re-attachment in
tests/agents/test_reattachment.py, solver failures in tests/agents/control/test_solver_failures.py.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from swarm import wire
from swarm.mission import mission_from_dict
from swarm.results import compute_summary, load_run
from swarm.runtime.bus import free_loopback_port, open_session
from swarm.runtime.launcher import DRAIN_TIMEOUT_S, run_swarm
from swarm.wire.keys import Keys
from tests.support.missions import MissionFile, chain_mission, write_mission
from tests.support.runs import STATE_COLUMNS


# ---- whole runs --------------------------------------------------------------------------------
def short_chain(tmp_path: Path, faults: list[dict] | None = None) -> tuple:
    mission = chain_mission(
        [[0, 0, 2], [-3, 0, 2], [-6, 1, 2], [-9, 2, 2]], link={"preset": "ideal"}, duration_s=4.0
    )
    data = mission.model_dump(mode="json")
    data["controller"]["solver"] = "rti"
    data["faults"] = faults or []
    mission = mission_from_dict(data)
    return mission, write_mission(tmp_path / "mission.yaml", data)


def run_with_a_kill(tmp_path: Path, agent_id: str, at_s: float) -> tuple:
    """A short chain whose ``agent_id`` is killed at ``at_s``: it is lost, and every other
    vehicle flies every step and exits 0."""
    mission, path = short_chain(tmp_path, [{"kind": "kill", "agent": agent_id, "at_s": at_s}])
    outcome = run_swarm(mission, path, tmp_path / "run", record=False)
    assert outcome.killed == {agent_id} and outcome.exit_codes[agent_id] == -9
    others = {name: code for name, code in outcome.exit_codes.items() if name != agent_id}
    assert all(code == 0 for code in others.values()), others
    assert all(outcome.steps_recorded[a] == mission.n_steps for a in mission.chain_order() if a != agent_id)
    assert outcome.steps_recorded[agent_id] < mission.n_steps
    assert [entry["agent"] for entry in outcome.stats["coordinator/coordinator"]["lost"]] == [agent_id]
    return mission, outcome


def test_killed_vehicle_is_lost_and_its_follower_reattaches(tmp_path: Path) -> None:
    mission, outcome = run_with_a_kill(tmp_path, "auv2", 1.5)
    summary = compute_summary(load_run(tmp_path / "run"))
    changes = [(e["agent"], e["from"], e["to"]) for e in summary["reconfigurations"]]
    assert changes == [("auv3", "auv2", "auv1")]
    assert summary["team"]["min_inter_agent_distance_m"] >= 2 * mission.controller.safety_radius_m
    reattached = outcome.stats["agent/auv3"]["reconfigurations"]
    assert reattached[0]["event"] == "reattached" and reattached[0]["lost"] == ["auv2"]


def test_vehicle_killed_as_the_clock_starts_is_lost_and_the_others_fly_every_step(tmp_path: Path) -> None:
    _, outcome = run_with_a_kill(tmp_path, "auv4", 0.0)
    assert outcome.fault_log[0]["event"] == "injected" and outcome.fault_log[0]["t"] < 1.0


def garbage(rng: np.random.Generator, keys: Keys, agents: list[str]) -> list[tuple[str, bytes]]:
    """Invalid messages of every kind on every key of the run: random bytes, truncated msgpack,
    wrong types, NaN, wrong lengths, huge arrays, the wrong schema version. Each is checked to
    be invalid first, so that the run's figures must come out unchanged."""
    valid = [
        wire.encode(wire.Tick("coordinator", 3, 0.3, 1, active=tuple(agents))),
        wire.encode(wire.Broadcast("auv1", 3, 0.3, (0.0,) * 12)),
        wire.encode(wire.Truth("auv2", 3, 0.3, (0.0,) * 12)),
        wire.encode(wire.Done("auv3", 3, 0.3)),
    ]
    candidates: list[bytes] = [b"", b"\x00", rng.bytes(40), b"\xff" * 100]
    for payload in valid:
        candidates.append(payload[: len(payload) // 2])
        data = msgpack.unpackb(payload)
        for key, bad in (("v", 2), ("step", -1), ("t", float("nan")), ("sender", "x" * 80), ("kind", "nope")):
            candidates.append(msgpack.packb({**data, key: bad}))
        if "state" in data:
            candidates.append(msgpack.packb({**data, "state": [0.0] * 11}))
            candidates.append(msgpack.packb({**data, "state": [float("inf")] * 12}))
            candidates.append(msgpack.packb({**data, "state": list(range(5000))}))
    invalid = []
    for payload in candidates:
        try:
            wire.decode(payload)
        except wire.WireError:
            invalid.append(payload)
    targets = [keys.tick, *(keys.done(a) for a in agents), keys.command(agents[0])]
    for agent_id in agents:
        targets += [keys.tx(agent_id), keys.rx(agent_id), keys.truth(agent_id), keys.telemetry(agent_id)]
    return [(key, payload) for key in targets for payload in invalid]


def test_garbage_on_every_key_changes_nothing_and_is_counted(
    tmp_path: Path, loopback_router: str, loopback_session: zenoh.Session
) -> None:
    mission, path = short_chain(tmp_path)
    agents = mission.chain_order()
    clean = run_swarm(mission, path, tmp_path / "clean", record=False)
    assert all(code == 0 for code in clean.exit_codes.values()), clean.exit_codes

    endpoint = loopback_router
    keys = Keys("garbage-run")
    attacker = loopback_session
    messages = garbage(np.random.default_rng(5), keys, agents)
    stop = threading.Event()
    sent = 0

    def flood() -> None:
        nonlocal sent
        while not stop.is_set():
            for key, payload in messages:
                attacker.put(key, payload)
                sent += 1
            time.sleep(0.05)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        attacked = run_swarm(
            mission, path, tmp_path / "attacked", router=endpoint, record=False, run_id="garbage-run"
        )
    finally:
        stop.set()
        thread.join(timeout=10)
    assert sent > 10 * len(messages)
    assert all(code == 0 for code in attacked.exit_codes.values()), attacked.exit_codes
    assert attacked.steps_recorded == clean.steps_recorded
    reference, result = load_run(tmp_path / "clean"), load_run(tmp_path / "attacked")
    for agent_id in agents:
        for column in STATE_COLUMNS:
            np.testing.assert_array_equal(result.agents[agent_id][column], reference.agents[agent_id][column])
    assert compute_summary(result)["team"] == compute_summary(reference)["team"]
    dropped = {role: stats.get("dropped", {}) for role, stats in attacked.stats.items()}
    for role in ("coordinator/coordinator", "emulator/emulator", *(f"agent/{a}" for a in agents)):
        assert sum(dropped.get(role, {}).values()) > 0, f"{role} counted no dropped garbage: {dropped}"
    assert attacked.stats["launcher"]["dropped"] > 0


# ---- access control ------------------------------------------------------------------------------
def test_intruders_change_nothing_when_the_router_enforces_the_rules(
    tmp_path: Path, mission_file: MissionFile
) -> None:
    """The run's router enforces the access-control rules (``security:`` on). An intruder without
    credentials cannot join; one holding auv3's credentials forges a command to AUV1, AUV2's
    broadcast, a delivery to AUV1 and a stop tick, all valid messages: none reaches anyone, and
    the run's states equal those of the same run without intruders."""
    import zenoh

    from swarm.runtime.bus import BusConfig
    from swarm.runtime.security import (
        create_credentials,
        principals,
        secured_client_config,
        secured_router_config,
    )

    mission, _ = short_chain(tmp_path)
    agents = mission.chain_order()
    credentials = tmp_path / "credentials.txt"
    create_credentials(credentials, principals(agents))
    data = mission.model_dump(mode="json")
    data["security"] = {"enabled": True, "credentials_file": str(credentials)}
    mission = mission_from_dict(data)
    path = mission_file(data, "secured.yaml")
    clean = run_swarm(mission, path, tmp_path / "clean", record=False)
    assert all(code == 0 for code in clean.exit_codes.values()), clean.exit_codes

    keys = Keys("secured-run")
    port = free_loopback_port()
    router = open_session(secured_router_config(port, mission.security, keys, agents, mission.head))
    endpoint = f"tcp/127.0.0.1:{port}"
    with pytest.raises(zenoh.ZError):
        zenoh.open(BusConfig(mode="client", connect=[endpoint]).zenoh_config())
    intruder = open_session(secured_client_config(endpoint, mission.security, "auv3"))
    forged_reference = [{"start_s": 0, "end_s": 4, "pose": {"a": [50, 50, 50, 0, 0, 0]}}]
    forgeries = [
        (
            keys.command("auv1"),
            wire.encode(
                wire.Command(
                    "coordinator",
                    0,
                    0.0,
                    tuple(mission_from_dict({**data, "reference": forged_reference}).reference),
                    (),
                )
            ),
        ),
        (keys.tx("auv2"), wire.encode(wire.Broadcast("auv2", 5, 0.5, (1.0, 1.0, 2.0) + (0.0,) * 9))),
        (keys.rx("auv1"), wire.encode(wire.Delivery("emulator", 5, 0.5, "auv1", ()))),
        (keys.tick, wire.encode(wire.Tick("coordinator", 5, 0.5, stop=True))),
    ]
    stop = threading.Event()

    def forge() -> None:
        while not stop.is_set():
            for key, payload in forgeries:
                intruder.put(key, payload)
            time.sleep(0.02)

    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        attacked = run_swarm(
            mission, path, tmp_path / "attacked", router=endpoint, record=False, run_id=keys.run_id
        )
    finally:
        stop.set()
        thread.join(timeout=10)
        intruder.close()
        router.close()
    assert all(code == 0 for code in attacked.exit_codes.values()), attacked.exit_codes
    assert attacked.steps_recorded == clean.steps_recorded == {a: mission.n_steps for a in agents}
    reference, result = load_run(tmp_path / "clean"), load_run(tmp_path / "attacked")
    for agent_id in agents:
        for column in STATE_COLUMNS:
            np.testing.assert_array_equal(result.agents[agent_id][column], reference.agents[agent_id][column])
    # Nothing forged got as far as being dropped by a receiver either: the router kept it out.
    assert attacked.stats["emulator/emulator"].get("dropped", {}) == {}


def test_hung_vehicle_is_lost_after_its_silence_and_the_run_goes_on(tmp_path: Path) -> None:
    """auv2's process is stopped (SIGSTOP) for longer than network.agent_silence_s: its token
    stays up, but the coordinator counts it lost for its silence; the rest of the chain goes on."""
    mission, path = short_chain(
        tmp_path, [{"kind": "freeze", "agent": "auv2", "at_s": 1.5, "duration_s": 5.0}]
    )
    data = mission.model_dump(mode="json")
    data["network"]["agent_silence_s"] = 2.0
    mission = mission_from_dict(data)
    write_mission(path, data)
    outcome = run_swarm(mission, path, tmp_path / "run", record=False)
    assert all(outcome.steps_recorded[a] == mission.n_steps for a in ("auv1", "auv3", "auv4")), (
        outcome.steps_recorded
    )
    lost = outcome.stats["coordinator/coordinator"]["lost"]
    assert [(entry["agent"], entry["reason"].split()[0]) for entry in lost] == [("auv2", "silent")]
    summary = compute_summary(load_run(tmp_path / "run"))
    assert ("auv3", "auv2", "auv1") in [(e["agent"], e["from"], e["to"]) for e in summary["reconfigurations"]]
    assert summary["team"]["min_inter_agent_distance_m"] >= 2 * mission.controller.safety_radius_m


def test_a_service_that_dies_ends_the_run_at_once_and_the_others_exit_cleanly(tmp_path: Path) -> None:
    """The link emulator is killed from outside (not a mission fault) mid-run: the launcher stops
    the clock as for an interrupt, the vehicles and the coordinator report and exit by themselves
    (exit 0), every row they sent is kept, and the run ends without waiting out the drain limit."""
    mission, path = short_chain(tmp_path)
    data = mission.model_dump(mode="json")
    data["duration_s"] = 30.0
    mission = mission_from_dict(data)
    write_mission(path, data)
    run_id = f"crash{time.monotonic_ns() % 10**9}"
    killed: list[int] = []

    def kill_the_emulator(done: int, _total: int, _wall_s: float) -> None:
        if done >= 20 and not killed:
            for entry in Path("/proc").iterdir():
                try:
                    command = (entry / "cmdline").read_bytes().replace(b"\0", b" ")
                except OSError:
                    continue
                if b"link-emulator" in command and run_id.encode() in command and entry.name.isdigit():
                    os.kill(int(entry.name), signal.SIGKILL)
                    killed.append(int(entry.name))

    outcome = run_swarm(
        mission, path, tmp_path / "run", record=False, progress=kill_the_emulator, run_id=run_id
    )
    assert len(killed) == 1 and outcome.exit_codes["link_emulator"] == -9
    assert all(code == 0 for name, code in outcome.exit_codes.items() if name != "link_emulator"), (
        outcome.exit_codes
    )
    assert outcome.wall_s < DRAIN_TIMEOUT_S
    flown = outcome.steps_recorded
    assert all(20 <= steps < mission.n_steps for steps in flown.values()), flown
    series = load_run(tmp_path / "run")
    assert all(len(series.agents[a]["t"]) == flown[a] for a in flown)
