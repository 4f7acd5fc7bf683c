"""Heard vehicles' CBF spheres grow with their message's age (``agents.spheres``): the radius as a
function of age, checked against values worked by hand and against integrated motion within the
bounds it assumes; a two-vehicle case where an old message would let the safety spheres overlap
unseen, and the safety filter, given the same sphere, acts; a vehicle not heard for too long is
dropped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.control.safety_filter import SafetyFilter
from agents.spheres import age_margin_m, cbf_spheres, heard_vehicle_radius_m
from agents.vehicle.model import BlueROV2Parameters, VehicleModel
from swarm.mission import ControllerSpec
from swarm.wire import Broadcast, pack_plan

DT = 0.1
SPEC = ControllerSpec()
"""Defaults: r_rb = 0.5 m, vehicle_margin_m = 0.1 m, a_max = 2.5 m/s², speed box 2 m/s per
axis, prediction limit 5 s, cap 0.5 m."""
UNCAPPED = SPEC.model_copy(update={"vehicle_age_margin_cap_m": 1e3})
NO_AGE_MARGIN = SPEC.model_copy(update={"vehicle_age_margin_cap_m": 0.0})
V_BOUND = 2.0 * math.sqrt(3.0)
"""The norm of the 2 m/s body-axis speed box [m/s]."""


@pytest.mark.parametrize(
    ("spec", "age_s", "speed_m_s", "radius_m"),
    [
        # ½·2.5·0.2² = 0.05 (age 0.1 s, one step on): the default link's case, under the fixed
        # 0.1 m margin, which stands alone
        (SPEC, 0.1, 0.7, 1.0 + 0.1),
        # ½·2.5·0.4² = 0.2 > 0.1: the age margin instead
        (SPEC, 0.3, 0.7, 1.0 + 0.2),
        # ½·2.5·2.1² = 5.5 > the 0.5 m cap
        (SPEC, 2.0, 0.7, 1.0 + 0.5),
        # uncapped, τ = 2 s: ½·2.5·4 = 5.0 against (3.464 + 1)·2 = 8.93
        (UNCAPPED, 1.9, 1.0, 1.0 + 5.0),
        # τ = 3 s: ½·2.5·9 = 11.25 against (3.464 + 0)·3 = 10.39: the speed bound is the lower
        (UNCAPPED, 2.9, 0.0, 1.0 + 3 * V_BOUND),
        # τ = 7 s, past the 5 s prediction: min(31.25, 17.32) + 3.464·2
        (UNCAPPED, 6.9, 0.0, 1.0 + 5 * V_BOUND + 2 * V_BOUND),
        # no age margin at all: the fixed margin
        (NO_AGE_MARGIN, 3.0, 1.0, 1.1),
        # a message stamped after the step (clock rounding) counts as new: τ = dt only
        (SPEC, -0.3, 1.0, 1.1),
    ],
)
def test_radius_by_hand(spec: ControllerSpec, age_s: float, speed_m_s: float, radius_m: float) -> None:
    got = heard_vehicle_radius_m(spec, np.array([age_s]), np.array([speed_m_s]), DT)
    assert got.shape == (1,)
    assert got[0] == pytest.approx(radius_m, abs=1e-9)


def test_the_margin_bounds_integrated_motion_within_the_bounds() -> None:
    """Random motions with |a| ≤ a_max and |v| ≤ V, from a reported velocity: the distance from
    the sphere's centre (carried on at that velocity for 5 s, then still) never exceeds the
    uncapped margin, and comes within 15 % of it (the bound is not loose by much)."""
    rng = np.random.default_rng(7)
    a_max, h = UNCAPPED.vehicle_acceleration_bound_m_s2, 0.01
    times = h * np.arange(1, 801)  # 8 s, past the prediction limit
    worst_ratio = 0.0
    for _ in range(200):
        v0 = rng.uniform(-1, 1, 3)
        v0 *= rng.uniform(0, V_BOUND) / np.linalg.norm(v0)
        v, p, centre = v0.copy(), np.zeros(3), np.zeros(3)
        direction = rng.normal(size=3)
        for k, t in enumerate(times):
            if k % 50 == 0:  # a new push every 0.5 s, mostly at the bound
                direction = rng.normal(size=3)
            accel = direction / np.linalg.norm(direction) * a_max * rng.choice([1.0, rng.uniform()])
            stepped = v + accel * h
            # the speed ball's projection moves v by no more than the push: |Δv| ≤ a_max·h
            v_next = stepped * min(1.0, V_BOUND / np.linalg.norm(stepped))
            p = p + 0.5 * (v + v_next) * h
            v = v_next
            centre = v0 * min(t, UNCAPPED.vehicle_prediction_limit_s)
            margin = float(age_margin_m(UNCAPPED, np.array(t), np.array(np.linalg.norm(v0))))
            gap = float(np.linalg.norm(p - centre))
            assert gap <= margin + 1e-9, (t, gap, margin)
            worst_ratio = max(worst_ratio, gap / margin)
    assert worst_ratio > 0.85


def _message(position: list[float], velocity_body: list[float], t: float) -> Broadcast:
    state = (*position, 0.0, 0.0, 0.0, *velocity_body, 0.0, 0.0, 0.0)
    return Broadcast("auv2", round(t / DT), t, tuple(float(v) for v in state))


def test_an_old_message_would_let_the_safety_spheres_overlap_unseen() -> None:
    """B was 1.3 m from A, at rest, when it sent its message; 0.63 s later it has come 0.4 m
    closer at 2 m/s² (within a_max): the two r_rb spheres overlap (0.9 m apart). A 1.1 m sphere
    about the message's position leaves A outside it, and the safety filter passes A's push
    towards B; the sphere grown with the age (1.5 m, its cap) holds A, and the filter, given it,
    pushes A away."""
    t_sent, age = 0.0, 0.632
    b_sent = np.array([1.3, 0.0, 0.0])
    b_true = b_sent - np.array([0.5 * 2.0 * age**2, 0.0, 0.0])
    a_position = np.zeros(3)
    assert np.linalg.norm(b_true - a_position) < 2 * SPEC.safety_radius_m  # the overlap

    model = VehicleModel(BlueROV2Parameters(buoyancy_n=112.8, center_of_gravity_m=(0.0, 0.0, 0.0)))
    guard = SafetyFilter(model, DT, 1, SPEC.force_limit_n, SPEC.torque_limit_nm)
    state = np.zeros(12)
    push = np.array([10.0, 0, 0, 0, 0, 0])  # towards B
    message = _message(b_sent.tolist(), [0.0, 0.0, 0.0], t_sent)
    outcomes = {}
    for name, spec in (("no age margin", NO_AGE_MARGIN), ("age margin", SPEC)):
        one_slot = spec.model_copy(update={"max_obstacles": 0, "max_heard_vehicles": 1})
        spheres = cbf_spheres(one_slot, DT, t_sent + age, a_position, [], [message])
        assert spheres.active[0] == 1.0
        np.testing.assert_allclose(spheres.centres[0, 0], b_sent)  # at rest: the centre stays
        inside = np.linalg.norm(a_position - spheres.centres[0, 0]) < spheres.radii[0]
        guarded = guard.filter(
            state, push, np.zeros(3), spheres.centres[:, 0], spheres.velocities, spheres.radii, spheres.active
        )
        outcomes[name] = (spheres.radii[0], inside, guarded)
    radius, inside, guarded = outcomes["no age margin"]
    assert radius == pytest.approx(1.1) and not inside
    assert not guarded.active, "the stale sphere lets the push through"
    radius, inside, guarded = outcomes["age margin"]
    assert radius == pytest.approx(1.5) and inside
    assert guarded.active and guarded.tau[0] < 0, "pushed away from B"


def test_a_vehicle_not_heard_for_too_long_is_dropped() -> None:
    spec = SPEC.model_copy(update={"max_obstacles": 0, "max_heard_vehicles": 1})
    message = _message([3.0, 0.0, 0.0], [0.5, 0.0, 0.0], 0.0)
    kept = cbf_spheres(spec, DT, 9.9, np.zeros(3), [], [message], forget_after_s=10.0)
    dropped = cbf_spheres(spec, DT, 10.1, np.zeros(3), [], [message], forget_after_s=10.0)
    assert kept.active[0] == 1.0 and kept.radii[0] == pytest.approx(1.5)
    assert dropped.active[0] == 0.0


def test_under_plan_the_sphere_follows_the_plan_the_vehicle_sent() -> None:
    """A vehicle at 1 m/s north that sent a plan to stop where it is: a second later its sphere
    stands at the plan's point, still, where its velocity would have carried it 1 m on (as it
    is with ``extrapolate``, which sends no plan to follow)."""
    plan = pack_plan(np.zeros((6, 3)), np.zeros(3))
    state = (0.0,) * 6 + (1.0,) + (0.0,) * 5
    message = Broadcast("auv2", 0, 0.0, state, plan=plan, plan_dt=0.4)
    centres = {}
    for prediction in ("plan", "extrapolate"):
        spec = SPEC.model_copy(
            update={"max_obstacles": 0, "max_heard_vehicles": 1, "leader_prediction": prediction}
        )
        spheres = cbf_spheres(spec, DT, 1.0, np.array([5.0, 0.0, 0.0]), [], [message])
        centres[prediction] = (spheres.centres[0, 0], spheres.velocities[0])
    np.testing.assert_allclose(centres["plan"][0], [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(centres["plan"][1], [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(centres["extrapolate"][0], [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(centres["extrapolate"][1], [1.0, 0.0, 0.0], atol=1e-9)


def test_the_surface_briefing_tells_every_vehicle_where_the_others_start() -> None:
    """On a modem preset (a surface briefing, ``link.formation_briefing`` > 0) every vehicle has
    the others' start states as messages of t = 0, so a head whose path crosses a vehicle it has
    not heard yet already has its sphere; a real message replaces the briefed one. Without a
    briefing, nothing is told."""
    from agents.agent import AuvAgent
    from tests.support.missions import chain_mission

    starts = [[0.0, 0.0, 2.0], [3.0, 0.0, 2.0], [6.0, 1.0, 2.0]]
    briefed = AuvAgent(chain_mission(starts, link={"preset": "m64"}), "auv1", VehicleModel())
    told = {msg.sender: msg for msg in briefed.knowledge.vehicles()}
    assert sorted(told) == ["auv2", "auv3"]
    for i, agent_id in ((1, "auv2"), (2, "auv3")):
        assert told[agent_id].t == 0.0 and told[agent_id].state[:3] == tuple(starts[i])
        assert told[agent_id] is not briefed.knowledge.leader  # never followed
    state = np.array([*starts[0], *[0.0] * 9])
    spheres = briefed._sensors(0.0, state, [])
    centres = spheres.centres[spheres.active > 0.5][:, 0]
    np.testing.assert_allclose(sorted(centres.tolist()), sorted([starts[1], starts[2]]))
    assert (spheres.radii[spheres.active > 0.5] >= 2 * SPEC.safety_radius_m + SPEC.vehicle_margin_m).all()

    moved = Broadcast("auv2", 30, 3.0, (3.5, 0.0, 2.0, *[0.0] * 9))
    briefed.receive([moved])
    assert {msg.sender: msg for msg in briefed.knowledge.vehicles()}["auv2"] is moved

    plain = AuvAgent(chain_mission(starts), "auv1", VehicleModel())
    assert plain.knowledge.vehicles() == []
