"""The decision-variable layout of the stage-wise OCP (``agents.control.stage``).

The decision vector is w = [y_0, …, y_{N−1}, ξ_N] (y_k = [ξ_k, z_k], ``StageDimensions.n_y``
entries each, then the 12 of ξ_N); the constraint rows are [gap_0, c_0, gap_1, c_1, …], per
stage the 12 gap rows F(ξ_k, τ_k) − ξ_{k+1} and then the ``n_c`` rows of c_k (HPIPM's order).
``StageWiseLayout`` maps both, and gives the sparsity of the QP's Hessian and constraint matrix
in that order (CasADi's ``conic`` takes them so).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from agents.control.stage import StageDimensions
from agents.vehicle.model import N_INPUT, N_STATE


class StageWiseLayout:
    """Index maps of the stage-wise decision vector [y_0, …, y_{N−1}, ξ_N] and of the QP rows
    [gap_0, c_0, gap_1, c_1, …] (HPIPM's order), and the sparsity of the QP's matrices."""

    def __init__(self, horizon: int, n_slots: int) -> None:
        """``horizon``: N; ``n_slots``: the CBF slots of each stage."""
        self.horizon = n = horizon
        self.dims = dims = StageDimensions(n_slots)
        n_y, n_c = dims.n_y, dims.n_c
        self.n_w = n * n_y + N_STATE
        self.n_rows = n * (N_STATE + n_c)
        self.terminal = slice(n * n_y, self.n_w)

        # Hessian: dense blocks on the diagonal (stage blocks, then ξ_N's).
        rows, cols = [], []
        for k in range(n):
            idx = k * n_y + np.arange(n_y)
            r, c = np.meshgrid(idx, idx, indexing="ij")
            rows.append(r.ravel()), cols.append(c.ravel())
        idx = n * n_y + np.arange(N_STATE)
        r, c = np.meshgrid(idx, idx, indexing="ij")
        rows.append(r.ravel()), cols.append(c.ravel())
        self.h_sparsity, self.h_order = _sparsity(
            self.n_w, self.n_w, np.concatenate(rows), np.concatenate(cols)
        )

        # Constraint matrix, per stage: ∂F/∂y (column-major, as the stage function gives it),
        # −I on ξ_{k+1}, then ∂c/∂y (column-major).
        rows, cols = [], []
        for k in range(n):
            row0, col0 = k * (N_STATE + n_c), k * n_y
            r, c = np.meshgrid(np.arange(N_STATE), np.arange(n_y), indexing="ij")
            rows.append(row0 + r.T.ravel()), cols.append(col0 + c.T.ravel())
            rows.append(row0 + np.arange(N_STATE)), cols.append((k + 1) * n_y + np.arange(N_STATE))
            r, c = np.meshgrid(np.arange(n_c), np.arange(n_y), indexing="ij")
            rows.append(row0 + N_STATE + r.T.ravel()), cols.append(col0 + c.T.ravel())
        self.a_sparsity, self.a_order = _sparsity(
            self.n_rows, self.n_w, np.concatenate(rows), np.concatenate(cols)
        )
        self.gap_rows = np.concatenate([k * (N_STATE + n_c) + np.arange(N_STATE) for k in range(n)])
        self.constraint_rows = np.concatenate(
            [k * (N_STATE + n_c) + N_STATE + np.arange(n_c) for k in range(n)]
        )

        # Gathers (one indexing call each, a copy): the planned states, and the shifts.
        index = np.arange(self.n_w)
        self._state_index = np.vstack(
            (index[: n * n_y].reshape(n, n_y)[:, :N_STATE], index[self.terminal][None])
        )
        self._shift_index = {}
        for terminal_state in (False, True):
            stages = index[: n * n_y]
            shifted = np.concatenate((stages[n_y:], stages[(n - 1) * n_y :], index[self.terminal]))
            if terminal_state:
                shifted[(n - 1) * n_y : (n - 1) * n_y + N_STATE] = index[self.terminal]
            self._shift_index[terminal_state] = shifted
        rows = np.arange(self.n_rows).reshape(n, N_STATE + n_c)
        self._row_shift_index = np.concatenate((rows[1:], rows[-1:])).ravel()

        # Slices of the stage function's flat output.
        sizes = [N_STATE, N_STATE * n_y, 1, n_y, n_c, n_c * n_y, n_y * n_y]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.out = [slice(int(offsets[i]), int(offsets[i + 1])) for i in range(len(sizes))]

    def stage_columns(self, w: ca.MX) -> tuple[ca.MX, ca.MX]:
        """Symbolic w as two (·, N) matrices: column k is y_k = [ξ_k, z_k], and ξ_{k+1}."""
        n, n_y = self.horizon, self.dims.n_y
        stages = ca.reshape(w[: n * n_y], n_y, n)
        return stages, ca.horzcat(stages[:N_STATE, 1:], w[self.terminal])

    def stages(self, w: np.ndarray) -> np.ndarray:
        """View of the stage blocks, shape (N, n_y)."""
        return w[: self.horizon * self.dims.n_y].reshape(self.horizon, self.dims.n_y)

    def states(self, w: np.ndarray) -> np.ndarray:
        """Planned states ξ_0..ξ_N, shape (N+1, 12) (a copy)."""
        return w[self._state_index]

    def inputs(self, w: np.ndarray) -> np.ndarray:
        """Planned inputs [N, N·m; body], shape (N, 6)."""
        return self.stages(w)[:, N_STATE : N_STATE + N_INPUT]

    @property
    def cbf_slack_columns(self) -> slice:
        """Where s_h sits in a stage's y."""
        start = N_STATE + N_INPUT + 1
        return slice(start, start + self.dims.n_slots)

    def cbf_slacks(self, w: np.ndarray) -> np.ndarray:
        """s_h, shape (n_slots, N)."""
        return self.stages(w)[:, self.cbf_slack_columns].T

    def clf_slacks(self, w: np.ndarray) -> np.ndarray:
        """s_v, shape (N,)."""
        return self.stages(w)[:, N_STATE + N_INPUT]

    def shift_stages(self, v: np.ndarray, terminal_state: bool) -> np.ndarray:
        """Algorithm 1's Shift of a vector in w's layout (a plan, or its bounds' multipliers):
        [y_1, …, y_{N−1}, y_{N−1}, ξ_N]; with ``terminal_state`` the repeated stage starts from
        ξ_N, the state the plan ends in. Shape (n_w,), a new array."""
        return v[self._shift_index[terminal_state]]

    def shift_rows(self, v: np.ndarray) -> np.ndarray:
        """Algorithm 1's Shift of the rows' multipliers (n_rows,): the first stage's rows dropped,
        the last stage's repeated; a new array."""
        return v[self._row_shift_index]


def _sparsity(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray) -> tuple[ca.Sparsity, np.ndarray]:
    """CCS sparsity of the given entries and the permutation from their order to CCS order."""
    order = np.lexsort((rows, cols))
    sparsity = ca.Sparsity.triplet(n_rows, n_cols, rows[order].tolist(), cols[order].tolist())
    assert sparsity.nnz() == len(rows), "duplicate entries in a QP block pattern"
    return sparsity, order
