"""The real-time iteration's QP solved by HPIPM through CasADi's ``conic`` (``qp_interface:
casadi``), the other back end being HPIPM's own interface (``agents.control.qp_hpipm``).

CasADi takes the QP as sparse H and A in the stage-wise layout's order (``StageWiseLayout``'s
``h_sparsity``, ``a_sparsity``), every variable box-bounded (``QP_INFINITY`` where it is free),
every stage as wide as the whole one.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from agents.compiled import blasfeo
from agents.compiled.inplace import InPlaceCall
from agents.control.numerics import BlockConvexifier
from agents.control.qp import QpResult, StageQp
from agents.control.stage_ocp import StageWiseOcp
from agents.vehicle.model import N_STATE

QP_INFINITY = 1.0e4
"""HPIPM's stand-in for an absent bound (CasADi's default 1e8 runs HPIPM into its iteration
limit)."""


class ConicQp:
    """``QpBackend`` through CasADi's ``conic`` with the HPIPM plugin, for ``ocp``."""

    def __init__(self, ocp: StageWiseOcp) -> None:
        blasfeo.load()  # before the plugin loads HPIPM: the same BLASFEO as the direct interface
        spec, layout = ocp.spec, ocp.layout
        dims, options = layout.dims, spec.solver_options
        floor = options.hessian_floor
        self.layout = layout
        self._lbw, self._ubw = ocp.lbw, ocp.ubw
        self._convexify = BlockConvexifier(ocp.hessian_pattern, floor)
        conic = ca.conic(
            "rti_qp",
            "hpipm",
            {"h": layout.h_sparsity, "a": layout.a_sparsity},
            {
                "N": spec.horizon,
                "nx": [N_STATE] * (spec.horizon + 1),
                "nu": [dims.n_z] * spec.horizon + [0],
                "ng": [dims.n_c] * spec.horizon + [0],
                "inf": QP_INFINITY,
                "error_on_fail": False,
                "print_problem": False,
                "hpipm": {
                    "iter_max": options.qp_max_iterations,
                    "mode": options.qp_mode,
                    "warm_start": 2 if options.qp_warm_start else 0,
                    "res_g_max": options.qp_stationarity_tolerance,
                    "res_b_max": options.qp_feasibility_tolerance,
                    "res_d_max": options.qp_feasibility_tolerance,
                    "res_m_max": options.qp_feasibility_tolerance,
                    **(
                        {}
                        if options.qp_refinement_steps is None
                        else {"itref_corr_max": options.qp_refinement_steps}
                    ),
                    **({} if options.qp_initial_barrier is None else {"mu0": options.qp_initial_barrier}),
                },
            },
        )
        # Through an MX function of the QP's nonzeros: a buffered call of the conic itself would
        # reuse the H, g and A of its first call (CasADi 3.8.2).
        self._qp_call = InPlaceCall(nonzero_function(conic, ("x", "lam_a", "lam_x")))
        self._qp_io = self._qp_call.io
        self._h_values = np.concatenate(
            [np.zeros(spec.horizon * dims.n_y**2), (floor * np.eye(N_STATE)).ravel()]
        )
        self._minus_identity = np.full((spec.horizon, N_STATE), -1.0)

    def fill(self, qp: StageQp) -> None:
        layout = self.layout
        n, n_y = layout.horizon, layout.dims.n_y
        w, c = qp.w, qp.c
        hessians = self._convexify(qp.hessians)
        io = self._qp_io
        self._h_values[: hessians.size] = hessians.ravel()
        io["h"][:] = self._h_values[layout.h_order]
        a_values = np.hstack([qp.jac_next, self._minus_identity, qp.jac_c]).ravel()
        io["a"][:] = a_values[layout.a_order]
        io["g"][: n * n_y] = qp.grad.ravel()
        io["lba"][layout.gap_rows] = -qp.gap.ravel()
        io["uba"][layout.gap_rows] = -qp.gap.ravel()
        io["lba"][layout.constraint_rows] = (qp.lbc - c).ravel()
        io["uba"][layout.constraint_rows] = (qp.ubc - c).ravel()
        np.subtract(self._lbw, w, out=io["lbx"])
        np.subtract(self._ubw, w, out=io["ubx"])
        io["lbx"][:N_STATE] = io["ubx"][:N_STATE] = qp.state - w[:N_STATE]

    def warm_start(self, lam: np.ndarray, lam_x: np.ndarray) -> None:
        self._qp_io["lam_a0"][:] = lam
        self._qp_io["lam_x0"][:] = lam_x

    def solve(self) -> QpResult:
        self._qp_call()
        stats = self._qp_call.stats()
        result = {name: self._qp_io[name].copy() for name in ("x", "lam_a", "lam_x")}
        status = str(stats.get("return_status", "unknown"))
        return QpResult(result, bool(stats.get("success", False)), status, int(stats.get("iter_count", 0)))


def nonzero_function(function: ca.Function, outputs: Sequence[str]) -> ca.Function:
    """``function`` as an MX function of its inputs' nonzeros (inputs with none left out)."""
    symbols, arguments = [], {}
    for i, name in enumerate(function.name_in()):
        sparsity = function.sparsity_in(i)
        if sparsity.nnz() == 0:
            arguments[name] = ca.MX(sparsity)
            continue
        symbol = ca.MX.sym(name, sparsity.nnz())
        symbols.append((name, symbol))
        arguments[name] = ca.MX(sparsity, symbol)
    result = function.call(arguments)
    return ca.Function(
        f"{function.name()}_nz",
        [symbol for _, symbol in symbols],
        [result[name] for name in outputs],
        [name for name, _ in symbols],
        list(outputs),
    )
