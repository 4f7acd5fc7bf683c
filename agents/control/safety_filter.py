"""The last guard on every applied input: a one-step CBF filter, a small QP.

Whatever the NMPC proposes (a converged plan, the shifted previous plan after a failed solve,
or nothing at all), the input actually sent to the thrusters is the one closest to it that keeps
every sphere's braking-aware barrier from decaying faster than allowed over the next step:

    h_j(ξ) = B_j(p) + T_b·Ḃ_j(ξ),   B_j = ‖p − o_j‖² − (r_rb + r_j)²,   Ḃ_j = 2 (p − o_j)·(R(Θ) v − v_j)
    min_τ (τ − τ_nmpc)ᵀ W (τ − τ_nmpc) + ρ σ²
    s.t. h_j(F(ξ, τ)) ≥ (1 − γ_f)·h_j(ξ) − σ,   |τ| ≤ τ_max,   σ ≥ 0

B alone has relative degree two in τ, so a one-step filter on B could not brake in time; h adds
the closing speed, which the input moves within one step. With h ≥ 0 the gap may close no faster
than gap / T_b. The constraint is linearized in τ around the NMPC input; a filter whose
constraints the NMPC input already meets returns it untouched, so the NMPC's behaviour is the
paper's whenever it is safe. σ keeps the QP solvable; a positive σ is reported.

The filter sees the vehicle at the control samples only, while the plant moves in between; each
sphere's radius is therefore widened by the most a straight chord between two samples that both
clear it can dip into it, L²/(8·r) with L = (speed bound + the sphere's speed)·dt (20 mm for two
vehicles at 2 m/s each, 1.4 mm for a 3 m obstacle passed at 2 m/s).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import casadi as ca
import numpy as np

from agents.compiled.codegen import compiled_if_possible
from agents.compiled.inplace import InPlaceCall
from agents.vehicle.model import LINEAR_VELOCITY, N_INPUT, N_STATE, VehicleModel, rotation_body_to_ned

BRAKING_TIME_S = 0.5
"""T_b: with h ≥ 0 the vehicle may close a gap g no faster than g / T_b (≈ 1 m/s at 0.5 m)."""
FILTER_MARGIN_M = 0.02
"""Added to every sphere's radius: covers the filter's linearization in τ and the difference
between its one RK4 step and the plant's finer integration (≈ 1e-4 m seen)."""
RELAXATION_WEIGHT = 1e9
"""ρ, the cost of σ² [per m⁴]. σ must be the last resort, not a trade: against an input change
weighted about 1 per N², a weight of 1e6 made σ = 5e-3 m² cheaper than the 10 N that would have
braked, and a vehicle closing on a moving sphere drifted 10 mm into its margin."""
FILTER_DECAY = 0.5
"""γ_f: any value in (0, 1] keeps h ≥ 0 invariant; a loose one leaves the NMPC's own CBF (γ = 0.1)
to shape the approach, so the filter acts only when the NMPC's input would really break safety."""


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """Both ways the banner can leave: C's stdout (file descriptor 1), and CasADi's own output
    stream, which its Python bindings send to whatever ``sys.stdout`` is (a test's capture, say)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 1)
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@dataclass
class FilterResult:
    tau: np.ndarray
    """Input to apply [N, N·m; body], shape (6,)."""
    active: bool
    """The NMPC input was changed."""
    relaxation: float
    """σ ≥ 0; positive when no bounded input met every constraint."""


class SafetyFilter:
    def __init__(
        self,
        model: VehicleModel,
        dt: float,
        n_slots: int,
        force_limit_n: float,
        torque_limit_nm: float,
        braking_time_s: float = BRAKING_TIME_S,
        decay: float = FILTER_DECAY,
        speed_limit_m_s: float = 2.0,
    ) -> None:
        self.n_slots = n_slots
        self.decay = decay
        self.u_bound = np.array([force_limit_n] * 3 + [torque_limit_nm] * 3)
        step = model.discrete_step(dt, 1)
        xi = ca.SX.sym("xi", N_STATE)
        tau = ca.SX.sym("tau", N_INPUT)
        current = ca.SX.sym("current", 3)
        centre = ca.SX.sym("centre", 3)
        centre_velocity = ca.SX.sym("centre_velocity", 3)
        radius = ca.SX.sym("radius")

        # Sampled data: the barrier is kept at the samples, and between two of them the vehicle
        # moves along a chord of length L ≤ (its speed bound + the sphere's speed)·dt, which
        # dips at most L²/(8·r) into a sphere of radius r that both ends clear.
        chord = (speed_limit_m_s + ca.norm_2(centre_velocity)) * dt
        kept_radius = radius + FILTER_MARGIN_M + chord**2 / (8 * radius)

        def barrier(state: ca.SX, obstacle_at: ca.SX) -> ca.SX:
            rel = state[:3] - obstacle_at
            velocity_ned = ca.mtimes(rotation_body_to_ned(state[3:6]), state[LINEAR_VELOCITY])
            closing = 2 * ca.dot(rel, velocity_ned - centre_velocity)
            return ca.sumsqr(rel) - kept_radius**2 + braking_time_s * closing

        xi_next = step(xi, tau, current)
        h_now = barrier(xi, centre)
        h_next = barrier(xi_next, centre + centre_velocity * dt)
        one_barrier = ca.Function(
            "cbf_filter_barrier",
            [xi, tau, current, centre, centre_velocity, radius],
            [h_now, h_next, ca.jacobian(h_next, tau)],
        )
        slots = max(n_slots, 1)
        mapped = one_barrier.map(slots)
        xi_in, tau_in = ca.MX.sym("xi", N_STATE), ca.MX.sym("tau", N_INPUT)
        current_in = ca.MX.sym("current", 3)
        centres_in = ca.MX.sym("centres", 3, slots)
        velocities_in = ca.MX.sym("velocities", 3, slots)
        radii_in = ca.MX.sym("radii", 1, slots)
        barriers = mapped(
            ca.repmat(xi_in, 1, slots),
            ca.repmat(tau_in, 1, slots),
            ca.repmat(current_in, 1, slots),
            centres_in,
            velocities_in,
            radii_in,
        )
        self._barriers = InPlaceCall(
            compiled_if_possible(
                ca.Function(
                    "cbf_filter_barriers",
                    [xi_in, tau_in, current_in, centres_in, velocities_in, radii_in],
                    [ca.densify(b) for b in barriers],
                    ["xi", "tau", "current", "centres", "velocities", "radii"],
                    ["h_now", "h_next", "grad"],
                )
            )
        )
        h_sym = ca.SX.sym("H", N_INPUT + 1, N_INPUT + 1)
        a_sym = ca.SX.sym("A", slots, N_INPUT + 1)
        with _stdout_silenced():  # qpOASES prints its licence banner on every instance
            self._qp = ca.conic(
                "cbf_filter_qp",
                "qpoases",
                {"h": h_sym.sparsity(), "a": a_sym.sparsity()},
                {"printLevel": "none", "error_on_fail": False},
            )
        weights = np.ones(N_INPUT)
        weights[3:] = (force_limit_n / torque_limit_nm) ** 2  # same relative effort on moments
        self._hessian = np.diag(np.concatenate([2 * weights, [2 * RELAXATION_WEIGHT]]))
        self._weights = weights

    def filter(
        self,
        state: np.ndarray,
        tau_nmpc: np.ndarray,
        current_ned: np.ndarray,
        centres: np.ndarray,
        centre_velocities: np.ndarray,
        radii: np.ndarray,
        active: np.ndarray,
    ) -> FilterResult:
        """Arrays: ``state`` ξ (12,), ``tau_nmpc`` [N, N·m; body] (6,), ``current_ned`` [m/s; NED] (3,),
        ``centres`` [m; NED] (n, 3), ``centre_velocities`` [m/s; NED] (n, 3), ``radii`` r_rb + r_j [m]
        (n,), ``active`` (n,) of 0/1."""
        tau_nmpc = np.clip(
            np.nan_to_num(tau_nmpc, nan=0.0, posinf=0.0, neginf=0.0), -self.u_bound, self.u_bound
        )
        mask = np.asarray(active) > 0.5
        if self.n_slots == 0 or not mask.any():
            return FilterResult(tau_nmpc, False, 0.0)
        n = self.n_slots
        io = self._barriers.io
        io["xi"][:], io["tau"][:], io["current"][:] = state, tau_nmpc, current_ned
        io["centres"][:], io["velocities"][:] = np.ravel(centres), np.ravel(centre_velocities)
        io["radii"][:] = radii
        self._barriers()
        h_now, h_next = io["h_now"].copy(), io["h_next"].copy()
        grad = io["grad"].reshape(n, N_INPUT).copy()  # row j: ∂h_next,j/∂τ
        required = (1 - self.decay) * h_now
        violated = mask & (h_next < required)
        if not violated.any():
            return FilterResult(tau_nmpc, False, 0.0)
        # Decision z = [δτ (6), σ]: h_next + grad·δτ + σ ≥ required, for active slots.
        a = np.zeros((n, N_INPUT + 1))
        a[:, :N_INPUT] = grad
        a[:, N_INPUT] = 1.0
        lba = np.where(mask, required - h_next, -np.inf)
        lbx = np.concatenate([-self.u_bound - tau_nmpc, [0.0]])
        ubx = np.concatenate([self.u_bound - tau_nmpc, [np.inf]])
        sol = self._qp(
            h=self._hessian, g=np.zeros(N_INPUT + 1), a=a, lba=lba, uba=np.full(n, np.inf), lbx=lbx, ubx=ubx
        )
        z = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(z)):
            # The QP solver gave nothing usable: brake along the worst barrier's gradient.
            worst = int(np.argmin(np.where(mask, h_next - required, np.inf)))
            direction = grad[worst] / (np.linalg.norm(grad[worst]) + 1e-12)
            tau = np.clip(tau_nmpc + direction * self.u_bound, -self.u_bound, self.u_bound)
            return FilterResult(tau, True, float("inf"))
        tau = np.clip(tau_nmpc + z[:N_INPUT], -self.u_bound, self.u_bound)
        return FilterResult(tau, True, float(max(z[N_INPUT], 0.0)))
