"""The direct QP back end's assembly in compiled C: one call writes a real-time iteration's QP
into an HPIPM workspace's arrays.

``HpipmQp.fill`` copies the stage data (the stage function's output, the convexified Hessians,
the bounds) into HPIPM's per-stage arrays, picking the columns and rows its workspace keeps
(``agents.control.qp_workspaces.ReducedQp``). In numpy that is some forty calls a step, each a
few microseconds of interpreter around a copy of a few hundred numbers; here it is one ctypes
call. The C does exactly what the numpy does, in the same floating-point operations (copies,
one subtraction per bound, one negation and division per dropped column), so the QP is the same
to the bit (``tests/agents/control/test_qp_assembly.py``). Where no C compiler is found the numpy
path stays (``HpipmQp``).
"""

from __future__ import annotations

import ctypes
import functools
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

ASSEMBLY_HELPER = "rti_qp_assembly"
"""The helper library's name in the solver cache."""

ASSEMBLY_SOURCE = r"""
/* A real-time iteration's QP in HPIPM's arrays; agents/control/qp_assembly.py says what each
   argument is. Matrices are column-major, as HPIPM reads them: M[j][i] is row i, column j. */
#include <math.h>

enum { N_, NY, NX, NC, NCOLS, NROWS, NDROP, NBOX };
enum { JAC_NEXT, GRAD, C_, JAC_C, HESS, GAP, W, STATE, LBC, UBC, LBW, UBW, N_IN };
enum { A_, B_, b_, Q_, S_, R_, q_, r_, C_OUT, D_, LG, UG, LG_MASK, UG_MASK, LBU, UBU, UBU_MASK,
       DROPPED_STEP, N_OUT };

static double clipped(double v, double lo, double hi)
{
    /* np.clip: NaN in, NaN out, from the value or from either bound */
    if (isnan(v) || isnan(lo) || isnan(hi)) return NAN;
    return v < lo ? lo : (v > hi ? hi : v);
}

void assemble(const int *dims, const int *columns, const int *rows, const int *dropped,
              const int *box, const double *const *in, const int *in_stride,
              double *const *out, double *const *lbx, double *const *ubx)
{
    const int n = dims[N_], ny = dims[NY], nx = dims[NX], nc = dims[NC];
    const int ncols = dims[NCOLS], nrows = dims[NROWS], ndrop = dims[NDROP], nbox = dims[NBOX];
    const double *w = in[W], *lbw = in[LBW], *ubw = in[UBW], *lbc = in[LBC], *ubc = in[UBC];
    for (int k = 0; k < n; ++k) {
        const double *jn = in[JAC_NEXT] + k * in_stride[JAC_NEXT];   /* [column][row], n_y x nx */
        const double *g = in[GRAD] + k * in_stride[GRAD];
        const double *c = in[C_] + k * in_stride[C_];
        const double *jc = in[JAC_C] + k * in_stride[JAC_C];         /* [column][row], n_y x nc */
        const double *h = in[HESS] + k * in_stride[HESS];            /* n_y x n_y, symmetric */
        const double *gap = in[GAP] + k * in_stride[GAP];
        const double *y = w + k * ny;
        double *A = out[A_] + k * nx * nx, *B = out[B_] + k * ncols * nx, *b = out[b_] + k * nx;
        double *Q = out[Q_] + k * nx * nx, *S = out[S_] + k * nx * ncols;
        double *R = out[R_] + k * ncols * ncols, *q = out[q_] + k * nx, *r = out[r_] + k * ncols;
        double *C = out[C_OUT] + k * nx * nrows, *D = out[D_] + k * ncols * nrows;
        double *lg = out[LG] + k * nrows, *ug = out[UG] + k * nrows;
        double *lg_mask = out[LG_MASK] + k * nrows, *ug_mask = out[UG_MASK] + k * nrows;
        double *lbu = out[LBU] + k * ncols, *ubu = out[UBU] + k * ncols;
        double *ubu_mask = out[UBU_MASK] + k * ncols;
        double *dropped_step = out[DROPPED_STEP] + k * ndrop;
        for (int j = 0; j < nx; ++j)
            for (int i = 0; i < nx; ++i) {
                A[j * nx + i] = jn[j * nx + i];
                Q[j * nx + i] = h[j * ny + i];
            }
        for (int m = 0; m < ncols; ++m) {
            const int col = columns[m];
            for (int i = 0; i < nx; ++i) B[m * nx + i] = jn[col * nx + i];
            for (int a = 0; a < nx; ++a) S[a * ncols + m] = h[a * ny + col];
            for (int p = 0; p < ncols; ++p) R[m * ncols + p] = h[col * ny + columns[p]];
            r[m] = g[col];
            for (int p = 0; p < nrows; ++p) D[m * nrows + p] = jc[col * nc + rows[p]];
            const double lower = lbw[col] - y[col], upper = ubw[col] - y[col];
            lbu[m] = lower;
            ubu_mask[m] = isfinite(upper) ? 1.0 : 0.0;
            ubu[m] = isfinite(upper) ? upper : 0.0;
        }
        for (int i = 0; i < nx; ++i) {
            b[i] = gap[i];
            q[i] = g[i];
        }
        for (int a = 0; a < nx; ++a)
            for (int p = 0; p < nrows; ++p) C[a * nrows + p] = jc[a * nc + rows[p]];
        for (int p = 0; p < nrows; ++p) {
            const double lower = lbc[rows[p]] - c[rows[p]], upper = ubc[rows[p]] - c[rows[p]];
            lg_mask[p] = isfinite(lower) ? 1.0 : 0.0;
            ug_mask[p] = isfinite(upper) ? 1.0 : 0.0;
            lg[p] = isfinite(lower) ? lower : 0.0;
            ug[p] = isfinite(upper) ? upper : 0.0;
        }
        for (int m = 0; m < ndrop; ++m) {
            /* a dropped column's Hessian row is its diagonal alone: a one-variable quadratic */
            const int col = dropped[m];
            const double minimizer = -g[col] / h[col * ny + col];
            dropped_step[m] = clipped(minimizer, lbw[col] - y[col], ubw[col] - y[col]);
        }
    }
    for (int i = 0; i < nx; ++i) lbx[0][i] = ubx[0][i] = in[STATE][i] - w[i];
    for (int k = 1; k <= n; ++k)
        for (int m = 0; m < nbox; ++m) {
            const double x = w[k * ny + box[m]];
            lbx[k][m] = lbw[box[m]] - x;
            ubx[k][m] = ubw[box[m]] - x;
        }
}
"""
"""Why C: see the module's docstring. The loops run over at most a few thousand numbers."""

INPUTS = ("jac_next", "grad", "c", "jac_c", "hessians", "gap", "w", "state", "lbc", "ubc", "lbw", "ubw")
"""The ``in`` pointers' order, as the C's enum has them."""
OUTPUTS = (
    "A", "B", "b", "Q", "S", "R", "q", "r", "C", "D", "lg", "ug", "lg_mask", "ug_mask", "lbu", "ubu",
    "ubu_mask",
)  # fmt: skip
"""The ``out`` pointers' order (HPIPM's data arrays), then the dropped columns' step."""


def assembly_helper() -> Path:
    """The compiled ``ASSEMBLY_SOURCE``, built into the solver cache if it is not there; raises
    ``agents.compiled.codegen.CompilationError`` where it cannot be (``swarm compile``)."""
    from agents.compiled.codegen import compiled_source

    return compiled_source(ASSEMBLY_HELPER, ASSEMBLY_SOURCE)


@functools.cache
def assembly_library() -> ctypes.CDLL | None:
    """``assembly_helper()`` loaded, once a process; None where it cannot be built (the numpy
    assembly is used then)."""
    from agents.compiled.codegen import load_helper

    library = load_helper(assembly_helper, log, "the QP assembled in numpy")
    if library is None:
        return None
    pointers = ctypes.POINTER(ctypes.c_void_p)
    ints = ctypes.POINTER(ctypes.c_int)
    library.assemble.argtypes = [ints, ints, ints, ints, ints, pointers, ints, pointers, pointers, pointers]
    library.assemble.restype = None
    return library


def _int32(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.int32)


class CompiledAssembly:
    """``assemble(inputs)`` for one workspace: its index sets and output arrays bound once.

    ``data``: the workspace's HPIPM arrays (``OcpQpSolver.data``), ``lbx``/``ubx`` its state
    boxes per stage, ``dropped_step`` the dropped columns' step (N, n_dropped); ``columns``,
    ``rows``, ``dropped``, ``box``: the kept z columns (indices into y), the kept constraint
    rows, the dropped columns (into y) and the boxed state entries."""

    def __init__(
        self,
        library: ctypes.CDLL,
        dims: dict[str, int],
        index: dict[str, np.ndarray],
        data: dict[str, np.ndarray],
        lbx: list[np.ndarray],
        ubx: list[np.ndarray],
        dropped_step: np.ndarray,
    ) -> None:
        self._assemble = library.assemble
        for name, array in (*data.items(), ("dropped_step", dropped_step)):
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"{name} must be C-contiguous float64")
        order = ("n", "n_y", "nx", "n_c", "n_cols", "n_rows", "n_dropped", "n_box")
        self._dims = (ctypes.c_int * len(order))(*(int(dims[key]) for key in order))
        # Kept alive here: the C reads through these pointers on every call.
        self._index = [_int32(index[key]) for key in ("columns", "rows", "dropped", "box")]
        self._index_pointers = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_int)) for a in self._index]
        self._keep = [*(data[name] for name in OUTPUTS), dropped_step, *lbx, *ubx]
        self._out = (ctypes.c_void_p * (len(OUTPUTS) + 1))(
            *(data[name].ctypes.data for name in OUTPUTS), dropped_step.ctypes.data
        )
        self._lbx = (ctypes.c_void_p * len(lbx))(*(a.ctypes.data for a in lbx))
        self._ubx = (ctypes.c_void_p * len(ubx))(*(a.ctypes.data for a in ubx))
        self._in = (ctypes.c_void_p * len(INPUTS))()
        self._in_stride = (ctypes.c_int * len(INPUTS))()

    def __call__(self, inputs: dict[str, np.ndarray]) -> None:
        """Assemble from ``inputs`` (``INPUTS``' arrays, float64; a 2-D one may be a view of
        rows with a stride, its rows contiguous; the rest contiguous)."""
        held = []
        for slot, name in enumerate(INPUTS):
            array = inputs[name]
            if array.dtype != np.float64:
                raise ValueError(f"{name} must be float64")
            if array.ndim >= 2:
                flat_rows = array.reshape(array.shape[0], -1) if array.flags.c_contiguous else array
                if flat_rows.ndim != 2 or flat_rows.strides[1] != 8:
                    flat_rows = np.ascontiguousarray(flat_rows.reshape(array.shape[0], -1))
                    held.append(flat_rows)
                self._in_stride[slot] = flat_rows.strides[0] // 8
                self._in[slot] = flat_rows.ctypes.data
            else:
                if not array.flags.c_contiguous:
                    array = np.ascontiguousarray(array)
                    held.append(array)
                self._in_stride[slot] = 0
                self._in[slot] = array.ctypes.data
        self._assemble(
            self._dims, *self._index_pointers, self._in, self._in_stride, self._out, self._lbx, self._ubx
        )
