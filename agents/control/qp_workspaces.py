"""The HPIPM workspaces of the direct QP back end (``agents.control.qp_hpipm``), one per set of
CBF slots and range row in use.

An empty CBF slot's row and an unused range row are zero and unbounded
(``StageWiseOcp.constraint_bounds``), and an empty slot's s_h then enters nothing but its own
cost W2·(s_h − 1)²: decoupled from the rest, its step is its own minimizer. HPIPM's work grows
with the cube of a stage's width, so with ``solver_options.qp_drop_empty_slots`` it is given
only the columns and rows that remain: a QP of its own dimensions, so a workspace of its own
(``ReducedQp``), kept for the next step with the same slots in use (``QpWorkspaces``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.control.hpipm import OcpQpDimensions, OcpQpSolver
from agents.control.numerics import BlockConvexifier
from agents.control.stage_ocp import StageWiseOcp
from agents.vehicle.model import N_STATE

QP_WORKSPACES = 16
"""HPIPM workspaces a controller keeps, one per set of CBF slots in use that it meets (each some
megabytes, and milliseconds to set up): a vehicle of the paper mission meets a handful, a large
team with many vehicle slots could meet hundreds."""


def hpipm_solver(ocp: StageWiseOcp, nu: int | None = None, ng: int | None = None) -> OcpQpSolver:
    """An HPIPM workspace for the stage-wise QP of ``ocp`` (x_k = Δξ_k, u_k = Δz_k), or for one
    with ``nu`` of its z columns and ``ng`` of its rows, with the mission's HPIPM options."""
    spec, dims = ocp.spec, ocp.layout.dims
    options = spec.solver_options
    nu = dims.n_z if nu is None else nu
    solver = OcpQpSolver(
        OcpQpDimensions(
            horizon=spec.horizon,
            nx=N_STATE,
            nu=nu,
            ng=dims.n_c if ng is None else ng,
            idxbx=(tuple(range(N_STATE)),) + (tuple(ocp.speed_box.tolist()),) * spec.horizon,
            idxbu=tuple(range(nu)),
        ),
        mode=options.qp_mode,
        iter_max=options.qp_max_iterations,
        tol_stat=options.qp_stationarity_tolerance,
        tol_eq=options.qp_feasibility_tolerance,
        tol_ineq=options.qp_feasibility_tolerance,
        tol_comp=options.qp_feasibility_tolerance,
        refinement_steps=options.qp_refinement_steps,
        initial_barrier=options.qp_initial_barrier,
    )
    solver.data["Q"][spec.horizon] = options.hessian_floor * np.eye(N_STATE)  # ξ_N: no cost of its own
    return solver


@dataclass
class ReducedQp:
    """An HPIPM workspace for the stage-wise QP with some of its columns and rows left out."""

    solver: OcpQpSolver
    columns: np.ndarray
    """The z columns it keeps, as indices into a stage's y."""
    rows: np.ndarray
    """The constraint rows it keeps, as indices into a stage's c."""
    dropped: np.ndarray
    """The z columns left out, as indices into y."""
    convexify: BlockConvexifier
    """The stage Hessians' convexification with the dropped columns taken as decoupled."""
    dropped_step: np.ndarray = field(init=False)
    """Their step, shape (N, len(dropped)), written by ``HpipmQp.fill``."""
    assembly: object | None = None
    """``HpipmQp.fill``'s compiled assembly for this workspace
    (``agents.control.qp_assembly.CompiledAssembly``), once built."""
    compiled_convexify: Any = None
    """``convexify`` in compiled C (``agents.control.qp_assembly.CompiledConvexifier``), once
    built."""
    compiled_step: Any = None
    """Its view for the two-call iteration (``agents.control.rti_compiled``), once bound."""

    def __post_init__(self) -> None:
        self.dropped_step = np.zeros((self.solver.dims.horizon, len(self.dropped)))


class QpWorkspaces:
    """``ReducedQp`` by the constraint rows they keep, the most recently used last, at most
    ``QP_WORKSPACES``; ``full`` (the whole QP's workspace) serves where nothing is left out."""

    def __init__(self, ocp: StageWiseOcp, full: OcpQpSolver) -> None:
        self.ocp = ocp
        self.full = full
        self._kept: OrderedDict[bytes, ReducedQp] = OrderedDict()
        self._last: tuple[np.ndarray, np.ndarray, ReducedQp] | None = None

    def __len__(self) -> int:
        return len(self._kept)

    def get(self, lbc: np.ndarray, ubc: np.ndarray) -> ReducedQp:
        """The workspace of the QP whose stage constraints have the bounds ``lbc``, ``ubc``
        (n_c,): without the unbounded rows and the empty slots' s_h where
        ``qp_drop_empty_slots``, else the whole QP."""
        if self._last is not None and lbc is self._last[0] and ubc is self._last[1]:
            return self._last[2]  # the same (read-only, shared) bounds as the last step's
        ocp = self.ocp
        layout = ocp.layout
        dims = layout.dims
        options = ocp.spec.solver_options
        drop = options.qp_drop_empty_slots
        bounded = np.isfinite(lbc) | np.isfinite(ubc)
        key = bounded.tobytes() if drop else b""  # the rows kept decide the columns kept
        reduced = self._kept.get(key)
        if reduced is not None:
            self._kept.move_to_end(key)
        else:
            columns, rows = np.arange(dims.n_z), np.arange(dims.n_c)
            if drop:
                rows = np.flatnonzero(bounded)
                slots = np.arange(dims.n_slots)
                empty = slots[~np.isin(1 + slots, rows)]  # slot j's CBF is row 1 + j
                columns = np.setdiff1d(columns, layout.cbf_slack_columns.start - N_STATE + empty)
            if len(columns) == dims.n_z and len(rows) == dims.n_c:
                solver = self.full
            else:
                solver = hpipm_solver(ocp, len(columns), len(rows))
            dropped = N_STATE + np.setdiff1d(np.arange(dims.n_z), columns)
            # The dropped columns are decoupled at this instance: only the rest is decomposed.
            pattern = ocp.hessian_pattern.copy()
            pattern[dropped], pattern[:, dropped] = False, False
            pattern[dropped, dropped] = True
            convexifier = BlockConvexifier(pattern, options.hessian_floor)
            reduced = ReducedQp(solver, N_STATE + columns, rows, dropped, convexifier)
            self._kept[key] = reduced
            if len(self._kept) > QP_WORKSPACES:
                self._kept.popitem(last=False)
        if not lbc.flags.writeable and not ubc.flags.writeable:
            self._last = (lbc, ubc, reduced)
        return reduced
