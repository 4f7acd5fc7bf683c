"""Hand-checked cases of the BlueROV2 6-DOF model (agents.vehicle.model) and of its thruster
allocation and saturation (agents.vehicle.thrusters). The ocean current's Gauss-Markov
variation (swarm.sim.plant) is checked in tests/sim/test_ocean_current.py.

Each case is one whose answer follows from the equations by hand:
- at rest, level, no input, the only acceleration is heave from net buoyancy, and with W = B
  the vehicle stays exactly at rest;
- a pure surge force reaches the speed where thrust equals linear + quadratic drag;
- without input, buoyancy or a lever arm of gravity, kinetic energy only decays (C(ν) is
  skew-symmetric, D(ν) positive);
- the kinematics rotate body velocity into NED;
- τ_eq(ξ, v_c) cancels every other force;
- a vehicle moving with the water feels no drag and keeps drifting with it;
- thruster allocation is exact inside the thrust limits and clips outside them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.vehicle.model import BlueROV2Parameters, VehicleModel, body_to_ned, wrap_angle
from agents.vehicle.thrusters import (
    THRUST_FORWARD_MAX_N,
    THRUST_REVERSE_MAX_N,
    THRUSTER_CONFIGURATION,
    ThrusterAllocation,
)

NEUTRAL = BlueROV2Parameters(buoyancy_n=112.8)
"""W = B: neutrally buoyant."""
NEUTRAL_CENTRED = BlueROV2Parameters(buoyancy_n=112.8, center_of_gravity_m=(0.0, 0.0, 0.0))
"""W = B and r_g = r_b = 0: no restoring force or moment at all."""
ZERO_CURRENT = np.zeros(3)


def xdot(
    model: VehicleModel, xi: np.ndarray, tau: np.ndarray, current: np.ndarray = ZERO_CURRENT
) -> np.ndarray:
    return np.asarray(model.dynamics(xi, tau, current)).ravel()


def simulate(
    model: VehicleModel,
    xi0: np.ndarray,
    tau: np.ndarray,
    duration_s: float,
    dt: float = 0.1,
    substeps: int = 10,
) -> np.ndarray:
    """States ξ(0), ξ(dt), …, ξ(duration), shape (steps + 1, 12), τ held, no current."""
    step = model.discrete_step(dt, substeps)
    steps = round(duration_s / dt)
    states = np.empty((steps + 1, 12))
    states[0] = xi0
    for k in range(steps):
        states[k + 1] = np.asarray(step(states[k], tau, ZERO_CURRENT)).ravel()
    return states


# ---- at rest ---------------------------------------------------------------------------------
def test_at_rest_only_heave_from_net_buoyancy() -> None:
    p = BlueROV2Parameters()
    assert p.buoyancy_n - p.weight_n == pytest.approx(2.0)
    d = xdot(VehicleModel(), np.zeros(12), np.zeros(6))
    expected = np.zeros(12)
    expected[8] = -2.0 / (11.5 + 14.57)  # ẇ = −(B − W)/(m − Z_ẇ), negative = up in NED
    assert d[8] == pytest.approx(-0.076716532412735, abs=1e-12)
    np.testing.assert_allclose(d, expected, rtol=0, atol=1e-12)


def test_neutrally_buoyant_vehicle_stays_exactly_at_rest() -> None:
    model = VehicleModel(NEUTRAL)
    np.testing.assert_array_equal(xdot(model, np.zeros(12), np.zeros(6)), np.zeros(12))
    states = simulate(model, np.zeros(12), np.zeros(6), duration_s=10.0)
    assert states.shape == (101, 12)
    np.testing.assert_array_equal(states, np.zeros_like(states))


def test_positively_buoyant_vehicle_rises() -> None:
    """With B > W and no input the vehicle rises (z decreases in NED) towards the heave speed where
    quadratic + linear drag balance the 2 N: 36.99 w² + 5.18 w = 2 → w ≈ −0.1702 m/s."""
    states = simulate(VehicleModel(), np.zeros(12), np.zeros(6), duration_s=20.0)
    w_terminal = -(-5.18 + math.sqrt(5.18**2 + 4 * 36.99 * 2.0)) / (2 * 36.99)
    assert states[-1, 8] == pytest.approx(w_terminal, abs=1e-4)
    assert states[-1, 2] < -2.5
    np.testing.assert_allclose(states[:, [0, 1, 3, 4, 5, 6, 7, 9, 10, 11]], 0.0, atol=1e-12)


# ---- surge -----------------------------------------------------------------------------------
@pytest.mark.parametrize("force_n", [20.0, 5.0, -12.0])
def test_pure_surge_force_reaches_drag_balance_speed(force_n: float) -> None:
    """X = d_lin·u + d_quad·|u|·u with d_lin = 4.03, d_quad = 18.18 (r_g = 0, W = B)."""
    d_lin, d_quad = 4.03, 18.18
    u_star = math.copysign((-d_lin + math.sqrt(d_lin**2 + 4 * d_quad * abs(force_n))) / (2 * d_quad), force_n)
    if force_n == 20.0:
        assert u_star == pytest.approx(0.9439, abs=1e-4)
    tau = np.array([force_n, 0, 0, 0, 0, 0])
    states = simulate(VehicleModel(NEUTRAL_CENTRED), np.zeros(12), tau, duration_s=30.0)
    u_final = states[-1, 6]
    assert u_final == pytest.approx(u_star, abs=1e-3)
    # Residual of the force balance at the final speed.
    assert force_n - d_lin * u_final - d_quad * abs(u_final) * u_final == pytest.approx(0.0, abs=1e-3)
    # Only surge moves: v, w, p, q, r and every other pose component stay zero.
    np.testing.assert_allclose(states[:, [1, 2, 3, 4, 5, 7, 8, 9, 10, 11]], 0.0, atol=1e-12)
    # x grows at u (heading 0): x(30) lies between 30·u* − (a spin-up allowance) and 30·u*.
    assert 30 * u_star - 1.0 < abs(states[-1, 0]) < 30 * abs(u_star)
    assert np.sign(states[-1, 0]) == np.sign(force_n)


def test_surge_with_lowered_centre_of_gravity_pitches() -> None:
    """With the default r_g = (0, 0, 0.02) a surge force does couple into pitch (M_RB off-diagonal
    terms): the test above needs r_g = 0, and this is why."""
    states = simulate(VehicleModel(NEUTRAL), np.zeros(12), np.array([20.0, 0, 0, 0, 0, 0]), duration_s=5.0)
    assert np.max(np.abs(states[:, 10])) > 1e-4  # q
    assert np.max(np.abs(states[:, 4])) > 1e-4  # θ


# ---- energy ----------------------------------------------------------------------------------
def kinetic_energy(params: BlueROV2Parameters, xi: np.ndarray) -> float:
    nu = xi[6:12]
    mass = params.rigid_body_mass_matrix + params.added_mass_matrix
    return 0.5 * float(nu @ mass @ nu)


def test_kinetic_energy_strictly_decays_without_input() -> None:
    params = NEUTRAL_CENTRED
    xi0 = np.zeros(12)
    xi0[6:12] = [0.6, -0.4, 0.3, 0.3, -0.2, 0.5]
    states = simulate(VehicleModel(params), xi0, np.zeros(6), duration_s=20.0, dt=0.05, substeps=2)
    assert np.all(np.isfinite(states))
    assert np.max(np.abs(states[:, 4])) < 1.0  # far from the Euler singularity
    energy = np.array([kinetic_energy(params, x) for x in states])
    assert energy[0] == pytest.approx(
        0.5 * (17.0 * 0.36 + 24.2 * 0.16 + 26.07 * 0.09 + 0.28 * (0.09 + 0.04 + 0.25)), rel=1e-12
    )
    assert np.all(np.diff(energy) < 0), f"energy rose at steps {np.nonzero(np.diff(energy) >= 0)[0]}"
    assert energy[-1] < 0.05 * energy[0]


def test_mass_matrices() -> None:
    p = BlueROV2Parameters()
    m_rb = p.rigid_body_mass_matrix
    np.testing.assert_allclose(m_rb, m_rb.T, atol=0)
    np.testing.assert_allclose(np.diag(m_rb), [11.5, 11.5, 11.5, 0.16, 0.16, 0.16])
    # m·S(r_g) with r_g = (0, 0, 0.02): surge–pitch and sway–roll coupling of 0.23 kg·m.
    assert m_rb[0, 4] == pytest.approx(0.23)
    assert m_rb[1, 3] == pytest.approx(-0.23)
    np.testing.assert_allclose(np.diag(p.added_mass_matrix), [5.5, 12.7, 14.57, 0.12, 0.12, 0.12])


# ---- kinematics ------------------------------------------------------------------------------
def test_yawed_surge_moves_east() -> None:
    xi = np.zeros(12)
    xi[5] = math.pi / 2
    xi[6] = 1.0
    d = xdot(VehicleModel(NEUTRAL_CENTRED), xi, np.zeros(6))
    assert d[0] == pytest.approx(0.0, abs=1e-12)  # ẋ (north)
    assert d[1] == pytest.approx(1.0, abs=1e-12)  # ẏ (east)
    assert d[2] == pytest.approx(0.0, abs=1e-12)  # ż (down)


def test_kinematics_rotation_and_euler_rates() -> None:
    model = VehicleModel(NEUTRAL_CENTRED)
    # Pitch 30° nose up, body surge 1 m/s: NED velocity (cos 30°, 0, −sin 30°) — climbing.
    xi = np.zeros(12)
    xi[4] = math.radians(30)
    xi[6] = 1.0
    d = xdot(model, xi, np.zeros(6))
    np.testing.assert_allclose(d[:3], [math.sqrt(3) / 2, 0.0, -0.5], atol=1e-12)
    # Roll 60°, body yaw rate r = 1: ψ̇ = cos φ / cos θ · r = 0.5, θ̇ = −sin φ · r.
    xi = np.zeros(12)
    xi[3] = math.radians(60)
    xi[11] = 1.0
    d = xdot(model, xi, np.zeros(6))
    np.testing.assert_allclose(d[3:6], [0.0, -math.sqrt(3) / 2, 0.5], atol=1e-12)


def test_body_to_ned_is_a_rotation() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        att = rng.uniform(-1.0, 1.0, 3)
        r = body_to_ned(att)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(body_to_ned(np.array([0, 0, math.pi / 2])) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_wrap_angle() -> None:
    np.testing.assert_allclose(
        wrap_angle(np.array([0.0, math.pi, -math.pi, 3 * math.pi / 2, -3 * math.pi / 2, 7.0])),
        [0.0, math.pi, math.pi, -math.pi / 2, math.pi / 2, 7.0 - 2 * math.pi],
        atol=1e-12,
    )


# ---- equilibrium input -----------------------------------------------------------------------
def test_equilibrium_input_cancels_every_other_force() -> None:
    model = VehicleModel()
    rng = np.random.default_rng(7)
    for _ in range(6):
        xi = np.concatenate(
            [rng.uniform(-10, 10, 3), rng.uniform(-0.8, 0.8, 2), rng.uniform(-3, 3, 1), rng.uniform(-1, 1, 6)]
        )
        current = rng.uniform(-0.5, 0.5, 3)
        tau_eq = np.asarray(model.equilibrium_input(xi, current)).ravel()
        d = xdot(model, xi, tau_eq, current)
        np.testing.assert_allclose(d[6:12], 0.0, atol=1e-12)
        # And the kinematics are untouched by τ.
        np.testing.assert_allclose(d[:6], xdot(model, xi, np.zeros(6), current)[:6], atol=1e-12)


def test_equilibrium_input_at_rest_is_net_buoyancy() -> None:
    tau_eq = np.asarray(VehicleModel().equilibrium_input(np.zeros(12), np.zeros(3))).ravel()
    # Holding still takes 2 N pushing down (+Z in FRD) against the 2 N of net buoyancy.
    np.testing.assert_allclose(tau_eq, [0, 0, 2.0, 0, 0, 0], atol=1e-12)


def test_equilibrium_input_for_steady_surge() -> None:
    xi = np.zeros(12)
    xi[6] = 0.5
    tau_eq = np.asarray(VehicleModel(NEUTRAL_CENTRED).equilibrium_input(xi, np.zeros(3))).ravel()
    np.testing.assert_allclose(tau_eq, [4.03 * 0.5 + 18.18 * 0.25, 0, 0, 0, 0, 0], atol=1e-12)


# ---- current ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("params", "attitude"),
    [
        (NEUTRAL, (0.0, 0.0, 0.7)),  # r_g below the origin: only level attitudes feel no moment
        (NEUTRAL_CENTRED, (0.3, -0.4, 2.0)),  # no restoring moment at all: any attitude
    ],
)
def test_vehicle_moving_with_the_water_drifts_with_it(
    params: BlueROV2Parameters, attitude: tuple[float, float, float]
) -> None:
    model = VehicleModel(params)
    current = np.array([0.24, 0.18, -0.05])
    xi = np.zeros(12)
    xi[:3] = [3.0, -2.0, 5.0]
    xi[3:6] = attitude
    xi[6:9] = body_to_ned(np.array(attitude)).T @ current
    d = xdot(model, xi, np.zeros(6), current)
    np.testing.assert_allclose(d[6:12], 0.0, atol=1e-12)  # no relative velocity, no drag
    np.testing.assert_allclose(d[:3], current, atol=1e-12)  # position moves with the water
    # And over 10 s of integration it keeps doing so.
    step = model.discrete_step(0.1, 10)
    x = xi.copy()
    for _ in range(100):
        x = np.asarray(step(x, np.zeros(6), current)).ravel()
    np.testing.assert_allclose(x[:3], xi[:3] + 10.0 * current, atol=1e-9)
    np.testing.assert_allclose(x[3:], xi[3:], atol=1e-9)


def test_vehicle_at_rest_in_a_current_is_pushed_downstream() -> None:
    """ν = 0 in a 0.3 m/s north current (heading 0): relative velocity −0.3 m/s, so drag pushes
    forward with d_lin·0.3 + d_quad·0.09 = 2.8452 N, accelerating at that over m − X_u̇ = 17 kg."""
    d = xdot(VehicleModel(NEUTRAL_CENTRED), np.zeros(12), np.zeros(6), np.array([0.3, 0.0, 0.0]))
    assert d[6] == pytest.approx((4.03 * 0.3 + 18.18 * 0.09) / 17.0, abs=1e-12)
    np.testing.assert_allclose(d[[7, 8, 9, 10, 11]], 0.0, atol=1e-12)


# ---- thruster allocation ---------------------------------------------------------------------
def test_thruster_configuration_has_full_rank() -> None:
    assert THRUSTER_CONFIGURATION.shape == (6, 8)
    assert np.linalg.matrix_rank(THRUSTER_CONFIGURATION) == 6
    assert (THRUST_REVERSE_MAX_N, THRUST_FORWARD_MAX_N) == (40.2, 51.5)


def test_small_tau_is_produced_unchanged() -> None:
    alloc = ThrusterAllocation()
    tau = np.array([10.0, -5.0, 8.0, 0.5, -0.4, 1.0])
    produced, clipped = alloc.saturate(tau)
    assert clipped is False
    np.testing.assert_allclose(produced, tau, atol=1e-9)
    thrusts = alloc.thrusts(tau)
    assert np.all(thrusts <= THRUST_FORWARD_MAX_N) and np.all(thrusts >= -THRUST_REVERSE_MAX_N)
    np.testing.assert_allclose(THRUSTER_CONFIGURATION @ thrusts, tau, atol=1e-9)


def test_huge_surge_command_is_clipped_by_hand() -> None:
    """X = 1000 N: the least-squares thrusts are ±353.6 N horizontally and ±176.8 N vertically (the
    X and M rows are not orthogonal). Clipped to [−40.2, 51.5] the horizontal thrusters give
    0.707·(2·51.5 + 2·40.2) = 129.66 N of surge, and the unequal forward/reverse limits leave a
    pitch moment 0.06·183.4 − 0.12·183.4 = −11.004 N·m."""
    alloc = ThrusterAllocation()
    produced, clipped = alloc.saturate(np.array([1000.0, 0, 0, 0, 0, 0]))
    assert clipped is True
    thrusts = alloc.thrusts(np.array([1000.0, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(thrusts[:4], [353.607, 353.607, -353.607, -353.607], atol=1e-3)
    np.testing.assert_allclose(thrusts[4:], [-176.803, 176.803, -176.803, 176.803], atol=1e-3)
    np.testing.assert_allclose(produced, [0.707 * 183.4, 0, 0, 0, -0.06 * 183.4, 0], atol=1e-9)


def test_huge_tau_is_clipped_within_thrust_limits() -> None:
    alloc = ThrusterAllocation()
    rng = np.random.default_rng(11)
    for _ in range(10):
        tau = rng.normal(0.0, 1.0, 6) * np.array([1000, 1000, 1000, 100, 100, 100])
        produced, clipped = alloc.saturate(tau)
        assert clipped is True
        thrusts = np.clip(alloc.thrusts(tau), -THRUST_REVERSE_MAX_N, THRUST_FORWARD_MAX_N)
        assert np.any(thrusts == THRUST_FORWARD_MAX_N) or np.any(thrusts == -THRUST_REVERSE_MAX_N)
        np.testing.assert_allclose(produced, THRUSTER_CONFIGURATION @ thrusts, atol=1e-9)
        # No component can exceed what eight thrusters at full thrust can give.
        bound = np.abs(THRUSTER_CONFIGURATION).sum(axis=1) * THRUST_FORWARD_MAX_N
        assert np.all(np.abs(produced) <= bound + 1e-9)
        assert np.linalg.norm(produced) < np.linalg.norm(tau)
