"""The real-time iteration's QP solved by HPIPM through its own OCP QP interface
(``agents.control.hpipm``, ``qp_interface: direct``), the other back end being CasADi's
``conic`` (``agents.control.qp_conic``).

In HPIPM's form x_k = Δξ_k and u_k = Δz_k; the QP has only the boxes it really has (the
measured state at stage 0, the linear speeds, the inputs and the slacks' lower bounds), the
rows without a bound are masked out, and an empty CBF slot's row and slack are left out
altogether (``agents.control.qp_workspaces``).
"""

from __future__ import annotations

import numpy as np

from agents.control.hpipm import OcpQpSolver
from agents.control.qp import QpResult, StageQp
from agents.control.qp_assembly import CompiledAssembly, CompiledConvexifier, assembly_library
from agents.control.qp_workspaces import QpWorkspaces, ReducedQp, hpipm_solver
from agents.control.stage_ocp import StageWiseOcp
from agents.vehicle.model import N_STATE


class HpipmQp:
    """``QpBackend`` through HPIPM's own interface, for ``ocp``. Raises ``HpipmUnavailable``
    where libhpipm cannot be loaded."""

    def __init__(self, ocp: StageWiseOcp, compiled_assembly: bool = True) -> None:
        """``compiled_assembly``: fill the QP through the compiled helper
        (``agents.control.qp_assembly``) where it builds, else in numpy (the same QP)."""
        self.layout = ocp.layout
        self._library = assembly_library() if compiled_assembly else None
        self._lbw, self._ubw, self._speed_box = ocp.lbw, ocp.ubw, ocp.speed_box
        self.solver: OcpQpSolver = hpipm_solver(ocp)
        """The workspace of the whole QP, nothing left out."""
        self.workspaces = QpWorkspaces(ocp, self.solver)
        self.current: ReducedQp | None = None
        """The workspace of the QP last filled."""
        self.filled_here = False
        """The QP last filled was filled by ``fill`` (not by ``agents.control.rti_compiled``,
        whose solve assembles it): ``solve`` may solve it."""

    def fill(self, qp: StageQp) -> None:
        """The QP in HPIPM's own form, with the columns and rows of its workspace."""
        layout = self.layout
        n, n_y, n_c = layout.horizon, layout.dims.n_y, layout.dims.n_c
        w, grad, c, lbc, ubc = qp.w, qp.grad, qp.c, qp.lbc, qp.ubc
        self.current = reduced = self.workspaces.get(lbc, ubc)
        self.filled_here = True
        if self._library is not None:
            hessians = self._convexifier(reduced)(qp.hessians)
            self._assembly(reduced)(
                {
                    "jac_next": qp.jac_next,
                    "grad": grad,
                    "c": c,
                    "jac_c": qp.jac_c,
                    "hessians": hessians,
                    "gap": qp.gap,
                    "w": w,
                    "state": qp.state,
                    "lbc": lbc,
                    "ubc": ubc,
                    "lbw": self._lbw,
                    "ubw": self._ubw,
                }
            )
            return
        hessians = reduced.convexify(qp.hessians)
        solver, columns, rows = reduced.solver, reduced.columns, reduced.rows
        data = solver.data
        jac_next = qp.jac_next.reshape(n, n_y, N_STATE)  # column-major ∂F/∂y: [k, column, row]
        data["A"][:] = jac_next[:, :N_STATE]
        data["B"][:] = jac_next[:, columns]
        data["b"][:] = qp.gap
        data["Q"][:n] = hessians[:, :N_STATE, :N_STATE]
        data["S"][:] = hessians[:, :N_STATE, columns]
        data["R"][:] = hessians[:, columns[:, None], columns]
        data["q"][:n] = grad[:, :N_STATE]
        data["r"][:] = grad[:, columns]
        jac_c = qp.jac_c.reshape(n, n_y, n_c)
        data["C"][:] = jac_c[:, :N_STATE, rows]
        data["D"][:] = jac_c[:, columns[:, None], rows]
        lower, upper = (lbc - c)[:, rows], (ubc - c)[:, rows]
        finite_lower, finite_upper = np.isfinite(lower), np.isfinite(upper)
        data["lg"][:] = np.where(finite_lower, lower, 0.0)
        data["ug"][:] = np.where(finite_upper, upper, 0.0)
        data["lg_mask"][:] = finite_lower
        data["ug_mask"][:] = finite_upper
        stages = layout.stages(w)
        lower_y, upper_y = self._lbw[:n_y] - stages, self._ubw[:n_y] - stages
        upper_z = upper_y[:, columns]
        finite_upper_z = np.isfinite(upper_z)
        data["lbu"][:] = lower_y[:, columns]
        data["ubu"][:] = np.where(finite_upper_z, upper_z, 0.0)
        data["ubu_mask"][:] = finite_upper_z
        solver.lbx[0][:] = solver.ubx[0][:] = qp.state - w[:N_STATE]
        states = layout.states(w)
        boxed = self._speed_box
        for k in range(1, n + 1):
            solver.lbx[k][:] = self._lbw[boxed] - states[k, boxed]
            solver.ubx[k][:] = self._ubw[boxed] - states[k, boxed]
        dropped = reduced.dropped
        if len(dropped):
            # A dropped column's Hessian row is its diagonal alone: a one-variable quadratic.
            curvature = hessians[:, dropped, dropped]
            minimizer = -grad[:, dropped] / curvature
            reduced.dropped_step[:] = np.clip(minimizer, lower_y[:, dropped], upper_y[:, dropped])

    def _convexifier(self, reduced: ReducedQp) -> CompiledConvexifier:
        """The compiled convexification of ``reduced``'s workspace, built on its first use."""
        if reduced.compiled_convexify is None:
            layout = self.layout
            reduced.compiled_convexify = CompiledConvexifier(
                self._library, reduced.convexify, layout.horizon, layout.dims.n_y
            )
        return reduced.compiled_convexify

    def _assembly(self, reduced: ReducedQp) -> CompiledAssembly:
        """The compiled assembly of ``reduced``'s workspace, built on its first use."""
        if reduced.assembly is None:
            layout, solver = self.layout, reduced.solver
            dims = {
                "n": layout.horizon,
                "n_y": layout.dims.n_y,
                "nx": N_STATE,
                "n_c": layout.dims.n_c,
                "n_cols": len(reduced.columns),
                "n_rows": len(reduced.rows),
                "n_dropped": len(reduced.dropped),
                "n_box": len(self._speed_box),
            }
            index = {
                "columns": reduced.columns,
                "rows": reduced.rows,
                "dropped": reduced.dropped,
                "box": self._speed_box,
            }
            reduced.assembly = CompiledAssembly(
                self._library, dims, index, solver.data, solver.lbx, solver.ubx, reduced.dropped_step,
                solver.solution,
            )  # fmt: skip
        return reduced.assembly  # type: ignore[return-value]

    def warm_start(self, lam: np.ndarray, lam_x: np.ndarray) -> None:
        """Not offered: HPIPM's own interface starts cold (the mission schema allows
        ``qp_warm_start`` with ``qp_interface: casadi`` only)."""
        raise NotImplementedError("qp_warm_start needs qp_interface: casadi")

    def solve(self) -> QpResult:
        layout, reduced = self.layout, self.current
        if reduced is None or not self.filled_here:
            raise RuntimeError("HpipmQp.solve of a QP its fill did not fill")
        solver = reduced.solver
        ok = solver.solve()
        if self._library is not None and reduced.assembly is not None:
            step, lam = reduced.assembly.extract(layout.n_w, layout.n_rows)  # type: ignore[attr-defined]
            result = {"x": step, "lam_a": lam, "lam_x": np.zeros(layout.n_w)}
            return QpResult(result, ok, solver.status_name, solver.iterations)
        sol = solver.solution
        n = layout.horizon
        step = np.empty(layout.n_w)
        stages = layout.stages(step)
        stages[:, :N_STATE] = sol["x"][:n]
        stages[:, reduced.columns] = sol["u"]
        stages[:, reduced.dropped] = reduced.dropped_step
        step[layout.terminal] = sol["x"][n]
        lam = np.empty(layout.n_rows)
        # HPIPM's π_k is CasADi's multiplier of the gap row F(ξ_k, τ_k) − ξ_{k+1}, sign included
        # (tests/test_rti.py checks both conventions against each other).
        lam[layout.gap_rows] = sol["pi"].ravel()
        row_multipliers = np.zeros((n, layout.dims.n_c))  # a dropped row is unbounded: none
        row_multipliers[:, reduced.rows] = sol["lam_ug"] - sol["lam_lg"]
        lam[layout.constraint_rows] = row_multipliers.ravel()
        result = {"x": step, "lam_a": lam, "lam_x": np.zeros(layout.n_w)}
        return QpResult(result, ok, solver.status_name, solver.iterations)
