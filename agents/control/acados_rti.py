"""The fast path's OCP solved by acados' SQP-RTI: ``swarm bench``'s optional third column.

acados is the established peer of the ``rti`` path. To compare like with like, this module hands
acados the very stage problem the ``rti`` path solves (``agents.control.stage_ocp.StageWiseOcp``:
the same cost, dynamics F, CLF, CBF with decay-rate slack, range and soft state bounds, with the
slacks as extra inputs), with the same settings: an exact Hessian with each stage block's
eigenvalues floored at 1e-4 (acados' ``PROJECT`` regularization, whose default floor is that
value), HPIPM on the uncondensed QP (``qp_solver_cond_N = N``), the mission's HPIPM mode,
iteration cap and tolerances, one QP per step (three where the problem changed under the plan,
as ``rti`` does), and the first iterate from the ``rti`` path's converged IPOPT solve
(``agents.control.first_solve``).

acados is optional and never required. It comes from the same ``comma-deps-acados`` wheel as
the optimized BLASFEO (``agents.compiled.blasfeo``), installed aside in ``<prefix>/opt/acados``: its
``acados_template`` is imported from there, after this environment's own CasADi (the wheel's
slimmed copy is removed on install). The generated solver is built once per problem and kept in
the solver cache (``agents.compiled.codegen.cache_dir``), keyed by a hash of the problem and the options
compiled into it.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import json
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from agents.compiled import blasfeo
from agents.compiled.codegen import cache_dir
from agents.control.controller import ControlStep, StepCounts, control_step, usable_input
from agents.control.first_solve import ConvergedSolve
from agents.control.numerics import plan_is_plausible
from agents.control.ocp import OcpParameters, build_stage_functions, input_bound, state_bounds
from agents.control.outcome import StepOutcome
from agents.control.stage import N_SETTINGS, StageProblem, build_stage_problem
from agents.control.stage_ocp import StageWiseOcp, problem_changed
from agents.vehicle.model import N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

log = logging.getLogger(__name__)

ACADOS_DIR = blasfeo.ACADOS_DIR
INFINITY = 1.0e10
"""acados takes a bound beyond ±1e9 (``ACADOS_POS_INFTY``) as absent."""
STATUS_NAMES = {0: "success", 1: "nan", 2: "max_iterations", 3: "min_step", 4: "qp_failure"}
"""acados' return codes (``ACADOS_SUCCESS`` …)."""


class AcadosUnavailable(RuntimeError):
    """acados is not installed here, or its solver could not be built or loaded."""


_template: Any = None


def acados_installed() -> bool:
    """Whether the optional acados is installed here (nothing is loaded to tell)."""
    return (ACADOS_DIR / "acados_template" / "__init__.py").exists()


def acados_template() -> Any:
    """The wheel's ``acados_template`` module, imported once (raises ``AcadosUnavailable``)."""
    global _template
    if _template is not None:
        return _template
    install = ACADOS_DIR / "install"
    if not acados_installed():
        raise AcadosUnavailable(
            f"acados is not installed in {ACADOS_DIR}: python -m agents.compiled.blasfeo install"
        )
    casadi_hpipm = Path(ca.__file__).resolve().parent / "libhpipm.so"
    if blasfeo.is_mapped(casadi_hpipm):
        # Both libraries define the same HPIPM symbols, of different versions: one process
        # holding both crashes.
        raise AcadosUnavailable(
            f"this process has already loaded {casadi_hpipm} (the rti path's HPIPM); "
            "run the acados path in a process of its own"
        )
    # acados' own libraries carry no run path: load them by path, in dependency order, into the
    # global scope, so that libacados and every generated solver find them.
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        try:
            ctypes.CDLL(str(blasfeo.ACADOS_LIBRARIES / name), mode=ctypes.RTLD_GLOBAL)
        except OSError as error:
            raise AcadosUnavailable(f"cannot load {name}: {error}") from error
    # The template finds headers, libraries and its renderer by these; they must be the wheel's
    # whose libraries were just loaded, even where another acados is configured.
    os.environ["ACADOS_SOURCE_DIR"] = str(install)
    os.environ["ACADOS_PYTHON_INTERFACE_PATH"] = str(ACADOS_DIR / "acados_template")
    os.environ["TERA_PATH"] = str(install / "bin" / "t_renderer")
    parent = str(ACADOS_DIR.parent)
    if parent not in sys.path:
        sys.path.append(parent)  # after site-packages: this environment's CasADi comes first
    with _quiet():
        from acados import acados_template as template  # type: ignore[import-not-found]
    _template = template
    return template


@contextlib.contextmanager
def _quiet(log_path: Path | None = None) -> Iterator[None]:
    """File descriptors 1 and 2 to ``log_path`` (or /dev/null): the template renderer, make and
    the compiler print there, and so does acados' own loader."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    target = os.open(log_path or os.devnull, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.dup2(target, 1)
        os.dup2(target, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (target, *saved):
            os.close(fd)


def compile_acados_solver(
    model: VehicleModel, spec: ControllerSpec, dt: float, n_slots: int
) -> tuple[str, bool]:
    """Build (or find in the cache) the acados solver these settings use; its model name and
    whether it was built now. ``swarm compile`` calls it for a mission with ``solver: acados``."""
    problem = build_stage_problem(build_stage_functions(model, spec, dt), n_slots)
    _, built = generated_solver(acados_template(), problem, spec, dt)
    return solver_name(n_slots), built


def solver_name(n_slots: int) -> str:
    """The generated solver's model name (a C identifier), per number of CBF slots."""
    return f"auv_acados_s{n_slots}"


class AcadosRtiController(StepCounts):
    """``controller.solver: acados``: the stage-wise OCP by acados' SQP-RTI, step for step as
    ``RtiController`` takes it (same first iterate, shift, QP count, checks and fallback)."""

    def __init__(self, model: VehicleModel, spec: ControllerSpec, dt: float, n_slots: int) -> None:
        template = acados_template()
        self.spec = spec
        self.ocp = StageWiseOcp(model, spec, dt, n_slots)
        """The rti path's stage-wise OCP: its stage problem, layout and settings are the ones
        acados is given, its bookkeeping (rollout, shift, bounds) the one used here."""
        self.first_solve = ConvergedSolve(self.ocp)
        """The rti path's converged solve at t = 0: acados' first iterate."""
        self.layout = self.ocp.layout
        self.problem = problem = self.ocp.problem
        self.settings = self.ocp.settings
        self._solver, _ = generated_solver(template, problem, spec, dt)
        self._stage_lower, self._stage_upper = _finite(problem.lbc), _finite(problem.ubc)
        self._bounds_set: tuple[np.ndarray, np.ndarray] | None = None
        """The h bounds last given to acados, (lower, upper), shape (n_c,) each."""
        self._w: np.ndarray | None = None
        """The plan in the rti path's layout, shape (n_w,)."""
        self._last_parameters: OcpParameters | None = None
        StepCounts.__init__(self)
        self.first_solve_cached = False
        self.resets = 0
        """Steps whose QP failed from the shifted plan and was solved again from a rollout."""
        self.internal_solve_ms: list[float] = []
        """acados' own time (``time_tot``) of each step's QPs [ms], without the Python
        interface's ``set``/``get`` calls that the step time includes."""

    # ---- Algorithm 1 -------------------------------------------------------------------------
    def prepare(self, parameters: OcpParameters) -> None:
        """The rti path's converged solve from the vehicle at rest: acados' first iterate."""
        first = self.first_solve.solve(parameters, self.ocp.stage_parameters(parameters))
        self.first_solve_cached = first.cached
        self._w = first.w.copy()
        self._load_iterate(self._w, first.lam)

    def make_step(self, parameters: OcpParameters, initial: bool = False) -> ControlStep:
        """``sqp_iterations`` SQP-RTI iterations (``sqp_iterations_on_change`` where the problem
        changed under the plan), once more from a rollout where they fail; where that fails
        too, the step takes the shifted previous plan."""
        started = time.perf_counter()
        changed = self._pose(parameters)
        options = self.spec.solver_options
        n_qps = max(options.sqp_iterations, options.sqp_iterations_on_change if changed else 0)
        status, iterations, w, internal_ms = self._attempt(n_qps)
        if w is None:
            # As the rti path: once more from the plan's inputs rolled out from the measured
            # state, with zero multipliers, since the shifted plan would keep failing.
            self._w = self.ocp.fresh_iterate(parameters, self._w)
            self._load_iterate(self._w, None)
            self.resets += 1
            status, more_iterations, w, more_ms = self._attempt(n_qps)
            iterations, internal_ms = iterations + more_iterations, internal_ms + more_ms
        outcome = StepOutcome.FALLBACK if w is None else StepOutcome.SOLVED
        return self._record(started, parameters, w, outcome, status, iterations, internal_ms)

    def fallback_step(self, parameters: OcpParameters, outcome: StepOutcome) -> ControlStep:
        """The step without an iteration: the shifted previous plan, counted as a failure, with
        ``outcome`` (a fallback one, e.g. ``INJECTED_FAILURE``); acados is given the instance
        all the same and restarts from that plan."""
        outcome.require_fallback()
        started = time.perf_counter()
        self._pose(parameters)
        return self._record(started, parameters, None, outcome, "", 0, 0.0)

    def _pose(self, parameters: OcpParameters) -> bool:
        """Give acados the instance ``parameters`` (the converged solve first, with no plan yet);
        whether the problem changed under the plan since the last step."""
        if self._w is None:
            self.prepare(parameters)
        solver, n = self._solver, self.spec.horizon
        changed = problem_changed(self._last_parameters, parameters, self.spec.solver_options.target_jump_m)
        self._last_parameters = parameters
        q = self.ocp.stage_parameters(parameters)
        for k in range(n):
            solver.set(k, "p", np.concatenate([q[k], self.settings]))
        solver.set(n, "p", np.concatenate([q[-1], self.settings]))
        solver.set(0, "lbx", parameters.state)
        solver.set(0, "ubx", parameters.state)
        self._set_constraint_bounds(parameters)
        return changed

    def _record(
        self,
        started: float,
        parameters: OcpParameters,
        w: np.ndarray | None,
        outcome: StepOutcome,
        solver_status: str,
        iterations: int,
        internal_ms: float,
    ) -> ControlStep:
        """The step's record from the new plan ``w``, or (None) from the shifted previous plan
        (or its rollout), which acados restarts from; then both shifted to the next step."""
        self.count(outcome)  # a fallback outcome exactly when there is no new plan
        if w is None:
            w = self._w
            self._load_iterate(w, None)
        step = control_step(self.layout, w, parameters, outcome, solver_status, iterations)
        self._w = self.ocp.shift_stages(w, terminal_state=True)
        self._shift_solver(self._w)
        self.internal_solve_ms.append(internal_ms)
        return self.timed(step, started)

    def _attempt(self, n_qps: int) -> tuple[str, int, np.ndarray | None, float]:
        """``n_qps`` SQP-RTI iterations from acados' current iterate: status, QP iterations, the
        plan if every QP succeeded and it passes the rti path's checks (else None), and acados'
        own time [ms]."""
        layout, solver = self.layout, self._solver
        status, iterations, internal_ms = "no_iteration", 0, 0.0
        for _ in range(n_qps):
            code = solver.solve()
            internal_ms += float(np.sum(solver.get_stats("time_tot"))) * 1e3
            iterations += int(np.sum(solver.get_stats("qp_iter")))
            status = STATUS_NAMES.get(code, str(code))
            if code != 0:
                return status, iterations, None, internal_ms
        w = self._iterate()
        plausible = (
            np.isfinite(w).all()
            and plan_is_plausible(layout.states(w), self.spec)
            and usable_input(layout.inputs(w)[0], self.spec)
        )
        return status, iterations, (w if plausible else None), internal_ms

    # ---- iterates ----------------------------------------------------------------------------
    def _iterate(self) -> np.ndarray:
        """acados' current iterate in the rti path's layout [y_0, …, y_{N−1}, ξ_N]."""
        layout, solver = self.layout, self._solver
        w = np.empty(layout.n_w)
        stages = layout.stages(w)
        for k in range(layout.horizon):
            stages[k, :N_STATE] = solver.get(k, "x")
            stages[k, N_STATE:] = solver.get(k, "u")
        w[layout.terminal] = solver.get(layout.horizon, "x")
        return w

    def _load_iterate(self, w: np.ndarray, lam: np.ndarray | None) -> None:
        """Primal iterate ``w``; gap multipliers from ``lam`` (CasADi's rows, as ``RtiController``
        keeps them) or zero; the inequality multipliers zero."""
        layout, solver, n = self.layout, self._solver, self.layout.horizon
        stages = layout.stages(w)
        gaps = lam[layout.gap_rows].reshape(n, N_STATE) if lam is not None else np.zeros((n, N_STATE))
        for k in range(n):
            solver.set(k, "x", stages[k, :N_STATE])
            solver.set(k, "u", stages[k, N_STATE:])
            solver.set(k, "pi", gaps[k])
            solver.set(k, "lam", np.zeros_like(solver.get(k, "lam")))
        solver.set(n, "x", w[layout.terminal])
        solver.set(n, "lam", np.zeros_like(solver.get(n, "lam")))

    def _shift_solver(self, shifted: np.ndarray) -> None:
        """acados' iterate one stage on, as the rti path shifts its own: the primal one is the
        step's plan already shifted (``shifted``, [y_1, …, y_{N−1}, y_{N−1}] with the repeated
        stage from ξ_N); the multipliers are moved in place. Of the inequality multipliers the
        inputs' and the h rows' move; the state bounds' move where the stages have the same
        (stage 0 bounds all of ξ, at the measured state)."""
        layout, solver, n = self.layout, self._solver, self.layout.horizon
        stages = layout.stages(shifted)
        pis = [solver.get(k, "pi") for k in range(n)]
        lams = [solver.get(k, "lam") for k in range(n)]
        for k in range(n):
            later = min(k + 1, n - 1)
            solver.set(k, "x", stages[k, :N_STATE])
            solver.set(k, "u", stages[k, N_STATE:])
            solver.set(k, "pi", pis[later])
            lam = lams[later].copy() if k else self._moved_to_first_stage(lams[0], lams[later])
            solver.set(k, "lam", lam)
        solver.set(n, "x", shifted[layout.terminal])

    def _moved_to_first_stage(self, first: np.ndarray, later: np.ndarray) -> np.ndarray:
        """Stage 1's inequality multipliers in stage 0's layout [lbu lbx lh ubu ubx uh] (its
        box on ξ is all of ξ): inputs and h rows moved, ξ's box multipliers zero."""
        n_u, n_h = self.problem.dims.n_z, self.problem.dims.n_c
        n_x_first = (len(first) // 2) - n_u - n_h
        n_x_later = (len(later) // 2) - n_u - n_h
        out = np.zeros_like(first)
        for side in range(2):
            src, dst = side * (n_u + n_x_later + n_h), side * (n_u + n_x_first + n_h)
            out[dst : dst + n_u] = later[src : src + n_u]
            out[dst + n_u + n_x_first : dst + n_u + n_x_first + n_h] = later[
                src + n_u + n_x_later : src + n_u + n_x_later + n_h
            ]
        return out

    def _set_constraint_bounds(self, parameters: OcpParameters) -> None:
        """Each stage's h bounds, an empty CBF slot or an inactive range term left unbounded (as
        in the rti path); set only when they change."""
        lower, upper = self.ocp.constraint_bounds(parameters)
        lower, upper = _finite(lower), _finite(upper)
        if self._bounds_set is not None and all(
            np.array_equal(a, b) for a, b in zip(self._bounds_set, (lower, upper), strict=True)
        ):
            return
        for k in range(self.layout.horizon):
            self._solver.constraints_set(k, "lh", lower)
            self._solver.constraints_set(k, "uh", upper)
        self._bounds_set = (lower, upper)


def generated_solver(
    template: Any, problem: StageProblem, spec: ControllerSpec, dt: float
) -> tuple[Any, bool]:
    """acados' solver of the stage problem ``problem`` with ``spec``'s settings, built now or
    loaded from the solver cache, and whether it was built now."""
    n = spec.horizon
    options = spec.solver_options
    model = template.AcadosModel()
    model.name = solver_name(problem.dims.n_slots)
    model.x, model.u = problem.x, problem.z
    model.p = ca.vertcat(problem.q, problem.settings)
    model.disc_dyn_expr = problem.x_next
    model.cost_expr_ext_cost = problem.cost
    model.cost_expr_ext_cost_0 = problem.cost
    model.cost_expr_ext_cost_e = ca.SX(0)  # ξ_N has no cost of its own, as in the rti path
    model.con_h_expr = problem.constraints

    ocp = template.AcadosOcp()
    ocp.model = model
    ocp.dims.N = n
    ocp.cost.cost_type = ocp.cost.cost_type_0 = ocp.cost.cost_type_e = "EXTERNAL"
    ocp.constraints.lh, ocp.constraints.uh = _finite(problem.lbc), _finite(problem.ubc)
    bound = input_bound(spec)
    n_slack = problem.dims.n_z - N_INPUT
    ocp.constraints.idxbu = np.arange(problem.dims.n_z)
    ocp.constraints.lbu = np.concatenate([-bound, np.zeros(n_slack)])
    ocp.constraints.ubu = np.concatenate([bound, np.full(n_slack, INFINITY)])
    x_lb, x_ub = state_bounds(spec, attitude_and_rates=False)
    boxed = np.flatnonzero(np.isfinite(x_lb))
    ocp.constraints.idxbx = ocp.constraints.idxbx_e = boxed
    ocp.constraints.lbx = ocp.constraints.lbx_e = x_lb[boxed]
    ocp.constraints.ubx = ocp.constraints.ubx_e = x_ub[boxed]
    ocp.constraints.x0 = np.zeros(N_STATE)
    ocp.parameter_values = np.zeros(problem.q.numel() + N_SETTINGS)

    solver_options = ocp.solver_options
    solver_options.tf = n * dt
    solver_options.integrator_type = "DISCRETE"
    solver_options.nlp_solver_type = "SQP_RTI"
    solver_options.hessian_approx = "EXACT"
    solver_options.regularize_method = "PROJECT"
    solver_options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    solver_options.qp_solver_cond_N = n
    solver_options.hpipm_mode = options.qp_mode.upper()
    solver_options.qp_solver_iter_max = options.qp_max_iterations
    solver_options.print_level = 0

    compiled_in = {"N": n, "dt": dt, "mode": options.qp_mode, "iter": options.qp_max_iterations}
    key = _problem_key(problem, compiled_in)
    directory = cache_dir() / "acados" / f"{model.name}_{key}"
    directory.mkdir(parents=True, exist_ok=True)
    ocp.code_export_directory = str(directory / "code")
    json_file = str(directory / "ocp.json")
    library = directory / "code" / f"libacados_ocp_solver_{model.name}.so"
    build_log = directory / "build.log"
    with open(directory.parent / f".{directory.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # several processes may ask for it at once
        build = not library.exists()
        started = time.perf_counter()
        try:
            with _quiet(build_log):
                solver = template.AcadosOcpSolver(ocp, json_file=json_file, build=build, verbose=False)
        except Exception as error:  # the template raises bare Exceptions and OSErrors
            reason = f"acados solver not built or loaded ({error}); see {build_log}"
            raise AcadosUnavailable(reason) from error
        if build:
            log.info("built the acados solver in %.1f s → %s", time.perf_counter() - started, library)
    tolerance = (
        ("qp_tol_stat", options.qp_stationarity_tolerance),
        ("qp_tol_eq", options.qp_feasibility_tolerance),
        ("qp_tol_ineq", options.qp_feasibility_tolerance),
        ("qp_tol_comp", options.qp_feasibility_tolerance),
    )
    for name, value in tolerance:
        solver.options_set(name, float(value))
    return solver, build


def _finite(bounds: np.ndarray) -> np.ndarray:
    """``bounds`` with ±inf (and beyond) clipped to acados' ±``INFINITY``."""
    return np.clip(np.asarray(bounds, dtype=float), -INFINITY, INFINITY)


def _problem_key(problem: StageProblem, options: dict[str, Any]) -> str:
    """A hash of the stage problem's expressions and of the options compiled into its solver."""
    function = ca.Function(
        "acados_stage",
        [problem.x, problem.z, problem.q, problem.settings],
        [problem.cost, problem.x_next, problem.constraints],
    )
    digest = hashlib.sha256()
    digest.update(ca.__version__.encode())
    digest.update(blasfeo.WHEEL.encode())
    digest.update(json.dumps(options, sort_keys=True).encode())
    digest.update(function.serialize().encode())
    return digest.hexdigest()[:20]
