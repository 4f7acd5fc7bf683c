"""The networked runtime over real Zenoh sessions on loopback (multicast scouting off).

- the link emulator's rules (range, delay, per-receiver broadcast), run in a thread and driven
  by a test session through an in-process router;
- the relay of formation vectors down a chain of four, through the emulator;
- the lockstep clock's lead: the coordinator lets the vehicles be one step apart, never two;
- whole runs as separate OS processes: the ideal link in lockstep reproduces ``swarm simulate``
  to 1e-6 m, and two lockstep runs are identical.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agents.agent import AuvAgent
from link_emulator.process import run_link_emulator
from swarm import wire
from swarm.mission import Mission, load_mission, mission_from_dict
from swarm.results import LATER_COLUMNS, load_run
from swarm.runtime.bus import client_config, open_session
from swarm.runtime.coordinator import run_coordinator
from swarm.runtime.launcher import run_swarm
from swarm.runtime.node import DELIVERY
from swarm.sim.commander import command_for
from swarm.sim.simulate import simulate
from swarm.wire.keys import EMULATOR_ID, Keys
from swarm.wire.parts import Parts
from tests.support.bus import open_loopback_router
from tests.support.missions import MissionFile, chain_mission, paper_data, write_mission
from tests.support.runs import STATE_COLUMNS, simulate_and_run


class Harness:
    """The link emulator in a thread and a test session that plays the agents, on a router."""

    def __init__(self, mission: Mission, run_id: str, endpoint: str) -> None:
        self.mission = mission
        self.keys = Keys(run_id)
        self.endpoint = endpoint
        self.deliveries: dict[tuple[str, int], wire.Delivery] = {}
        self.parts_seen = 0
        """Delivery messages received, parts counted one by one."""
        self._delivery_parts: Parts[wire.Delivery] = Parts()
        self._stats_parts: Parts[wire.Stats] = Parts()
        self.stats: dict = {}
        self.session = open_session(client_config(self.endpoint))
        self.subs = [
            self.session.declare_subscriber(self.keys.rx(), self._on_delivery),
            self.session.declare_subscriber(self.keys.stats(), self._on_stats),
        ]
        self.thread = threading.Thread(
            target=run_link_emulator, args=(mission, self.keys, client_config(self.endpoint)), daemon=True
        )
        self.thread.start()
        self._wait_for_emulator()

    def _on_delivery(self, sample) -> None:  # noqa: ANN001 - zenoh.Sample
        message = wire.decode(sample.payload.to_bytes())
        self.parts_seen += 1
        whole = self._delivery_parts.add((message.receiver, message.step), message)
        if whole is not None:
            self.deliveries[(message.receiver, message.step)] = whole

    def _on_stats(self, sample) -> None:  # noqa: ANN001
        whole = self._stats_parts.add("emulator", wire.decode(sample.payload.to_bytes()))
        if whole is not None:
            self.stats = whole.stats

    def _wait_for_emulator(self) -> None:
        deadline = time.monotonic() + 10
        key = self.keys.alive("emulator", EMULATOR_ID)
        while time.monotonic() < deadline:
            if any(r.ok for r in self.session.liveliness().get(key)):
                return
            time.sleep(0.02)
        raise AssertionError("the emulator never announced itself")

    def put(self, key: str, message: wire.RuntimeMessage) -> None:
        self.session.put(key, wire.encode(message), congestion_control=DELIVERY)

    def step(
        self, k: int, broadcasts: dict[str, wire.Broadcast], positions: dict[str, np.ndarray]
    ) -> dict[str, wire.Delivery]:
        t = k * self.mission.timing.control_dt_s
        for agent_id, message in broadcasts.items():
            state = np.zeros(12)
            state[:3] = positions[agent_id]
            # The agents' protocol: the transmission first, then the true state of the step.
            # As the agents put (``swarm.runtime.node.DELIVERY``): a burst is never dropped.
            self.put(self.keys.tx(agent_id), message)
            self.put(self.keys.truth(agent_id), wire.Truth(agent_id, k, t, tuple(state)))
        self.put(self.keys.tick, wire.Tick("coordinator", k, t, 1))
        deadline = time.monotonic() + 10
        agents = self.mission.chain_order()
        while time.monotonic() < deadline:
            if all((a, k) in self.deliveries for a in agents):
                return {a: self.deliveries[(a, k)] for a in agents}
            time.sleep(0.005)
        raise AssertionError(f"no deliveries for step {k}")

    def close(self) -> None:
        self.put(self.keys.tick, wire.Tick("coordinator", 10**6, 1e5, stop=True))
        self.thread.join(timeout=10)
        assert not self.thread.is_alive(), "the emulator did not stop on the stop tick"
        deadline = time.monotonic() + 5
        while not self.stats and time.monotonic() < deadline:  # every part of the counters
            time.sleep(0.01)
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


@contextmanager
def harness(mission: Mission, run_id: str) -> Iterator[Harness]:
    """A ``Harness`` on a router of its own, both closed after the ``with`` block."""
    with open_loopback_router() as endpoint:
        h = Harness(mission, run_id, endpoint)
        try:
            yield h
        finally:
            h.close()


def plain_broadcast(agent_id: str, k: int, t: float, position: np.ndarray) -> wire.Broadcast:
    state = np.zeros(12)
    state[:3] = position
    return wire.Broadcast(agent_id, k, t, tuple(state))


def test_emulator_delivers_to_every_vehicle_in_range_and_none_beyond() -> None:
    positions = {"auv1": np.zeros(3), "auv2": np.array([12.0, 0, 0]), "auv3": np.array([34.0, 0, 0])}
    mission = chain_mission([list(p) for p in positions.values()])
    with harness(mission, "range") as h:
        got = h.step(0, {a: plain_broadcast(a, 0, 0.0, p) for a, p in positions.items()}, positions)
    senders = {a: sorted(s for s, _ in d.items) for a, d in got.items()}
    # d(1,2) = 12 m and d(2,3) = 22 m, d(1,3) = 34 m, with d_c = 20 m.
    assert senders == {"auv1": ["auv2"], "auv2": ["auv1"], "auv3": []}
    links = h.stats["links"]
    assert links["auv1->auv2"]["delivered"] == 1 and links["auv2->auv3"]["dropped_range"] == 1
    assert links["auv1->auv3"]["dropped_range"] == 1 and links["auv3->auv1"]["delivered"] == 0


def test_emulator_delivers_a_large_team_in_parts_and_its_counters_whole() -> None:
    """36 vehicles within range of each other, each broadcast relaying 60 formation vectors:
    every vehicle is delivered about 270 kB in the step, over the 64 kB a receiver reads, and the
    emulator's counters of 1260 links are more than a message's map may hold. Both come in parts,
    and whole once joined; the emulator drops nothing."""
    positions = {f"auv{i + 1}": np.array([2.0 * (i % 6), 2.0 * (i // 6), 2.0]) for i in range(36)}
    mission = chain_mission([list(p) for p in positions.values()], link={"preset": "ideal"})
    vector = wire.FormationEntry((-3.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0)
    broadcasts = {
        a: wire.Broadcast(a, 0, 0.0, (*p, *(0.0,) * 9), {f"auv{100 + j}": vector for j in range(60)})
        for a, p in positions.items()
    }
    with harness(mission, "parts") as h:
        got = h.step(0, broadcasts, positions)
    assert h.parts_seen > len(positions)  # split: more messages than receivers
    for receiver, delivery in got.items():
        assert len(wire.encode(delivery)) > wire.MAX_MESSAGE_BYTES
        assert sorted(s for s, _ in delivery.items) == sorted(a for a in positions if a != receiver)
        assert all(wire.decode(p) == broadcasts[s] for s, p in delivery.items)
    assert len(h.stats["links"]) == 36 * 35 and h.stats["dropped"] == {}
    assert all(link["delivered"] == 1 for link in h.stats["links"].values())


def test_emulator_loses_packets_by_distance() -> None:
    """Loss rises as loss_at_range·(d/d_c)²: certain at d_c, about 0.6 % at 1.5 m."""
    positions = {"auv1": np.zeros(3), "auv2": np.array([20.0, 0, 0]), "auv3": np.array([21.5, 0, 0])}
    mission = chain_mission(
        [list(p) for p in positions.values()], link={"preset": "ideal", "loss_at_range": 1.0}
    )
    steps = 20
    with harness(mission, "loss") as h:
        for k in range(steps):
            h.step(k, {a: plain_broadcast(a, k, k * 0.1, p) for a, p in positions.items()}, positions)
    links = h.stats["links"]
    assert links["auv1->auv2"]["dropped_loss"] == steps and links["auv1->auv2"]["delivered"] == 0
    assert links["auv2->auv3"]["delivered"] >= steps - 1
    assert links["auv1->auv3"]["dropped_range"] == steps  # 21.5 m > d_c: range, not loss


def test_emulator_delays_by_propagation_and_air_time() -> None:
    positions = {"auv1": np.zeros(3), "auv2": np.array([15.0, 0, 0])}
    link = {"preset": "modem", "jitter_s": 0.0, "loss_at_range": 0.0}
    mission = chain_mission([list(p) for p in positions.values()], link=link)
    resolved = mission.link.resolve()
    first_payload = wire.encode(plain_broadcast("auv1", 0, 0.0, positions["auv1"]))
    expected_delay = (
        resolved.air_time_s(len(first_payload)) + 15.0 / resolved.sound_speed_m_s + resolved.fixed_latency_s
    )
    assert expected_delay > 0.1  # longer than a control step: the test sees the delay in steps
    arrival_step = None
    with harness(mission, "delay") as h:
        for k in range(12):
            t = k * 0.1
            got = h.step(k, {a: plain_broadcast(a, k, t, p) for a, p in positions.items()}, positions)
            steps_heard = [
                wire.decode(payload).step for sender, payload in got["auv2"].items if sender == "auv1"
            ]
            if 0 in steps_heard and arrival_step is None:
                arrival_step = k
    # Delivered at the first step whose time is at or after its arrival, not before.
    assert arrival_step == int(np.ceil(expected_delay / 0.1 - 1e-9))
    link_stats = h.stats["links"]["auv1->auv2"]
    assert link_stats["delivered"] >= 1
    assert link_stats["mean_delay_s"] >= 15.0 / 1500.0 + resolved.fixed_latency_s
    assert link_stats["max_delay_s"] >= expected_delay - 1e-9


def test_lockstep_clock_lets_the_vehicles_be_one_step_apart(
    loopback_router: str, loopback_session: zenoh.Session
) -> None:
    """Tick k+1 goes out once every live agent has done step k − 1 (``LOCKSTEP_LEAD``), never
    earlier; the stop tick once the last step is done by all. A test session plays the agents
    and the emulator (their liveliness tokens, their ``done``s) against the real coordinator."""
    mission = chain_mission([[0, 0, 0], [-3, 0, 0]], duration_s=0.5)  # 5 steps
    keys = Keys("lead")
    session = loopback_session
    ticks: list[wire.Tick] = []
    lock = threading.Lock()

    def on_tick(sample) -> None:  # noqa: ANN001 - zenoh.Sample
        with lock:
            ticks.append(wire.decode(sample.payload.to_bytes()))

    subscriber = session.declare_subscriber(keys.tick, on_tick)
    tokens = [session.liveliness().declare_token(keys.alive("agent", a)) for a in ("auv1", "auv2")]
    tokens.append(session.liveliness().declare_token(keys.alive("emulator", EMULATOR_ID)))
    thread = threading.Thread(
        target=run_coordinator, args=(mission, keys, client_config(loopback_router)), daemon=True
    )
    thread.start()

    def ticked() -> list[int]:
        with lock:
            return [tick.step if not tick.stop else -1 for tick in ticks]

    def wait_for(steps: list[int], settle_s: float = 0.5) -> None:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and ticked() != steps:
            time.sleep(0.01)
        time.sleep(settle_s)  # nothing more may come
        assert ticked() == steps

    def done(agent_id: str, k: int) -> None:
        session.put(keys.done(agent_id), wire.encode(wire.Done(agent_id, k, k * 0.1)))

    try:
        wait_for([0, 1])  # no step done yet: ticks 0 and 1
        done("auv1", 0)
        wait_for([0, 1])  # step 0 done by one of two: still no tick 2
        done("auv2", 0)
        wait_for([0, 1, 2])
        done("auv1", 1)
        done("auv1", 2)  # auv1 a step ahead: tick 3 still waits for auv2's step 1
        wait_for([0, 1, 2])
        done("auv2", 1)
        wait_for([0, 1, 2, 3])
        for k in (2, 3):
            done("auv2", k)
        done("auv1", 3)
        wait_for([0, 1, 2, 3, 4])
        done("auv1", 4)
        wait_for([0, 1, 2, 3, 4])  # the stop tick waits for the last step done by all
        done("auv2", 4)
        wait_for([0, 1, 2, 3, 4, -1], settle_s=0.0)
        thread.join(timeout=10)
        assert not thread.is_alive()
    finally:
        subscriber.undeclare()
        for token in tokens:
            token.undeclare()


def test_formation_vectors_relay_down_a_chain_of_four() -> None:
    positions = [[0.0, 0, 2], [-3.0, 0, 2], [-6.0, 1, 2], [-9.0, 3, 2]]
    mission = chain_mission(positions)
    agents = {a: AuvAgent(mission, a) for a in mission.chain_order()}
    agents["auv1"].receive([command_for(mission, 0, 0.0)])
    pos = {a: np.array(p) for a, p in zip(mission.chain_order(), positions, strict=True)}
    first_known: dict[str, int] = {}
    with harness(mission, "relay") as h:
        for k in range(5):
            t = k * 0.1
            broadcasts = {a: agents[a].transmit(k, t, np.concatenate([pos[a], np.zeros(9)])) for a in agents}
            got = h.step(k, broadcasts, pos)
            for a, delivery in got.items():
                agents[a].receive(wire.decode(payload) for _, payload in delivery.items)
                leader = agents[a].knowledge.leader
                if leader is not None and a in leader.formation and a not in first_known:
                    first_known[a] = k
                    expected, _, _ = mission.formation_at(a, t)
                    np.testing.assert_allclose(leader.formation[a].value(t), expected, atol=1e-12)
    # One hop per step: AUV2 hears its vector at step 0, AUV3 at step 1, AUV4 at step 2.
    assert first_known == {"auv2": 0, "auv3": 1, "auv4": 2}
    # Formation information comes from the leader only: AUV4 hears AUV3 and AUV2 but takes only AUV3's.
    assert agents["auv4"].knowledge.leader.sender == "auv3"
    assert set(agents["auv4"].knowledge.heard) == {"auv1", "auv2", "auv3"}


@pytest.fixture(scope="module")
def short_paper(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = paper_data()
    data["duration_s"] = 1.5
    data["name"] = "paper_short"
    data["link"] = {"preset": "ideal"}  # the equivalence is stated for the ideal link
    return write_mission(tmp_path_factory.mktemp("missions") / "paper_short.yaml", data)


def test_ideal_lockstep_run_reproduces_simulate_and_is_deterministic(
    short_paper: Path, tmp_path: Path
) -> None:
    mission = load_mission(short_paper)
    simulate(mission, tmp_path / "simulate", mission_path=short_paper)
    first = run_swarm(mission, short_paper, tmp_path / "run1")
    # Fresh interpreters instead of the fork server: the same run, to the bit.
    second = run_swarm(mission, short_paper, tmp_path / "run2", spawn_method="exec")
    for outcome in (first, second):
        assert all(code == 0 for code in outcome.exit_codes.values()), outcome.exit_codes
        assert outcome.steps_recorded == {a: mission.n_steps for a in mission.chain_order()}
        pids = set(outcome.processes.values())
        assert len(pids) == len(outcome.processes) >= 5
    reference = load_run(tmp_path / "simulate").agents
    runs = [load_run(tmp_path / "run1").agents, load_run(tmp_path / "run2").agents]
    for agent_id in mission.chain_order():
        for column in (*STATE_COLUMNS, *LATER_COLUMNS):  # the plant's resolution as well
            np.testing.assert_allclose(
                runs[0][agent_id][column], reference[agent_id][column], rtol=0, atol=1e-6
            )
        for column in (*STATE_COLUMNS, "tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N", "s_v"):
            np.testing.assert_array_equal(runs[0][agent_id][column], runs[1][agent_id][column])
        np.testing.assert_array_equal(runs[0][agent_id]["status"], runs[1][agent_id]["status"])
    links = first.stats["emulator/emulator"]["links"]
    assert links["auv1->auv2"]["delivered"] == mission.n_steps


def test_delayed_link_lockstep_run_delivers_a_step_ahead_and_reproduces_simulate(
    tmp_path: Path, mission_file: MissionFile
) -> None:
    """On the paper's own link (propagation delay), the emulator delivers step k+1 once step k's
    transmissions are in, before the vehicles have finished step k: the run must still be
    ``swarm simulate``'s, state for state and packet for packet, the last step's transmissions
    (sent, never due) included."""
    data = paper_data()
    data.update(duration_s=1.5, name="paper_short_delayed")
    data.setdefault("controller", {})["solver"] = "rti"
    path = mission_file(data, "paper_short_delayed.yaml")
    mission = load_mission(path)
    assert mission.link.resolve().has_delay
    simulated, outcome = simulate_and_run(mission, path, tmp_path, (*STATE_COLUMNS, *LATER_COLUMNS))
    links = outcome.stats["emulator/emulator"]["links"]
    assert links.keys() == simulated.links.keys()
    for name, counters in simulated.links.items():
        for counter in ("sent", "delivered", "dropped_range"):
            assert links[name][counter] == counters[counter], (name, counter)
    assert links["auv1->auv2"]["delivered"] == mission.n_steps - 1  # step n−1's is still in flight


def test_follower_out_of_range_holds_until_its_leader_comes_within_d_c(tmp_path: Path) -> None:
    """AUV2 starts 24 m from AUV1 (d_c = 20 m); AUV1 comes towards it at 1 m/s. Nothing reaches
    AUV2 while they are out of range, and it holds position; once in range it follows."""
    mission = mission_from_dict(
        {
            "version": 1,
            "name": "out_of_range",
            "duration_s": 7.0,
            "team": [
                {"id": "auv1", "initial_pose": [0, 0, 2, 0, 0, 0]},
                {"id": "auv2", "leader": "auv1", "initial_pose": [24, 0, 2, 0, 0, 0]},
            ],
            "reference": [
                {"start_s": 0, "end_s": 7, "pose": {"a": [0, 0, 2, 0, 0, 0], "b": [1.0, 0, 0, 0, 0, 0]}}
            ],
            "formation": [{"start_s": 0, "end_s": 7, "vectors": {"auv2": {"a": [3, 0, 0, 0, 0, 0]}}}],
            "link": {"preset": "propagation"},
        }
    )
    result = simulate(mission, tmp_path)
    run = load_run(tmp_path).agents
    leader, follower = run["auv1"], run["auv2"]
    distance = np.hypot(leader["x"] - follower["x"], leader["y"] - follower["y"])
    out_of_range = distance > mission.communication_range_m
    assert out_of_range[:10].all() and not out_of_range[-10:].any(), "the test mission must cross d_c"
    never_heard = np.isnan(follower["leader_msg_age_s"])
    # No message crosses the link while the two are out of range ...
    assert never_heard[out_of_range].all()
    assert (follower["mode"][out_of_range] == "hold").all()
    start = np.array([24.0, 0.0, 2.0])
    held = np.column_stack([follower["x"], follower["y"], follower["z"]])[out_of_range]
    assert np.max(np.linalg.norm(held - start, axis=1)) < 0.1
    # ... and once in range the follower hears its leader and tracks within a step or two.
    first_in_range = int(np.argmax(~out_of_range))
    assert (follower["mode"][first_in_range + 2 :] == "track").all()
    assert not never_heard[first_in_range + 2 :].any()
    link = result.links["auv1->auv2"]
    assert link["dropped_range"] == int(out_of_range.sum()) and link["delivered"] > 0


def test_rows_still_on_their_way_when_every_process_has_ended_are_all_recorded(
    short_paper: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The launcher's samples wait in Zenoh's queues until its main loop takes them, so on a busy
    machine every process of a run can have ended with many rows not yet taken (the likely cause
    of a 50-vehicle run that once recorded 72 steps too few). Here every sample is handed over
    1.5 s late, in the order it arrived, long after the processes have exited: every step of
    every vehicle is still recorded, from the counters' count of rows sent rather than from an
    empty inbox."""
    from swarm.runtime import launcher

    delay_s = 1.5
    arrived: list[tuple[float, tuple[str, bytes]]] = []
    take_now = launcher.Inbox.take

    def late(inbox: launcher.Inbox) -> list[tuple[str, bytes]]:
        now = time.monotonic()
        arrived.extend((now, sample) for sample in take_now(inbox))
        due = 0
        while due < len(arrived) and arrived[due][0] <= now - delay_s:
            due += 1
        handed, arrived[:due] = [sample for _, sample in arrived[:due]], []
        return handed

    monkeypatch.setattr(launcher.Inbox, "take", late)
    mission = load_mission(short_paper)
    started = time.monotonic()
    outcome = run_swarm(mission, short_paper, tmp_path / "run", record=False)
    assert all(code == 0 for code in outcome.exit_codes.values()), outcome.exit_codes
    assert outcome.steps_recorded == {a: mission.n_steps for a in mission.chain_order()}
    assert time.monotonic() - started > delay_s
    rows = load_run(tmp_path / "run").agents
    assert all(len(rows[a]["step"]) == mission.n_steps for a in mission.chain_order())
    assert {f"agent/{a}" for a in mission.chain_order()} <= set(outcome.stats)
