"""The controller's settings in a mission: cost weights, solver path and its options, CLF/CBF gains.

Settings live apart from the solvers (``agents.control``) so that a mission is validated, listing
the allowed values, before any solver is built.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from swarm.mission.fields import (
    NonNegativeFloat,
    PositiveFloat,
    Vec6,
    Vec12,
)
from swarm.strict import Strict


class Weights(Strict):
    """Cost and CLF weights (paper eq. 9 and 10). The paper gives none; the defaults
    (W_ξ = diag(10,10,10,5,5,5,1,...), W_u = 0.01·I) track the paper mission within its bounds
    with inputs well inside the thrusters' limits."""

    state: Vec12 = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    """Diagonal of W_ξ (tracking error) [1/m², 1/rad², s²/m², s²/rad²]."""
    input: Vec6 = [0.01] * 6
    """Diagonal of W_u [1/N², 1/(N·m)²]."""
    clf: Vec12 = [1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    """Diagonal of W_v, the CLF V = e^T W_v e."""
    clf_slack: PositiveFloat = 1.0e3
    """W1 in Λ(s_v) = W1·s_v²."""
    cbf_slack: PositiveFloat = 1.0e2
    """W2 in Γ(s_h) = W2·(s_h − 1)²."""
    range_slack: PositiveFloat = 1.0e4
    """Exact-penalty weight on the communication-range slack [1/m²]; see ``ControllerSpec``."""
    state_bound_slack: PositiveFloat = 1.0e4
    """``rti``: exact-penalty weight on the slack of the roll, pitch and angular-rate bounds
    [1/rad, s/rad] (``agents.control.rti``); the baseline keeps those bounds hard."""


class SolverOptions(Strict):
    max_solve_time_s: PositiveFloat = 1.0
    """Wall-time cap of one solve in real-time runs; past it the step falls back to the shifted
    previous plan. Lockstep runs and ``swarm simulate`` cap iterations only, so that their results
    do not depend on the machine's load."""
    max_iterations: Annotated[int, Field(ge=1)] = 150
    """IPOPT iteration cap (every mode)."""
    initial_solve_time_s: PositiveFloat = 30.0
    """Cap of the solve at t = 0, before the mission clock starts (cold start)."""
    reuse_first_solve: bool = True
    """``rti`` and ``acados``: keep the converged solve at t = 0 in the solver cache, keyed by
    everything it is computed from (``agents.control.solution_cache``), and take it from there when a run
    asks for the very same solve again: the same iterate, without the time the solve takes.
    ``false``: always solve."""
    sqp_iterations: Annotated[int, Field(ge=1, le=20)] = 1
    """``rti``: QPs per controller step (1 = a real-time iteration)."""
    sqp_iterations_on_change: Annotated[int, Field(ge=1, le=20)] = 3
    """``rti``: QPs in a step where the problem changed under the plan: the target moved by more
    than ``target_jump_m`` against the last step's (a formation switch), or a CBF sphere came
    on. The shifted plan is then a poor linearization point, and one QP from it a poor step;
    three QPs there track better at the cost of a longer step, and more buy nothing
    (``swarm bench`` shows both)."""
    target_jump_m: PositiveFloat = 0.5
    """``rti``: how far [m] the target's position may move against the last step's shifted
    target before the step counts as a change (``sqp_iterations_on_change``)."""
    qp_max_iterations: Annotated[int, Field(ge=1)] = 200
    """``rti``: HPIPM's interior-point iteration cap per QP."""
    qp_mode: Literal["speed_abs", "speed", "balance", "robust"] = "balance"
    """``rti``: HPIPM's preset (its own trade of speed against robustness). ``balance`` factorizes
    by Cholesky and falls back to the slower LQ factorization only where Cholesky fails;
    ``robust`` always takes LQ, at a longer step for the same closed loop."""
    qp_refinement_steps: Annotated[int, Field(ge=0, le=10)] | None = 0
    """``rti``: HPIPM's iterative refinement steps after each corrector step (``itref_corr_max``);
    ``null``: the preset's own (``balance``: 2, ``robust``: 4). At the QP tolerances above the
    refinement does not change a step, so none (the default) only saves its time."""
    qp_initial_barrier: PositiveFloat | None = 300.0
    """``rti``: HPIPM's initial barrier parameter (``mu0``); ``null``: the preset's own
    (``balance``: 10, ``robust``: 100). A larger start takes fewer interior-point iterations a
    QP on these problems (their first iterate is far from the central path) for the same closed
    loop; 300 is the value of the fewest iterations among those compared."""
    qp_drop_empty_slots: bool = True
    """``rti`` (``qp_interface: direct``): leave an empty CBF slot's row and slack, and an unused
    range row, out of the QP HPIPM is given. They are decoupled from the rest (a zero row without
    bounds; a slack in nothing but its own cost), so the step is the same, from a narrower QP."""
    qp_warm_start: bool = False
    """``rti``: start HPIPM from the previous step's multipliers."""
    hessian_floor: PositiveFloat = 1.0e-4
    """``rti``: smallest eigenvalue each stage's Hessian block is given (its convexification)."""
    qp_interface: Literal["casadi", "direct"] = "direct"
    """``rti``: how HPIPM is called. ``direct``: HPIPM's own OCP QP interface
    (``agents.control.hpipm``), with only the real boxes and the unused rows masked out. ``casadi``:
    through CasADi's ``conic`` (every variable box-bounded at ±1e4 where it is free)."""
    qp_stationarity_tolerance: PositiveFloat = 1.0e-2
    """``rti``: HPIPM's exit tolerance on the QP's stationarity residual (``tol_stat``).
    One real-time iteration's QP rests on a linearization that is itself one step old; solving
    it tighter than this buys nothing but interior-point iterations (``swarm bench`` compares
    the tracking error against HPIPM's robust default of 1e-6)."""
    qp_feasibility_tolerance: PositiveFloat = 1.0e-3
    """``rti``: HPIPM's exit tolerance on the equality, inequality and complementarity
    residuals (``tol_eq``, ``tol_ineq``, ``tol_comp``) [the QP's own units: m, rad, N]."""

    @model_validator(mode="after")
    def _warm_start_needs_casadi(self) -> SolverOptions:
        if self.qp_warm_start and self.qp_interface != "casadi":
            raise ValueError("qp_warm_start is available with qp_interface: casadi only")
        return self


class ControllerSpec(Strict):
    """NMPC-CLF-CBF settings. The paper gives no dt, N, weights, α, γ or r_rb: the defaults are
    a set that flies the paper's missions within the paper's bounds (``docs/controller.md``)."""

    solver: Literal["baseline", "rti", "acados"] = "rti"
    """``rti`` (the default): real-time iterations on a structured QP (HPIPM) with compiled stage
    functions (``agents.control.rti``), many times faster than ``baseline`` a step for a closed
    loop close to its tracking error (``swarm bench``, ``docs/benchmarks.md``). ``baseline``: the
    paper-faithful IPOPT (exact Hessian) through CasADi, the reference the fast path is judged against.
    ``acados``: the same stage-wise OCP by acados' SQP-RTI (``agents.control.acados_rti``), where the
    optional acados is installed; ``swarm bench``'s peer column."""
    horizon: Annotated[int, Field(ge=2, le=200)] = 20
    """N, prediction steps (N·dt = 2 s, about the distance a vehicle needs to stop from 1 m/s)."""
    clf_decay: Annotated[float, Field(gt=0, lt=1)] = 0.1
    """α in V(k+1) ≤ (1 − α)·V(k) + s_v."""
    cbf_decay: Annotated[float, Field(gt=0, le=1)] = 0.1
    """γ in B(k+1) ≥ s_h·(1 − γ)·B(k)."""
    safety_radius_m: PositiveFloat = 0.5
    """r_rb, radius of the AUV's safety sphere (a BlueROV2 is 0.46 × 0.58 × 0.38 m)."""
    weights: Weights = Weights()
    input_cost: Literal["equilibrium", "absolute"] = "equilibrium"
    """``absolute``: the paper's τᵀW_uτ. ``equilibrium``: (τ − τ_eq)ᵀW_u(τ − τ_eq), τ_eq the thrust that
    holds the target's velocity against drag, current and net buoyancy (no steady tracking lag)."""
    force_limit_n: PositiveFloat = 50.0
    """|τ_x|, |τ_y|, |τ_z| ≤ this [N] (inside what the eight T200s can give)."""
    torque_limit_nm: PositiveFloat = 10.0
    """|τ_φ|, |τ_θ|, |τ_ψ| ≤ this [N·m]."""
    linear_speed_limit_m_s: PositiveFloat = 2.0
    """|u|, |v|, |w| ≤ this [m/s]."""
    angular_speed_limit_rad_s: PositiveFloat = 1.5
    """|p|, |q|, |r| ≤ this [rad/s]."""
    attitude_limit_rad: Annotated[float, Field(gt=0, lt=1.5)] = 1.0
    """|φ|, |θ| ≤ this [rad]: keeps the Euler-angle singularity at θ = ±π/2 away."""
    reference_attitude_limit_rad: Annotated[float, Field(gt=0, lt=1.5)] = 0.6
    """Roll and pitch references (and formation targets) are clipped to ± this [rad]."""
    leader_prediction: Literal["hold", "extrapolate", "plan"] = "extrapolate"
    """How a follower uses ξ_L over its horizon: ``hold`` freezes it (the paper), ``extrapolate``
    predicts it at constant velocity (a held target lags a moving leader), ``plan`` follows the
    leader's own predicted path, which every agent then transmits (``plan_points`` points)."""
    plan_points: Annotated[int, Field(ge=2, le=64)] = 6
    """With ``plan``: points of the predicted path sent, evenly spread over the horizon."""
    broadcast_period_s: PositiveFloat | None = None
    """Seconds between an agent's acoustic broadcasts; None: every control step. A modem of a few
    kbit/s cannot carry 10 broadcasts a second (see link_emulator/settings.py)."""
    avoid_vehicles: bool = True
    """Keep clear of every vehicle heard from, with the same CBF as for obstacles."""
    max_heard_vehicles: Annotated[int, Field(ge=0, le=32)] = 3
    """CBF slots for heard vehicles (nearest first)."""
    max_obstacles: Annotated[int, Field(ge=0, le=32)] = 3
    """CBF slots for sensed obstacles (nearest first)."""
    solver_options: SolverOptions = SolverOptions()
    safety_filter: bool = True
    """Guard every applied input with a one-step CBF filter (a small QP)."""
    range_margin_m: NonNegativeFloat = 0.5
    """The OCP keeps followers within d_c − this of their predicted leader: the leader's motion
    that a prediction misses within a step must not break the link."""
    target_reach_m: PositiveFloat | None = 1.5
    """A reference governor: a target farther than this [m] from the vehicle (at the horizon's
    first stage) is brought within it, and moves along the horizon as the true target does
    except toward the vehicle (``agents.targets.governed_target``). The CLF
    asks V ∝ |e|² to fall by α each step, so |e| by about α/2: a decrease the vehicle can give only while
    |e| ≤ 2·Δv·dt/α, Δv the speed it can gain on a moving target (1.5 m at Δv = 0.75 m/s,
    dt = 0.1 s, α = 0.1). Farther, every step saturates thrust and torque on the way, and the
    vehicle's coupled dynamics at full thrust rolled and spun followers beyond their rate bound
    (docs/controller.md: 1.5 m against 2 and 4 m on generated missions). The range constraint
    still acts on the true leader. ``null``: off (the paper's target as it is)."""
    target_closing_speed_m_s: NonNegativeFloat = 0.0
    """With ``target_reach_m``: the governed target also closes on the true one at this speed
    [m/s] along the horizon. Without it (the default) the vehicle closes the gap at the pace the
    1.5 m error sets; 0.25–1 m/s on generated missions saturated more steps, and more vehicles
    spun past their rate bound (docs/controller.md)."""
    leader_timeout_s: PositiveFloat = 10.0
    """A follower predicts its leader from the last message for this long, then holds position."""
    vehicle_prediction_limit_s: PositiveFloat = 5.0
    """A heard vehicle is predicted at constant velocity (with ``leader_prediction: plan``, along
    the plan it sent, then at constant velocity) for at most this long past its last message
    [s]; then its sphere stands still."""
    vehicle_margin_m: NonNegativeFloat = 0.1
    """Added to a heard vehicle's sphere (2·r_rb) [m], the least of its age margin below (the
    larger of the two is added): what a fresh message leaves unknown of two vehicles braking and
    turning near each other. Two followers crossing at a formation switch came 15 mm inside 2·r_rb
    without it, and 39 mm inside 2·r_rb + 5 cm."""
    vehicle_acceleration_bound_m_s2: PositiveFloat = 2.5
    """a_max [m/s²]: the bound taken on how fast a heard vehicle's velocity changes, for the
    age margin of its sphere (``agents.spheres.age_margin_m``). The force bound (50 N) over a
    BlueROV2's mass with added mass gives 2.9 m/s² in surge (17 kg), 2.1 in sway (24 kg) and 1.9
    in heave (26 kg); 2.5 m/s² lies between. It sets the margin of young messages only: from
    0.6 s of age the cap below holds."""
    vehicle_age_margin_cap_m: NonNegativeFloat = 0.5
    """The age margin of a heard vehicle's sphere grows with its message's age τ as
    min(½·a_max·τ², (√3·``linear_speed_limit_m_s`` + its reported speed)·τ) [m], the most it
    can have moved off the sphere's centre (its message's position, carried on at the velocity
    reported), and stops growing at this cap [m]. The bound passes 0.5 m at τ ≈ 0.6 s, so on
    the modem presets the cap holds nearly always: there the sphere keeps 0.5 m more, a margin
    and no longer a bound, so that a message seconds old does not swallow the formation (the
    paper's followers fly 2 m apart; 1.95 s of age would give 4.8 m). A vehicle not heard for longer than the
    leader timeout (``leader_timeout_s``, or twice the schedule's age bound under a MAC) is
    dropped from the spheres, as a stale leader is given up. 0: no age margin."""


