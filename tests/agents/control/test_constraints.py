"""The CLF, CBF and stage cost of the OCP (agents.control.ocp.build_stage_functions) on states whose
values can be worked out by hand, and the shapes of the transcribed NLP (agents.control.ocp.transcribe):
its constraint and bound vectors agree in size, and the CBF slack bound s_h ≥ 0 is there by
default and gone with ``cbf_slack_nonnegative=False``.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from agents.control.ocp import (
    OcpDimensions,
    OcpLayout,
    StageFunctions,
    build_stage_functions,
    parameter_size,
    transcribe,
)
from agents.vehicle.model import N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec, Weights

DT = 0.1
W_X, W_U, W_V = Weights().state, Weights().input, Weights().clf


@pytest.fixture(scope="module")
def stage(model: VehicleModel) -> StageFunctions:
    return build_stage_functions(model, ControllerSpec(), DT)


def scalar(value: object) -> float:
    return float(np.asarray(value).item())


# ---- CBF -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("p", "centre", "radius", "expected"),
    [
        ((0, 0, 0), (0, 0, 0), 1.0, -1.0),  # at the centre: −r²
        ((1, 0, 0), (0, 0, 0), 1.0, 0.0),  # on the surface
        ((0, 0.6, 0.8), (0, 0, 0), 1.0, 0.0),  # on the surface, off-axis
        ((3, 4, 0), (0, 0, 0), 1.0, 24.0),  # 25 − 1
        ((25, -3, 2), (25, -3, 2), 1.5, -2.25),
        ((26, -2, 3), (25, -3, 2), 1.5, 3 - 2.25),  # ‖(1,1,1)‖² = 3
        ((10.5, 0, 0), (10, 0, 0), 1.0, -0.75),  # inside
        ((1, 2, 2), (0, 0, 0), 3.0, 0.0),  # ‖(1,2,2)‖ = 3, on the surface
    ],
)
def test_cbf_is_squared_distance_minus_squared_radius(
    stage: StageFunctions, p: tuple, centre: tuple, radius: float, expected: float
) -> None:
    value = scalar(stage.cbf(np.array(p, float), np.array(centre, float), radius))
    assert value == pytest.approx(expected, abs=1e-12)
    direct = float(np.sum((np.array(p, float) - np.array(centre, float)) ** 2) - radius**2)
    assert value == pytest.approx(direct, abs=1e-12)


def test_cbf_sign_separates_inside_from_outside(stage: StageFunctions) -> None:
    centre = np.array([55.0, -3.0, 10.0])
    for d in (0.0, 0.5, 1.999):
        assert scalar(stage.cbf(centre + [d, 0, 0], centre, 2.0)) < 0
    for d in (2.001, 3.0, 20.0):
        assert scalar(stage.cbf(centre + [0, 0, d], centre, 2.0)) > 0


# ---- CLF -------------------------------------------------------------------------------------
def test_default_clf_weights() -> None:
    assert Weights().clf == [1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]


def test_clf_is_weighted_squared_error(stage: StageFunctions) -> None:
    w_v = np.array(Weights().clf)
    target = np.array([1.0, -3.0, 2.0, 0.0, 0.0, 0.3, 0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert scalar(stage.clf(target, target, W_V)) == 0.0
    # Position error (1, 2, 2): V = 1 + 4 + 4 = 9.
    xi = target.copy()
    xi[:3] += [1.0, 2.0, 2.0]
    assert scalar(stage.clf(xi, target, W_V)) == pytest.approx(9.0, abs=1e-12)
    # Attitude error 0.2 rad in each angle: V = 3 · 0.5 · 0.04 = 0.06.
    xi = target.copy()
    xi[3:6] += 0.2
    assert scalar(stage.clf(xi, target, W_V)) == pytest.approx(0.06, abs=1e-12)
    # Velocity error 1 in each of the six: V = 6 · 0.1 = 0.6.
    xi = target.copy()
    xi[6:] += 1.0
    assert scalar(stage.clf(xi, target, W_V)) == pytest.approx(0.6, abs=1e-12)
    rng = np.random.default_rng(2)
    for _ in range(5):
        xi = rng.normal(size=N_STATE)
        tgt = rng.normal(size=N_STATE)
        e = xi - tgt
        assert scalar(stage.clf(xi, tgt, W_V)) == pytest.approx(float(e @ np.diag(w_v) @ e), rel=1e-12)


# ---- stage cost ------------------------------------------------------------------------------
def test_stage_cost_is_zero_at_target_with_equilibrium_input(
    stage: StageFunctions, model: VehicleModel
) -> None:
    rng = np.random.default_rng(4)
    for _ in range(4):
        target = np.concatenate([rng.uniform(-5, 5, 6) * [1, 1, 1, 0.1, 0.1, 1], rng.uniform(-0.5, 0.5, 6)])
        current = rng.uniform(-0.3, 0.3, 3)
        tau_eq = np.asarray(model.equilibrium_input(target, current)).ravel()
        assert scalar(stage.stage_cost(target, tau_eq, target, current, W_X, W_U)) == pytest.approx(
            0.0, abs=1e-12
        )
        # Any other τ costs W_u·Δτ².
        cost = scalar(stage.stage_cost(target, tau_eq + [1, 0, 0, 0, 0, 2], target, current, W_X, W_U))
        assert cost == pytest.approx(0.01 * (1 + 4), abs=1e-12)


def test_stage_cost_at_rest_by_hand(stage: StageFunctions) -> None:
    """Target at rest, level, no current: τ_eq = (0, 0, 2, 0, 0, 0) (net buoyancy). With
    e = (1, 0, 0, …) and τ = 0: 10·1 + 0.01·2² = 10.04."""
    target = np.zeros(N_STATE)
    xi = target.copy()
    xi[0] = 1.0
    assert scalar(stage.stage_cost(xi, np.zeros(N_INPUT), target, np.zeros(3), W_X, W_U)) == pytest.approx(
        10.04, abs=1e-12
    )


def test_absolute_input_cost_is_the_papers(model: VehicleModel) -> None:
    stage = build_stage_functions(model, ControllerSpec(input_cost="absolute"), DT)
    target = np.zeros(N_STATE)
    tau = np.array([1.0, 2.0, 0, 0, 0, 3.0])
    assert scalar(stage.stage_cost(target, tau, target, np.zeros(3), W_X, W_U)) == pytest.approx(
        0.01 * 14, abs=1e-12
    )
    assert scalar(stage.stage_cost(target, np.zeros(N_INPUT), target, np.zeros(3), W_X, W_U)) == 0.0


def test_stage_dynamics_is_one_rk4_step(stage: StageFunctions, model: VehicleModel) -> None:
    xi = np.zeros(N_STATE)
    xi[6] = 0.5
    tau = np.array([5.0, 0, 1.0, 0, 0, 0.2])
    current = np.array([0.1, 0.0, 0.0])
    np.testing.assert_allclose(
        np.asarray(stage.dynamics(xi, tau, current)).ravel(),
        np.asarray(model.discrete_step(DT, 1)(xi, tau, current)).ravel(),
        atol=1e-14,
    )


# ---- transcription ---------------------------------------------------------------------------
@pytest.mark.parametrize(("horizon", "n_slots"), [(4, 0), (5, 3)])
def test_transcribed_sizes_are_consistent(model: VehicleModel, horizon: int, n_slots: int) -> None:
    spec = ControllerSpec(horizon=horizon)
    ocp = transcribe(model, spec, DT, n_slots)
    n = horizon
    n_w = N_STATE * (n + 1) + N_INPUT * n + n + n_slots * n + n
    n_g = N_STATE * (n + 1) + n + n_slots * n + n
    assert ocp.layout.n_w == n_w
    assert ocp.w.shape == (n_w, 1)
    assert ocp.lbw.shape == ocp.ubw.shape == (n_w,)
    assert ocp.constraints.shape == (n_g, 1)
    assert ocp.lbg.shape == ocp.ubg.shape == (n_g,)
    assert ocp.n_param == ocp.p.shape[0] == parameter_size(OcpDimensions(n, n_slots))
    assert ocp.n_param == N_STATE + N_STATE * (n + 1) + 3 + 3 * (n + 1) + 2 + n_slots * (3 * (n + 1) + 2)
    assert np.all(ocp.lbw <= ocp.ubw)
    assert np.all(ocp.lbg <= ocp.ubg)
    # Dynamics (and ξ_0 = ξ_fb) are equalities; CLF and CBF rows ≥ 0; range rows ≤ 0.
    n_eq = N_STATE * (n + 1)
    np.testing.assert_array_equal(ocp.lbg[:n_eq], 0.0)
    np.testing.assert_array_equal(ocp.ubg[:n_eq], 0.0)
    np.testing.assert_array_equal(ocp.lbg[n_eq : n_eq + n + n_slots * n], 0.0)
    assert np.all(np.isposinf(ocp.ubg[n_eq : n_eq + n + n_slots * n]))
    assert np.all(np.isneginf(ocp.lbg[-n:]))
    np.testing.assert_array_equal(ocp.ubg[-n:], 0.0)
    # Input bounds ±50 N, ±10 N·m; velocity bounds ±2 m/s past the first (free) state.
    u = ocp.layout.u
    np.testing.assert_array_equal(ocp.ubw[u], np.tile([50.0] * 3 + [10.0] * 3, n))
    np.testing.assert_array_equal(ocp.lbw[u], -ocp.ubw[u])
    assert np.all(np.isinf(ocp.lbw[:N_STATE])) and np.all(np.isinf(ocp.ubw[:N_STATE]))
    np.testing.assert_array_equal(ocp.ubw[N_STATE + 6 : N_STATE + 9], 2.0)
    np.testing.assert_array_equal(ocp.ubw[N_STATE + 3 : N_STATE + 5], 1.0)


def test_layout_slices_tile_the_decision_vector() -> None:
    layout = OcpLayout.of(OcpDimensions(horizon=6, n_slots=2))
    slices = [layout.x, layout.u, layout.s_v, layout.s_h, layout.s_c]
    assert slices[0].start == 0
    for a, b in zip(slices, slices[1:], strict=False):
        assert a.stop == b.start
    assert slices[-1].stop == layout.n_w == 12 * 7 + 6 * 6 + 6 + 12 + 6
    w = np.arange(layout.n_w, dtype=float)
    assert layout.states(w).shape == (7, 12)
    assert layout.inputs(w)[0, 0] == 84.0
    assert layout.cbf_slacks(w).shape == (2, 6)


@pytest.mark.parametrize("nonnegative", [True, False])
def test_cbf_slack_lower_bound(model: VehicleModel, nonnegative: bool) -> None:
    ocp = transcribe(model, ControllerSpec(horizon=4), DT, n_slots=2, cbf_slack_nonnegative=nonnegative)
    s_h = ocp.layout.s_h
    assert s_h.stop - s_h.start == 8
    if nonnegative:
        np.testing.assert_array_equal(ocp.lbw[s_h], 0.0)
    else:
        assert np.all(np.isneginf(ocp.lbw[s_h]))
    assert np.all(np.isposinf(ocp.ubw[s_h]))
    # The other slacks keep s ≥ 0 either way.
    np.testing.assert_array_equal(ocp.lbw[ocp.layout.s_v], 0.0)
    np.testing.assert_array_equal(ocp.lbw[ocp.layout.s_c], 0.0)


def test_cbf_constraint_row_value(model: VehicleModel) -> None:
    """Evaluate the CBF rows of the transcribed NLP on a hand case: one sphere of radius 1 at the
    origin, the vehicle at x = 3 then x = 2: B_m = 8, B_{m+1} = 3; with s_h = 1 and γ = 0.1 the row
    is 3 − 0.9·8 = −4.2 (the decay condition is violated), and 0 for an inactive slot."""
    n, n_slots = 2, 2
    spec = ControllerSpec(horizon=n)
    ocp = transcribe(model, spec, DT, n_slots)
    layout = ocp.layout
    w = np.zeros(layout.n_w)
    xs = np.zeros((n + 1, N_STATE))
    xs[:, 0] = [3.0, 2.0, 2.0]
    w[layout.x] = xs.ravel()
    w[layout.s_h] = 1.0
    params = np.concatenate(
        [
            xs[0],
            np.zeros(N_STATE * (n + 1)),
            np.zeros(3),
            np.zeros(3 * (n + 1)),
            [0.0, 20.0],
            np.zeros(n_slots * 3 * (n + 1)),
            [1.0, 1.0],  # radii
            [1.0, 0.0],  # slot 0 active, slot 1 empty
        ]
    )
    assert params.size == ocp.n_param
    g = np.asarray(ca.Function("g", [ocp.w, ocp.p], [ocp.constraints])(w, params)).ravel()
    cbf_rows = g[N_STATE * (n + 1) + n : N_STATE * (n + 1) + n + n * n_slots]
    # Row order: for each stage m, each slot j.
    assert cbf_rows[0] == pytest.approx(3.0 - 0.9 * 8.0, abs=1e-12)  # m = 0, slot 0
    assert cbf_rows[1] == 0.0  # m = 0, slot 1 (inactive)
    assert cbf_rows[2] == pytest.approx(3.0 - 0.9 * 3.0, abs=1e-12)  # m = 1, slot 0
    assert math.isclose(cbf_rows[3], 0.0, abs_tol=0)
