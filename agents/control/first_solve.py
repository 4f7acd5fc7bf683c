"""The converged first solve of the stage-wise OCP: IPOPT to convergence at t = 0, before the
mission clock starts, from the vehicle at rest at its measured state. Its primal and dual
solution is the first iterate of the real-time iterations (``rti`` and ``acados_rti``).

IPOPT works on the stage-wise NLP itself (``agents.control.stage``, laid out as
``agents.control.stage_layout``), with the gradient, constraint Jacobian and Hessian of the
Lagrangian taken from the same compiled stage derivatives as the iterations' QP. The result is
kept in the solver cache (``agents.control.solution_cache``) under a key of everything it is
computed from, and taken from there when a run asks for the very same solve again.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from agents.control import stage_layout
from agents.control.controller import SUCCESS_STATUSES, usable_input
from agents.control.ocp import OcpParameters
from agents.control.solution_cache import StoredSolution, load_solution, solution_key, store_solution
from agents.control.stage import N_SETTINGS, stage_hessian
from agents.control.stage_ocp import StageWiseOcp
from agents.vehicle.model import N_STATE

FIRST_SOLVE = "rti_first_solve"
"""The name the converged first solves go under in the solver cache (``agents.control.solution_cache``)."""


@functools.cache
def _nlp_digest() -> str:
    """A hash of the source that assembles the NLP around the stage derivatives (this module
    and the layout's row and column order): any change to it gives the stored first solves new
    keys."""
    digest = hashlib.sha256()
    for path in (Path(__file__), Path(stage_layout.__file__)):
        digest.update(path.read_bytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class FirstIterate:
    """The converged solve's outcome: the first iterate of the real-time iterations."""

    w: np.ndarray
    """Primal iterate, shape (n_w,) (``StageWiseLayout``); the vehicle at rest where ``ok`` is
    False, since with no previous plan there is nothing better to hold."""
    lam: np.ndarray
    """Multipliers of the constraint rows, shape (n_rows,) (CasADi's sign convention); zero
    where ``ok`` is False."""
    status: str
    """``initial:<IPOPT's return status>``."""
    iterations: int
    ok: bool
    """IPOPT converged and the plan's first input may be applied."""
    cached: bool
    """Taken from the solver cache rather than solved."""


class ConvergedSolve:
    """IPOPT on the stage-wise NLP of ``ocp``, built on first use."""

    def __init__(self, ocp: StageWiseOcp) -> None:
        self.ocp = ocp
        self.spec = ocp.spec
        self._solver: ca.Function | None = None

    def solve(self, parameters: OcpParameters, q: np.ndarray) -> FirstIterate:
        """The converged solve of the instance ``parameters`` (stage parameters ``q``, shape
        (N, n_q)), from the vehicle at rest at its measured state."""
        ocp = self.ocp
        layout = ocp.layout
        w0 = ocp.rest_iterate(parameters)
        lbw, ubw = ocp.lbw.copy(), ocp.ubw.copy()
        lbw[:N_STATE] = ubw[:N_STATE] = parameters.state
        lbg = np.zeros(layout.n_rows)
        ubg = np.zeros(layout.n_rows)
        lbc, ubc = ocp.constraint_bounds(parameters)
        lbg[layout.constraint_rows] = np.tile(lbc, layout.horizon)
        ubg[layout.constraint_rows] = np.tile(ubc, layout.horizon)
        p = np.concatenate([q.ravel(), ocp.settings])
        inputs = {"x0": w0, "p": p, "lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg}
        reuse = self.spec.solver_options.reuse_first_solve
        key = self.key(inputs) if reuse else ""
        stored = load_solution(FIRST_SOLVE, key, layout.n_w, layout.n_rows) if reuse else None
        if stored is not None:
            w, lam, status, iterations = stored.w, stored.lam_g, stored.status, stored.iterations
        else:
            if self._solver is None:
                self._solver = self.build_solver()
            result = self._solver(**inputs)
            stats = self._solver.stats()
            status = str(stats.get("return_status", "unknown"))
            iterations = int(stats.get("iter_count", -1))
            w = np.asarray(result["x"]).ravel()
            lam = np.asarray(result["lam_g"]).ravel()
            if reuse and status in SUCCESS_STATUSES:
                store_solution(FIRST_SOLVE, key, StoredSolution(w, lam, status, iterations))
        ok = bool(
            status in SUCCESS_STATUSES
            and np.all(np.isfinite(w))
            and usable_input(layout.inputs(w)[0], self.spec)
        )
        if not ok:
            # With no previous plan there is nothing better to hold than rest at the measured state.
            w, lam = w0, np.zeros(layout.n_rows)
        return FirstIterate(w, lam, f"initial:{status}", iterations, ok, cached=stored is not None)

    def key(self, inputs: dict[str, np.ndarray]) -> str:
        """What the converged solve is a function of: the stage derivatives (their library key)
        and whether they run compiled, the code that assembles the NLP around them, IPOPT's
        options, the horizon and slots, the first iterate, the bounds and the parameters."""
        ocp = self.ocp
        return solution_key(
            [
                ocp.derivatives_key,
                "compiled" if ocp.compiled else "casadi",
                _nlp_digest(),
                repr(sorted(self.solver_options().items())),
                f"{ocp.layout.horizon} {ocp.layout.dims.n_slots}",
                *(inputs[name] for name in sorted(inputs)),
            ]
        )

    def build_solver(self, own_derivatives: bool = True) -> ca.Function:
        """IPOPT on the stage-wise NLP: its objective and constraints one mapped stage function
        of MX symbols (quicker to build than the horizon expanded in SX), its derivatives the
        compiled stage derivatives of the iterations' QP (``derivatives``).
        ``own_derivatives=False``: the derivatives CasADi takes of that NLP itself (for reference)."""
        layout, problem = self.ocp.layout, self.ocp.problem
        n, dims = layout.horizon, layout.dims
        stage = ca.Function(
            "stage_terms",
            [problem.x, problem.z, problem.q, problem.settings],
            [problem.cost, problem.x_next, problem.constraints],
        )
        w = ca.MX.sym("w", layout.n_w)
        q = ca.MX.sym("q", dims.n_q, n)
        settings = ca.MX.sym("settings", N_SETTINGS)
        stages, following = layout.stage_columns(w)
        cost, x_next, constraints = stage.map(n)(
            stages[:N_STATE, :], stages[N_STATE:, :], q, ca.repmat(settings, 1, n)
        )
        rows = ca.vec(ca.vertcat(x_next - following, constraints))  # per stage: gap, then the rest
        nlp = {"x": w, "p": ca.vertcat(ca.vec(q), settings), "f": ca.sum2(cost), "g": rows}
        derivatives = self.derivatives() if own_derivatives else {}
        options = {**derivatives, **self.solver_options()}
        return ca.nlpsol("rti_initial", "ipopt", nlp, options)

    def solver_options(self) -> dict[str, object]:
        """IPOPT's options of the converged solve (capped at ``initial_solve_time_s`` of wall time)."""
        return {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 500,
            "ipopt.max_wall_time": float(self.spec.solver_options.initial_solve_time_s),
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5,
        }

    def derivatives(self) -> dict[str, ca.Function]:
        """IPOPT's gradient, constraint Jacobian and Hessian of the Lagrangian, from the same
        (compiled) stage derivatives as the iterations' QP: one call of the mapped stage function
        each, instead of CasADi's derivatives of the mapped graph, whose Hessian is far slower
        to evaluate.

        With y_k's blocks taken from the stage function, the NLP's derivatives are block
        diagonal, plus the constant −I of each gap row in ξ_{k+1}. The stage Hessian is that of
        ℓ + λᵀF + μᵀc; IPOPT's is that of σℓ + λᵀF + μᵀc, so the cost's own Hessian (the stage
        Hessian at zero multipliers) is added (σ − 1) times."""
        layout, dims = self.ocp.layout, self.ocp.layout.dims
        n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
        sl = layout.out
        mapped = self.ocp.derivatives.map(n)
        w = ca.MX.sym("x", layout.n_w)
        p = ca.MX.sym("p", n * dims.n_q + N_SETTINGS)
        sigma = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", layout.n_rows)
        stages, following = layout.stage_columns(w)
        q = ca.reshape(p[: n * dims.n_q], dims.n_q, n)
        settings = ca.repmat(p[n * dims.n_q :], 1, n)

        def stage_out(multipliers: ca.MX) -> ca.MX:
            return mapped(ca.vertcat(stages, multipliers, q, settings))

        at_rest = stage_out(ca.MX.zeros(N_STATE + n_c, n))
        # The stage function's blocks are dense; IPOPT gets them on their structural nonzeros
        # (fewer for its linear solver).
        problem = self.ocp.problem
        y = ca.vertcat(problem.x, problem.z)
        jacobian_pattern = ca.jacobian(ca.vertcat(problem.x_next, problem.constraints), y).sparsity()
        hessian_pattern = ca.triu(stage_hessian(problem)[3]).sparsity()
        # ∂(gap_k, c_k)/∂w: the stage blocks, then the −I of ξ_{k+1} in the gap rows.
        blocks = [
            ca.project(
                ca.vertcat(
                    ca.reshape(at_rest[sl[1], k], N_STATE, n_y), ca.reshape(at_rest[sl[5], k], n_c, n_y)
                ),
                jacobian_pattern,
            )
            for k in range(n)
        ]
        stage, entry = np.divmod(np.arange(n * N_STATE), N_STATE)
        following_cols = (stage + 1) * n_y + entry  # ξ_{k+1}; the last one is ξ_N, at n·n_y
        minus_identity = ca.DM(
            ca.Sparsity.triplet(layout.n_rows, layout.n_w, layout.gap_rows.tolist(), following_cols.tolist()),
            -1.0,
        )
        jac_g = ca.horzcat(ca.diagcat(*blocks), ca.MX(layout.n_rows, N_STATE)) + minus_identity
        g = ca.vec(ca.vertcat(at_rest[sl[0], :] - following, at_rest[sl[4], :]))
        grad_f = ca.vertcat(ca.vec(at_rest[sl[3], :]), ca.MX.zeros(N_STATE, 1))  # dense: IPOPT's
        f = ca.sum2(at_rest[sl[2], :])
        multiplied = stage_out(ca.reshape(lam_g, N_STATE + n_c, n))
        hessian_blocks = [
            ca.project(
                ca.reshape(multiplied[sl[6], k] + (sigma - 1) * at_rest[sl[6], k], n_y, n_y), hessian_pattern
            )
            for k in range(n)
        ]
        hessian = ca.diagcat(*hessian_blocks, ca.MX(N_STATE, N_STATE))
        return {
            "grad_f": ca.Function("rti_grad_f", [w, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("rti_jac_g", [w, p], [g, jac_g], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function(
                "rti_hess_lag",
                [w, p, sigma, lam_g],
                [hessian],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            ),
        }
