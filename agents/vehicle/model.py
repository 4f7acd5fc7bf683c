"""The BlueROV2 6-DOF model: its parameters and its equations of motion, defined once.

This module owns the only definition of the vehicle dynamics (paper eq. 1, Fossen 2011):

    η̇ = J(η) ν
    M ν̇ = τ − C_RB(ν) ν − C_A(ν_r) ν_r − D(ν_r) ν_r − g(η) + M_A ν̇_c,   ν_r = ν − ν_c

written once in CasADi symbols. The controller uses the symbolic form inside its OCP; the
plant (``swarm.sim.plant``) evaluates the very same CasADi functions numerically. There is no second,
hand-written copy of the equations anywhere in the project.

Conventions (SNAME / Fossen): NED world frame, FRD body frame.
State ξ = [x, y, z, φ, θ, ψ, u, v, w, p, q, r]:
    position [m; NED world], Euler angles roll/pitch/yaw (zyx) [rad],
    linear velocity [m/s; body], angular velocity [rad/s; body].
Input τ = [X, Y, Z, K, M, N]: forces [N; body] and moments [N·m; body] about the origin of the body frame.
Current v_c = [v_N, v_E, v_D]: irrotational water velocity [m/s; NED world].
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from agents.compiled.inplace import InPlaceCall

N_STATE = 12
N_INPUT = 6
N_CURRENT = 3

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
INPUT_NAMES = ("X", "Y", "Z", "K", "M", "N")
POSITION = slice(0, 3)
ATTITUDE = slice(3, 6)
LINEAR_VELOCITY = slice(6, 9)
ANGULAR_VELOCITY = slice(9, 12)
YAW_INDEX = 5
ANGLE_INDICES = (3, 4, 5)


@dataclass(frozen=True)
class BlueROV2Parameters:
    """Rigid-body and hydrodynamic parameters of a BlueROV2.

    Source: C.-J. Wu, "6-DoF modelling and control of a remotely operated vehicle", Flinders
    University, 2018 (the identification used by von Benzon et al., "An open-source benchmark
    simulator: control of a BlueROV2 underwater robot", J. Mar. Sci. Eng. 10(12):1898, 2022).
    Hydrodynamic coefficients are given as positive magnitudes; the equations put the signs in.
    """

    mass_kg: float = 11.5
    """Dry mass m [kg]."""
    weight_n: float = 112.8
    """Weight W = m·g [N]."""
    buoyancy_n: float = 114.8
    """Buoyancy B = ρ·g·∇ [N]; B > W, so the vehicle is 2 N positively buoyant."""
    center_of_gravity_m: tuple[float, float, float] = (0.0, 0.0, 0.02)
    """r_g, centre of gravity relative to the body origin (centre of buoyancy) [m; body]."""
    center_of_buoyancy_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """r_b, centre of buoyancy relative to the body origin [m; body]."""
    inertia_kgm2: tuple[float, float, float] = (0.16, 0.16, 0.16)
    """Diagonal of the inertia tensor about the body origin, I_x, I_y, I_z [kg·m²]."""
    added_mass: tuple[float, ...] = (5.5, 12.7, 14.57, 0.12, 0.12, 0.12)
    """−X_u̇, −Y_v̇, −Z_ẇ [kg] and −K_ṗ, −M_q̇, −N_ṙ [kg·m²]."""
    linear_damping: tuple[float, ...] = (4.03, 6.22, 5.18, 0.07, 0.07, 0.07)
    """−X_u, −Y_v, −Z_w [N·s/m] and −K_p, −M_q, −N_r [N·m·s/rad]."""
    quadratic_damping: tuple[float, ...] = (18.18, 21.66, 36.99, 1.55, 1.55, 1.55)
    """−X_u|u|, −Y_v|v|, −Z_w|w| [N·s²/m²] and −K_p|p|, −M_q|q|, −N_r|r| [N·m·s²/rad²]."""

    @property
    def rigid_body_mass_matrix(self) -> np.ndarray:
        """M_RB [kg, kg·m, kg·m²] (Fossen 2011, eq. 3.44)."""
        m = self.mass_kg
        s_rg = _skew_np(np.asarray(self.center_of_gravity_m))
        top = np.hstack([m * np.eye(3), -m * s_rg])
        bottom = np.hstack([m * s_rg, np.diag(self.inertia_kgm2)])
        return np.vstack([top, bottom])

    @property
    def added_mass_matrix(self) -> np.ndarray:
        """M_A, diagonal (the vehicle's three planes of symmetry) [kg, kg·m²]."""
        return np.diag(self.added_mass)


def _skew_np(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def skew(a: ca.SX) -> ca.SX:
    """S(a) with S(a)·b = a × b."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def rotation_body_to_ned(attitude: ca.SX) -> ca.SX:
    """R(Θ) mapping body-frame vectors to NED, zyx Euler angles (Fossen 2011, eq. 2.18)."""
    phi, theta, psi = attitude[0], attitude[1], attitude[2]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    cpsi, spsi = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth),
        ca.horzcat(spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi),
        ca.horzcat(-sth, cth * sphi, cth * cphi),
    )


def euler_rate_matrix(attitude: ca.SX) -> ca.SX:
    """T(Θ) mapping body angular velocity to Euler-angle rates; singular at θ = ±π/2 (eq. 2.28)."""
    phi, theta = attitude[0], attitude[1]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, tth = ca.cos(theta), ca.tan(theta)
    return ca.vertcat(
        ca.horzcat(1, sphi * tth, cphi * tth),
        ca.horzcat(0, cphi, -sphi),
        ca.horzcat(0, sphi / cth, cphi / cth),
    )


def coriolis_matrix(mass_matrix: np.ndarray, nu: ca.SX) -> ca.SX:
    """C(ν) of a symmetric mass matrix, skew-symmetric form (Fossen 2011, Theorem 3.2).

    Linear in the mass matrix, so it serves both C_RB (with M_RB) and C_A (with M_A).
    """
    m11, m12 = mass_matrix[:3, :3], mass_matrix[:3, 3:]
    m21, m22 = mass_matrix[3:, :3], mass_matrix[3:, 3:]
    nu1, nu2 = nu[:3], nu[3:]
    a = skew(ca.mtimes(m11, nu1) + ca.mtimes(m12, nu2))
    b = skew(ca.mtimes(m21, nu1) + ca.mtimes(m22, nu2))
    zero = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(zero, -a), ca.horzcat(-a, -b))


@dataclass(frozen=True)
class VehicleModel:
    """The BlueROV2 equations of motion as CasADi functions.

    ``dynamics``: ξ̇ = f(ξ, τ, v_c), the one definition.
    ``discrete_step(dt, substeps)``: ξ⁺ = F(ξ, τ, v_c), RK4 with τ and v_c held over the interval
    (paper eq. rk4).
    """

    params: BlueROV2Parameters = field(default_factory=BlueROV2Parameters)

    @cached_property
    def _symbols(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """ξ, τ, v_c and the sum of every force but τ, h(ξ, v_c), such that M ν̇ = τ − h."""
        p = self.params
        xi = ca.SX.sym("xi", N_STATE)
        tau = ca.SX.sym("tau", N_INPUT)
        current_ned = ca.SX.sym("current_ned", N_CURRENT)
        attitude = xi[ATTITUDE]
        nu = xi[6:12]
        omega = xi[ANGULAR_VELOCITY]
        rot = rotation_body_to_ned(attitude)

        current_body = ca.mtimes(rot.T, current_ned)
        nu_c = ca.vertcat(current_body, ca.SX.zeros(3))
        nu_r = nu - nu_c
        # A current constant in NED turns in the body frame as the vehicle rotates.
        nu_c_dot = ca.vertcat(-ca.mtimes(skew(omega), current_body), ca.SX.zeros(3))

        m_rb = p.rigid_body_mass_matrix
        m_a = p.added_mass_matrix
        damping = ca.diag(ca.DM(p.linear_damping)) + ca.diag(ca.DM(p.quadratic_damping) * ca.fabs(nu_r))
        other_forces = (
            ca.mtimes(coriolis_matrix(m_rb, nu), nu)
            + ca.mtimes(coriolis_matrix(m_a, nu_r), nu_r)
            + ca.mtimes(damping, nu_r)
            + restoring_forces(p, attitude)
            - ca.mtimes(ca.DM(m_a), nu_c_dot)
        )
        return xi, tau, current_ned, other_forces

    @cached_property
    def dynamics(self) -> ca.Function:
        xi, tau, current_ned, other_forces = self._symbols
        p = self.params
        attitude = xi[ATTITUDE]
        m_inv = np.linalg.inv(p.rigid_body_mass_matrix + p.added_mass_matrix)
        nu_dot = ca.mtimes(ca.DM(m_inv), tau - other_forces)
        rot = rotation_body_to_ned(attitude)
        eta_dot = ca.vertcat(
            ca.mtimes(rot, xi[LINEAR_VELOCITY]), ca.mtimes(euler_rate_matrix(attitude), xi[ANGULAR_VELOCITY])
        )
        return ca.Function(
            "bluerov2_dynamics",
            [xi, tau, current_ned],
            [ca.vertcat(eta_dot, nu_dot)],
            ["xi", "tau", "current_ned"],
            ["xi_dot"],
        )

    @cached_property
    def equilibrium_input(self) -> ca.Function:
        """τ_eq(ξ, v_c) = h(ξ, v_c): the input that gives ν̇ = 0 at ξ [N, N·m; body]; what it
        takes to hold a velocity against drag, current and net buoyancy."""
        xi, _, current_ned, other_forces = self._symbols
        return ca.Function(
            "bluerov2_equilibrium_input", [xi, current_ned], [other_forces], ["xi", "current_ned"], ["tau"]
        )

    def discrete_step(self, dt: float, substeps: int = 1) -> ca.Function:
        """F(ξ, τ, v_c): RK4 over ``dt`` seconds in ``substeps`` equal steps, τ and v_c held."""
        if dt <= 0 or substeps < 1:
            raise ValueError(f"dt must be > 0 and substeps ≥ 1, got dt={dt}, substeps={substeps}")
        xi = ca.SX.sym("xi", N_STATE)
        tau = ca.SX.sym("tau", N_INPUT)
        current_ned = ca.SX.sym("current_ned", N_CURRENT)
        f = self.dynamics
        h = dt / substeps
        x = xi
        for _ in range(substeps):
            k1 = f(x, tau, current_ned)
            k2 = f(x + h / 2 * k1, tau, current_ned)
            k3 = f(x + h / 2 * k2, tau, current_ned)
            k4 = f(x + h * k3, tau, current_ned)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function(
            "bluerov2_rk4", [xi, tau, current_ned], [x], ["xi", "tau", "current_ned"], ["xi_next"]
        )


def restoring_forces(p: BlueROV2Parameters, attitude: ca.SX) -> ca.SX:
    """g(η), gravity and buoyancy [N, N·m; body] (Fossen 2011, eq. 4.6)."""
    phi, theta = attitude[0], attitude[1]
    w, b = p.weight_n, p.buoyancy_n
    xg, yg, zg = p.center_of_gravity_m
    xb, yb, zb = p.center_of_buoyancy_m
    cth, sth, cphi, sphi = ca.cos(theta), ca.sin(theta), ca.cos(phi), ca.sin(phi)
    return ca.vertcat(
        (w - b) * sth,
        -(w - b) * cth * sphi,
        -(w - b) * cth * cphi,
        -(yg * w - yb * b) * cth * cphi + (zg * w - zb * b) * cth * sphi,
        (zg * w - zb * b) * sth + (xg * w - xb * b) * cth * cphi,
        -(xg * w - xb * b) * cth * sphi - (yg * w - yb * b) * sth,
    )


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles [rad] to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle), 2 * np.pi)


def body_to_ned(attitude: np.ndarray) -> np.ndarray:
    """R(Θ) as a numpy array, for numeric code (same formula, evaluated by CasADi)."""
    return body_to_ned_all(np.asarray(attitude, dtype=float).reshape(1, 3))[0]


def body_to_ned_all(attitudes: np.ndarray) -> np.ndarray:
    """R(Θ_m) for each row Θ_m [rad; φ, θ, ψ] of ``attitudes`` (M, 3), shape (M, 3, 3), in one
    call of CasADi's compiled-in map, through buffers of its own (a call through CasADi's
    matrices costs 40–70 µs, more than the rotations)."""
    attitudes = np.asarray(attitudes, dtype=float)
    if len(attitudes) == 0:
        return np.zeros((0, 3, 3))
    call = _rotation_call(len(attitudes))
    call.io["attitudes"][:] = attitudes.ravel()  # the (3, M) input's transpose in C order
    call()
    # The (3, 3·M) output, R_m side by side, is in column-major: R_mᵀ row after row.
    return call.io["rotations"].reshape(len(attitudes), 3, 3).transpose(0, 2, 1).copy()


def _rotation_call(count: int) -> InPlaceCall:
    """One buffer set per thread: the calls write into them."""
    calls = _ROTATION_CALLS.__dict__.setdefault("by_count", {})
    call = calls.get(count)
    if call is None:
        mapped = _ROTATION_FN.map(count)
        attitudes = mapped.mx_in(0)
        call = calls[count] = InPlaceCall(
            ca.Function("rotations", [attitudes], [mapped(attitudes)], ["attitudes"], ["rotations"])
        )
    return call


_ROTATION_CALLS = threading.local()
_att = ca.SX.sym("att", 3)
_ROTATION_FN = ca.Function("rotation_body_to_ned", [_att], [rotation_body_to_ned(_att)])
del _att
