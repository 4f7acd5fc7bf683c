"""The fast solver path: OCP_1/OCP_i solved by real-time iterations on a structured QP.

The problem is the stage-wise form of the baseline's OCP (``agents.control.stage``; the same
optimum, with the roll, pitch and angular-rate bounds as exact-penalty soft constraints), laid
out as ``agents.control.stage_layout``.

Each controller step is one real-time iteration (Diehl et al. 2005; as in acados' SQP-RTI):
linearize at the shifted previous solution, build the QP with each stage's exact Hessian of the
Lagrangian made positive definite (eigenvalues floored, ``agents.control.numerics``), and solve
it with HPIPM, through its own OCP QP interface (``agents.control.qp_hpipm``) or CasADi's
``conic`` (``agents.control.qp_conic``), both behind ``agents.control.qp.QpBackend``. The stage
derivatives are one CasADi function, compiled to C once and cached (``agents.compiled.codegen``).
Where that and the project's C helper are compiled, each QP is linearized and solved in two calls
(``agents.control.rti_compiled``); otherwise the stage function is evaluated for all stages in one
call through a ``map`` and the back end fills the QP from Python, with the same numbers.

The first iterate comes from a converged IPOPT solve of the same stage-wise NLP, done at t = 0
before the mission clock starts (``agents.control.first_solve``).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from agents.compiled.inplace import InPlaceCall
from agents.control.controller import ControlStep, HeldPlanSteps, StepCounts, usable_input
from agents.control.first_solve import ConvergedSolve
from agents.control.hpipm import HpipmUnavailable
from agents.control.numerics import plan_is_plausible
from agents.control.ocp import OcpParameters
from agents.control.outcome import StepOutcome
from agents.control.qp import QpBackend, QpResult, StageQp
from agents.control.qp_assembly import assembly_library
from agents.control.qp_conic import ConicQp
from agents.control.qp_hpipm import HpipmQp
from agents.control.rti_compiled import CompiledIteration
from agents.control.stage import N_SETTINGS
from agents.control.stage_ocp import StageWiseOcp, problem_changed
from agents.vehicle.model import N_STATE, VehicleModel
from swarm.mission import ControllerSpec

log = logging.getLogger(__name__)


def qp_backend(ocp: StageWiseOcp) -> QpBackend:
    """The QP back end ``solver_options.qp_interface`` names; CasADi's ``conic`` where HPIPM
    cannot be called directly."""
    if ocp.spec.solver_options.qp_interface == "direct":
        try:
            return HpipmQp(ocp)
        except HpipmUnavailable as error:
            log.warning("HPIPM not callable directly (%s); using CasADi's conic", error)
    return ConicQp(ocp)


def compiled_iteration(
    ocp: StageWiseOcp, backend: QpBackend, stage_in: np.ndarray, stage_out: np.ndarray
) -> CompiledIteration | None:
    """The two-call iteration where the stage derivatives and the C helper are compiled and the
    QP goes to HPIPM directly; None otherwise (the same QP, through Python)."""
    if not isinstance(backend, HpipmQp) or ocp.derivatives_library is None:
        return None
    library = assembly_library()
    if library is None or backend._library is None:
        return None
    try:
        return CompiledIteration(library, ocp, backend, ocp.derivatives_library, stage_in, stage_out)
    except (OSError, AttributeError, RuntimeError) as error:  # a library not as the C expects
        log.warning("the QP is filled and solved from Python: %s", error)
        return None


class RtiController(HeldPlanSteps):
    """``make_step(parameters)``: one real-time iteration of OCP_1/OCP_i (Algorithm 1 with the
    fast path). Same interface and statistics as ``agents.control.controller.NmpcController``.

    A step is one QP (``solver_options.sqp_iterations``; ``sqp_iterations_on_change`` where the
    target jumped or a CBF sphere came on), bounded by HPIPM's iteration cap
    (``qp_max_iterations``), so ``wall_time_caps`` changes nothing here; it is taken for the
    common interface."""

    def __init__(
        self,
        model: VehicleModel,
        spec: ControllerSpec,
        dt: float,
        n_slots: int,
        wall_time_caps: bool = False,
        compile_stages: bool = True,
    ) -> None:
        self.spec = spec
        self.wall_time_caps = wall_time_caps
        self.ocp = ocp = StageWiseOcp(model, spec, dt, n_slots, compile_stages)
        self.layout = layout = ocp.layout
        self.problem = ocp.problem
        self.settings = ocp.settings
        self.compiled = ocp.compiled
        dims = layout.dims
        self._stages = InPlaceCall(ocp.derivatives.map(spec.horizon))
        self._stage_in = self._stages.io["stage_in"].reshape(spec.horizon, dims.n_in)
        """The stage function's input, one row per stage: y_k, λ_k, μ_k, q_k, settings."""
        self._stage_out = self._stages.io["stage_out"].reshape(spec.horizon, dims.n_out)
        """Its output, one row per stage (``StageWiseLayout.out`` slices a row)."""
        self._stage_in[:, dims.n_in - N_SETTINGS :] = self.settings
        self.qp = qp_backend(ocp)
        self.iteration = compiled_iteration(ocp, self.qp, self._stage_in, self._stage_out)
        """The QP linearized and solved in two compiled calls (``agents.control.rti_compiled``),
        where everything it needs is compiled; None: ``fill_qp`` and the back end in Python."""
        self.first_solve = ConvergedSolve(ocp)
        self.first_solve_cached = False
        """Whether the converged first solve came from the solver cache
        (``agents.control.solution_cache``)."""
        self._last_parameters: OcpParameters | None = None
        self._w: np.ndarray | None = None
        """The plan: the primal iterate, shape (n_w,) (``StageWiseLayout``)."""
        self._lam: np.ndarray | None = None
        """The constraint rows' multipliers, shape (n_rows,) (CasADi's sign convention)."""
        self._lam_x = np.zeros(layout.n_w)
        """The variable bounds' multipliers, shape (n_w,) (the ``conic`` back end's warm start)."""
        StepCounts.__init__(self)
        self.resets = 0
        """Steps whose QP failed from the shifted plan and was solved again from a fresh rollout."""

    # ---- Algorithm 1 -----------------------------------------------------------------------
    def make_step(self, parameters: OcpParameters, initial: bool = False) -> ControlStep:
        """One real-time iteration (the converged solve where there is no plan yet); where it
        fails, the step takes the shifted previous plan."""
        started = time.perf_counter()
        q = self.ocp.stage_parameters(parameters)
        changed = problem_changed(self._last_parameters, parameters, self.spec.solver_options.target_jump_m)
        self._last_parameters = parameters
        if self._w is None:
            status, iterations, ok = self._converged_solve(parameters, q)
        else:
            options = self.spec.solver_options
            n_qps = options.sqp_iterations
            if changed:
                n_qps = max(n_qps, options.sqp_iterations_on_change)
            try:
                status, iterations, ok = self._iterate(parameters, q, n_qps)
            except (RuntimeError, np.linalg.LinAlgError) as error:
                # CasADi refuses QP data it finds ill-posed (a NaN bound) by raising; the vehicle
                # must still get a command, and the next step must start from a sane plan.
                log.warning("rti step %d: %s", self.solves, str(error).splitlines()[-1][:200])
                status, iterations, ok = f"error:{type(error).__name__}", 0, False
                self._w, self._lam = self.ocp.fresh_iterate(parameters, self._w), np.zeros_like(self._lam)
                self.resets += 1
        outcome = StepOutcome.SOLVED if ok else StepOutcome.FALLBACK
        return self._record(started, parameters, outcome, status, iterations)

    def fallback_step(self, parameters: OcpParameters, outcome: StepOutcome) -> ControlStep:
        """The step without an iteration: the shifted previous plan, counted as a failure, with
        ``outcome`` (a fallback one, e.g. ``INJECTED_FAILURE``). With no plan yet there is none
        to fall back to: the step is ``make_step``'s converged solve."""
        outcome.require_fallback()
        if self._w is None:
            return self.make_step(parameters)
        started = time.perf_counter()
        self._last_parameters = parameters  # the next step's test of a change is against this one
        return self._record(started, parameters, outcome, "", 0)

    def _iterate(self, parameters: OcpParameters, q: np.ndarray, n_qps: int) -> tuple[str, int, bool]:
        """``n_qps`` real-time iterations from the shifted previous solution. If a QP fails, once
        more from a fresh linearization point: the previous inputs rolled out from the measured
        state, with zero multipliers (so the Hessian is the cost's, convex); the shifted plan
        would otherwise stay the linearization point and keep failing."""
        status, iterations, ok, w, lam = self._attempt(parameters, q, self._w, self._lam, n_qps)
        if not ok:
            self._w, self._lam = self.ocp.fresh_iterate(parameters, self._w), np.zeros_like(self._lam)
            status, retry_iterations, ok, w, lam = self._attempt(parameters, q, self._w, self._lam, n_qps)
            iterations += retry_iterations
            self.resets += 1
        if ok:
            self._w, self._lam = w, lam
        return status, iterations, ok

    def _attempt(
        self, parameters: OcpParameters, q: np.ndarray, w: np.ndarray, lam: np.ndarray, n_qps: int
    ) -> tuple[str, int, bool, np.ndarray, np.ndarray]:
        """``n_qps`` QP steps from (w, lam): the last QP's status, the iterations, whether every
        step was taken, and the iterate reached (the last one accepted)."""
        status, iterations = "no_iteration", 0
        w, lam = w.copy(), lam.copy()
        w[:N_STATE] = parameters.state  # linearize at the measured ξ_0: the QP takes no step there
        for _ in range(n_qps):
            self.fill_qp(w, lam, parameters, q)
            if self.spec.solver_options.qp_warm_start:  # CasADi's interface only (validated)
                self.qp.warm_start(lam, self._lam_x)
            qp = self.solve_qp()
            status, new_lam = qp.status, qp.values["lam_a"]
            iterations += qp.iterations
            if qp.stepped is not None:  # added and tested in the compiled call, the same way
                stepped, acceptable = qp.stepped, qp.acceptable
            else:
                stepped = w + qp.values["x"]
                acceptable = (
                    np.isfinite(new_lam).all()
                    and plan_is_plausible(self.layout.states(stepped), self.spec)
                    and usable_input(self.layout.inputs(stepped)[0], self.spec)
                )
            if not (qp.solved and acceptable):
                return status, iterations, False, w, lam
            w, lam = stepped, new_lam
            self._lam_x = qp.values["lam_x"]
        return status, iterations, True, w, lam

    def fill_qp(self, w: np.ndarray, lam: np.ndarray, parameters: OcpParameters, q: np.ndarray) -> None:
        """Linearize at the iterate (w (n_w,), lam (n_rows,)) with the stage parameters ``q``
        (N, n_q), and write the QP into the back end, or set up the compiled iteration
        (``solve_qp()`` solves it)."""
        if self.iteration is not None:
            self.iteration.fill(w, lam, parameters.state, q, *self.ocp.constraint_bounds(parameters))
            return
        layout = self.layout
        dims = layout.dims
        n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
        stage_in = self._stage_in
        stage_in[:, :n_y] = layout.stages(w)
        stage_in[:, n_y : n_y + N_STATE] = lam[layout.gap_rows].reshape(n, N_STATE)
        stage_in[:, n_y + N_STATE : n_y + N_STATE + n_c] = lam[layout.constraint_rows].reshape(n, n_c)
        stage_in[:, n_y + N_STATE + n_c : dims.n_in - N_SETTINGS] = q
        self._stages()
        out = self._stage_out
        sl = layout.out
        x_next, jac_next, grad, c, jac_c = (out[:, sl[i]] for i in (0, 1, 3, 4, 5))
        lbc, ubc = self.ocp.constraint_bounds(parameters)
        self.qp.fill(
            StageQp(
                w=w,
                state=parameters.state,
                jac_next=jac_next,
                grad=grad,
                c=c,
                jac_c=jac_c,
                hessians=out[:, sl[6]].reshape(n, n_y, n_y),
                gap=x_next - layout.states(w)[1:],
                lbc=lbc,
                ubc=ubc,
            )
        )

    def solve_qp(self) -> QpResult:
        """The QP ``fill_qp`` filled, solved."""
        return (self.iteration or self.qp).solve()

    # ---- the first iterate -------------------------------------------------------------------
    def prepare(self, parameters: OcpParameters) -> None:
        """The converged solve, before the mission clock starts: the first iteration's iterate."""
        self._converged_solve(parameters, self.ocp.stage_parameters(parameters))

    def _converged_solve(self, parameters: OcpParameters, q: np.ndarray) -> tuple[str, int, bool]:
        first = self.first_solve.solve(parameters, q)
        self.first_solve_cached = first.cached
        self._w, self._lam = first.w, first.lam
        return first.status, first.iterations, first.ok

    # ---- plan bookkeeping --------------------------------------------------------------------
    def _shift(self) -> None:
        """Shift primal and dual iterates one stage: the next step's linearization point."""
        self._w = self.ocp.shift_stages(self._w, terminal_state=True)
        self._lam_x = self.ocp.shift_stages(self._lam_x, terminal_state=False)
        self._lam = self.layout.shift_rows(self._lam)
