"""Faults and bad input: the swarm keeps flying and loses nothing.

Unit level: the fault syntax and its errors, ``extends``, the channel's outages, the rolling
commands and what AUV1 holds without them, a follower's re-attachment up the chain, injected
solver failures and unusable solver output. Then whole runs as separate processes: a vehicle
killed mid-run (the chain re-attaches, the run completes), and garbage published on every key of
a running swarm (same figures as the clean run, every piece of garbage dropped and counted).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import yaml

from agents.agent import AuvAgent
from agents.control.controller import usable_input
from agents.control.outcome import StepOutcome
from link_emulator.channel import AcousticChannel
from swarm import wire
from swarm.mission import ControllerSpec, MissionError, load_mission, mission_from_dict, reference_at
from swarm.results import compute_summary, load_run
from swarm.runtime.bus import client_config, free_loopback_port, open_session, router_config
from swarm.runtime.launcher import run_swarm
from swarm.sim.commander import Commander, command_for
from swarm.wire.keys import Keys
from tests.test_runtime import chain_mission

PAPER = Path("mission_files/paper.yaml")
STATE_COLUMNS = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")


# ---- the fault syntax --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text",
    [
        "kill:auv2@40",
        "freeze:auv2@20+3",
        "link-down:auv1-auv2@60+15",
        "solver-fail:auv3@30+2",
        "drop-coordinator@50",
    ],
)
def test_fault_syntax_round_trips(text: str) -> None:
    mission = load_mission(PAPER, faults=[text])
    assert [f.label() for f in mission.faults] == [text]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("kill@3", "needs agent"),
        ("kill:auv9@3", "not in the team"),
        ("link-down:auv1@3+1", "written A-B"),
        ("link-down:auv1-auv1@3+1", "two different agents"),
        ("solver-fail:auv2@3", "needs duration_s"),
        ("drop-coordinator:auv1@3", "takes no agent"),
        ("explode:auv1@2", "expected one of"),
        ("kill:auv2@soon", "must be numbers"),
        ("kill:auv2@500", "not within"),
        ("freeze:auv2@3+-1", "greater than 0"),
    ],
)
def test_bad_faults_are_rejected_by_name(text: str, message: str) -> None:
    with pytest.raises(MissionError, match=message) as info:
        load_mission(PAPER, faults=[text])
    assert str(PAPER) in str(info.value)


def test_fault_files_extend_the_paper_mission() -> None:
    paper = load_mission(PAPER)
    for path in sorted(Path("mission_files/faults").glob("*.yaml")):
        mission = load_mission(path)
        assert mission.faults, path
        assert mission.team == paper.team and mission.obstacles == paper.obstacles
        assert mission.controller.solver == "rti"


def test_extends_merges_and_refuses_cycles(tmp_path: Path) -> None:
    child = tmp_path / "child.yaml"
    child.write_text(
        yaml.safe_dump({"extends": str(PAPER.resolve()), "name": "child", "controller": {"horizon": 15}})
    )
    mission = load_mission(child)
    assert mission.name == "child" and mission.controller.horizon == 15
    assert mission.controller.weights == load_mission(PAPER).controller.weights  # merged, not replaced
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("extends: b.yaml\n")
    b.write_text("extends: a.yaml\n")
    with pytest.raises(MissionError, match="extends itself"):
        load_mission(a)


# ---- the channel's outages -------------------------------------------------------------------
def test_outage_cuts_a_link_both_ways_for_its_window_only() -> None:
    channel = AcousticChannel(range_m=20.0, outages=[("auv1", "auv2", 1.0, 2.0)])
    positions = {"auv1": np.zeros(3), "auv2": np.array([5.0, 0, 0]), "auv3": np.array([0, 5.0, 0])}
    heard = {}
    for t in (0.5, 1.0, 1.5, 2.0):
        inbox = channel.deliver({"auv1": b"from1", "auv2": b"from2"}, positions, t)
        heard[t] = {receiver: sorted(sender for sender, _ in items) for receiver, items in inbox.items()}
    assert heard[0.5]["auv2"] == ["auv1"] and heard[0.5]["auv1"] == ["auv2"]
    for t in (1.0, 1.5):
        assert heard[t]["auv2"] == [] and heard[t]["auv1"] == []
        assert heard[t]["auv3"] == ["auv1", "auv2"]  # only the one link is cut
    assert heard[2.0]["auv2"] == ["auv1"]
    assert channel.counters["auv1->auv2"].dropped_outage == 2
    assert channel.counters["auv2->auv1"].dropped_outage == 2
    assert channel.counters["auv1->auv3"].dropped_outage == 0


# ---- the coordinator's commands --------------------------------------------------------------
def test_commands_cover_a_window_and_stop_when_the_coordinator_drops() -> None:
    mission = load_mission(PAPER, faults=["drop-coordinator@50"])
    commander = Commander(mission)
    sent = {k: commander.command(k, k * 0.1) for k in range(0, 600)}
    times = sorted(k * 0.1 for k, c in sent.items() if c is not None)
    assert times[0] == 0.0 and times[-1] == pytest.approx(49.0)
    assert np.allclose(np.diff(times), mission.network.command_period_s)
    last = sent[490]
    assert max(s.end_s for s in last.reference) == pytest.approx(59.0)
    # What AUV1 knows past the window's end: the pose at its end, held (no rate).
    pose_end, rate_end, _ = reference_at(list(last.reference), 59.0)
    pose_late, rate_late, _ = reference_at(list(last.reference), 80.0)
    np.testing.assert_allclose(pose_late, pose_end)
    assert not rate_late.any() and rate_end.any()
    np.testing.assert_allclose(pose_end, mission.reference_at(59.0)[0])
    # Within the window the command agrees with the mission.
    for t in (49.0, 52.5, 58.9):
        np.testing.assert_allclose(reference_at(list(last.reference), t)[0], mission.reference_at(t)[0])


def test_whole_schedule_command_is_the_mission() -> None:
    mission = load_mission(PAPER)
    command = command_for(mission, 0, 0.0)
    assert list(command.reference) == mission.reference and list(command.formation) == mission.formation


# ---- re-attachment up the chain --------------------------------------------------------------
def broadcast_with_formation(sender: str, t: float, position: list[float], vectors: dict) -> wire.Broadcast:
    state = np.zeros(12)
    state[:3] = position
    formation = {k: wire.FormationEntry(tuple(v), (0.0,) * 6, t) for k, v in vectors.items()}
    return wire.Broadcast(sender, 10, t, tuple(state), formation)


def test_follower_reattaches_to_the_nearest_live_vehicle_with_composed_offset() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2], [-6, 0, 2], [-9, 0, 2]])
    agent = AuvAgent(mission, "auv3")
    a2, a3 = [-3.0, 1.0, 0, 0, 0, 0], [-3.0, 2.0, 0, 0, 0, 0]
    head = broadcast_with_formation("auv1", 1.0, [10, 0, 2], {"auv2": a2, "auv3": a3, "auv4": a3})
    agent.receive([head])
    state = np.zeros(12)
    state[:3] = [4.0, 3.0, 2.0]
    agent.update_team({"auv1", "auv2", "auv3", "auv4"}, 1.0, state)
    assert agent.leader_id == "auv2" and not agent.reconfigurations
    agent.update_team({"auv1", "auv3", "auv4"}, 1.0, state)
    assert agent.leader_id == "auv1" and not agent.detached
    assert agent.offset_chain == ("auv2", "auv3")
    assert agent.reconfigurations[-1]["event"] == "reattached"
    target, leader_positions, mode, _ = agent._commands(1.0, state)
    assert mode == "track"
    np.testing.assert_allclose(target[0, :3], np.array([10, 0, 2]) + np.array(a2[:3]) + np.array(a3[:3]))
    np.testing.assert_allclose(leader_positions[0], [10, 0, 2])


def test_follower_holds_when_the_nearest_live_vehicle_is_out_of_range_then_joins() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2], [-6, 0, 2]])
    agent = AuvAgent(mission, "auv3")
    state = np.zeros(12)
    state[:3] = [-6.0, 0.0, 2.0]
    far = broadcast_with_formation("auv1", 1.0, [30, 0, 2], {"auv2": [-3] + [0] * 5, "auv3": [-3] + [0] * 5})
    agent.receive([far])
    agent.update_team({"auv1", "auv3"}, 1.0, state)
    assert agent.detached and agent.reconfigurations[-1]["event"] == "holding"
    assert agent._commands(1.0, state)[2] == "hold"
    agent.update_team({"auv1", "auv3"}, 1.1, state)
    assert len(agent.reconfigurations) == 1, "a continuing hold is reported once"
    near = broadcast_with_formation("auv1", 2.0, [5, 0, 2], {"auv2": [-3] + [0] * 5, "auv3": [-3] + [0] * 5})
    near = wire.Broadcast(near.sender, 20, near.t, near.state, near.formation)
    agent.receive([near])
    agent.update_team({"auv1", "auv3"}, 2.0, state)
    assert not agent.detached and agent.leader_id == "auv1"
    assert agent._commands(2.0, state)[2] == "track"


def test_head_lost_leaves_its_follower_holding() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2]])
    agent = AuvAgent(mission, "auv2")
    agent.update_team({"auv2"}, 3.0, np.zeros(12))
    assert agent.detached and agent.leader_id is None
    assert agent.reconfigurations[-1]["reason"] == "no live vehicle up the chain"


# ---- solver failures and unusable output -----------------------------------------------------
@pytest.mark.parametrize("solver", ["baseline", "rti"])
def test_injected_solver_failure_takes_the_fallback(solver: str) -> None:
    from agents.control.factory import make_controller
    from agents.control.injection import InjectedSolverFailures
    from agents.vehicle.model import VehicleModel
    from tests.test_rti import INSTANCES

    controller = make_controller(VehicleModel(), ControllerSpec(solver=solver), 0.1, 3)
    injected = InjectedSolverFailures(controller, [(0.1, 0.2)])
    parameters = INSTANCES["leader cruising"]()
    first = injected.make_step(parameters, t=0.0)
    assert not first.fallback
    failed = injected.make_step(parameters, t=0.1)
    assert failed.fallback and failed.status == f"fallback:{StepOutcome.INJECTED_FAILURE.value}"
    # The fallback is the previous plan shifted by one step.
    np.testing.assert_allclose(failed.tau, first.planned_inputs[1])
    assert controller.failures == 1


def test_step_outcomes_are_recorded_as_the_readers_expect() -> None:
    """Each outcome's ``status`` text in the time series, and the outcome and solver text read
    back from it; only a new plan is no fallback."""
    cases = [
        (StepOutcome.SOLVED, "Solve_Succeeded", "Solve_Succeeded"),
        (StepOutcome.SOLVED, "initial:Solve_Succeeded", "initial:Solve_Succeeded"),
        (StepOutcome.FALLBACK, "max_iterations", "fallback:max_iterations"),
        (StepOutcome.FALLBACK, "error:RuntimeError", "fallback:error:RuntimeError"),
        (StepOutcome.INJECTED_FAILURE, "", "fallback:injected_failure"),
        (StepOutcome.DEADLINE_MISS, "", "deadline_miss"),
    ]
    for outcome, solver_status, text in cases:
        assert outcome.status(solver_status) == text
        assert StepOutcome.parse(text) == (outcome, solver_status)
        assert outcome.fallback == (outcome is not StepOutcome.SOLVED)


def test_injected_failures_fall_in_their_windows_only() -> None:
    from agents.control.injection import InjectedSolverFailures

    windows = InjectedSolverFailures(object(), [(1.0, 1.5), (3.0, 3.2)])
    inside = [0.1 * k for k in range(40) if windows.failing_at(0.1 * k)]
    np.testing.assert_allclose(inside, [1.0, 1.1, 1.2, 1.3, 1.4, 3.0, 3.1])


def test_unusable_solver_output_is_refused() -> None:
    spec = ControllerSpec()
    assert usable_input(np.array([50.0, -50, 0, 10, -10, 0]), spec)
    assert not usable_input(np.array([np.nan, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, 0, np.inf]), spec)
    assert not usable_input(np.array([51.0, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, -10.5, 0]), spec)


# ---- whole runs --------------------------------------------------------------------------------
def short_chain(tmp_path: Path, faults: list[dict] | None = None) -> tuple:
    mission = chain_mission(
        [[0, 0, 2], [-3, 0, 2], [-6, 1, 2], [-9, 2, 2]], link={"preset": "ideal"}, duration_s=4.0
    )
    data = mission.model_dump(mode="json")
    data["controller"]["solver"] = "rti"
    data["faults"] = faults or []
    mission = mission_from_dict(data)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return mission, path


def test_killed_vehicle_is_lost_and_its_follower_reattaches(tmp_path: Path) -> None:
    mission, path = short_chain(tmp_path, [{"kind": "kill", "agent": "auv2", "at_s": 1.5}])
    outcome = run_swarm(mission, path, tmp_path / "run", record=False)
    assert outcome.killed == {"auv2"} and outcome.exit_codes["auv2"] == -9
    assert all(code == 0 for name, code in outcome.exit_codes.items() if name != "auv2"), outcome.exit_codes
    assert all(outcome.steps_recorded[a] == mission.n_steps for a in ("auv1", "auv3", "auv4"))
    assert outcome.steps_recorded["auv2"] < mission.n_steps
    lost = outcome.stats["coordinator/coordinator"]["lost"]
    assert [entry["agent"] for entry in lost] == ["auv2"]
    summary = compute_summary(load_run(tmp_path / "run"))
    changes = [(e["agent"], e["from"], e["to"]) for e in summary["reconfigurations"]]
    assert changes == [("auv3", "auv2", "auv1")]
    assert summary["team"]["min_inter_agent_distance_m"] >= 2 * mission.controller.safety_radius_m
    reattached = outcome.stats["agent/auv3"]["reconfigurations"]
    assert reattached[0]["event"] == "reattached" and reattached[0]["lost"] == ["auv2"]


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


def test_garbage_on_every_key_changes_nothing_and_is_counted(tmp_path: Path) -> None:
    mission, path = short_chain(tmp_path)
    agents = mission.chain_order()
    clean = run_swarm(mission, path, tmp_path / "clean", record=False)
    assert all(code == 0 for code in clean.exit_codes.values()), clean.exit_codes

    port = free_loopback_port()
    router = open_session(router_config(port))
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys("garbage-run")
    attacker = open_session(client_config(endpoint))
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
        attacker.close()
        router.close()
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
def test_intruders_change_nothing_when_the_router_enforces_the_rules(tmp_path: Path) -> None:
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
    path = tmp_path / "secured.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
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
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    outcome = run_swarm(mission, path, tmp_path / "run", record=False)
    assert all(outcome.steps_recorded[a] == mission.n_steps for a in ("auv1", "auv3", "auv4")), (
        outcome.steps_recorded
    )
    lost = outcome.stats["coordinator/coordinator"]["lost"]
    assert [(entry["agent"], entry["reason"].split()[0]) for entry in lost] == [("auv2", "silent")]
    summary = compute_summary(load_run(tmp_path / "run"))
    assert ("auv3", "auv2", "auv1") in [(e["agent"], e["from"], e["to"]) for e in summary["reconfigurations"]]
    assert summary["team"]["min_inter_agent_distance_m"] >= 2 * mission.controller.safety_radius_m
