"""The direct QP back end's compiled C: the QP's assembly, the convexification's Cholesky
test, the solution's extraction, and the two calls of a real-time iteration built of them.

``HpipmQp.fill`` copies the stage data (the stage function's output, the convexified Hessians,
the bounds) into HPIPM's per-stage arrays, picking the columns and rows its workspace keeps
(``agents.control.qp_workspaces.ReducedQp``). In numpy that is some forty calls a step, each a
few microseconds of interpreter around a copy of a few hundred numbers; here it is one ctypes
call (``assemble``). The C does exactly what the numpy does, in the same floating-point
operations (copies, one subtraction per bound, one negation and division per dropped column),
so the QP is the same to the bit (``tests/agents/control/test_qp_assembly.py``). So do
``convexify_definite`` (``BlockConvexifier``'s Cholesky test, copies and diagonal floor:
``CompiledConvexifier``) and ``extract_solution`` (``HpipmQp.solve``'s read-back).
``rti_linearize`` and ``rti_solve`` put these together with the stage function and HPIPM's
calls, and ``rti_solve_and_accept`` adds the test of the step the controller takes or refuses
(``RtiController``'s: finite multipliers, a plausible plan, a usable first input, the same
comparisons): a whole QP in two calls (``agents.control.rti_compiled``). Where no C compiler is found
the numpy path stays (``HpipmQp``).
"""

from __future__ import annotations

import ctypes
import functools
import logging
from pathlib import Path

import numpy as np

from agents.control.numerics import BlockConvexifier, convexify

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

/* agents.control.numerics.BlockConvexifier's definite case: each stage's coupled block is
   copied where it minus floor*I has a Cholesky factor (flag 0), else flagged (1) and left for
   the eigenvalue floor; the separate variables' diagonals are floored. Only the entries of the
   pattern are written: the caller zeroes the output once. */
void convexify_definite(int n, int ny, const double *hess, int stride, int ncoupled,
                        const int *coupled, int nseparate, const int *separate, double floor,
                        double *out, double *work, int *flags)
{
    for (int k = 0; k < n; ++k) {
        const double *h = hess + k * stride;
        double *o = out + k * ny * ny;
        for (int a = 0; a < ncoupled; ++a)
            for (int b = 0; b < ncoupled; ++b)
                work[a * ncoupled + b] = h[coupled[a] * ny + coupled[b]] - (a == b ? floor : 0.0);
        int definite = 1;
        for (int j = 0; j < ncoupled && definite; ++j) {
            double d = work[j * ncoupled + j];
            for (int m = 0; m < j; ++m) d -= work[j * ncoupled + m] * work[j * ncoupled + m];
            if (!(d > 0.0)) {   /* NaN included */
                definite = 0;
                break;
            }
            const double pivot = sqrt(d);
            work[j * ncoupled + j] = pivot;
            for (int i = j + 1; i < ncoupled; ++i) {
                double v = work[i * ncoupled + j];
                for (int m = 0; m < j; ++m) v -= work[i * ncoupled + m] * work[j * ncoupled + m];
                work[i * ncoupled + j] = v / pivot;
            }
        }
        flags[k] = !definite;
        if (definite)
            for (int a = 0; a < ncoupled; ++a)
                for (int b = 0; b < ncoupled; ++b)
                    o[coupled[a] * ny + coupled[b]] = h[coupled[a] * ny + coupled[b]];
        for (int m = 0; m < nseparate; ++m) {
            const int s = separate[m];
            const double v = h[s * ny + s];
            o[s * ny + s] = (isnan(v) || v > floor) ? v : floor;   /* np.maximum */
        }
    }
}

/* HpipmQp.solve's extraction: HPIPM's solution as the step in w's layout (the dropped
   columns' own minimizers in their places) and the rows' multipliers in CasADi's order. */
void extract_solution(const int *dims, const int *columns, const int *rows, const int *dropped,
                      const double *u, const double *x, const double *pi, const double *lam_lg,
                      const double *lam_ug, const double *dropped_step, double *step, double *lam)
{
    const int n = dims[N_], ny = dims[NY], nx = dims[NX], nc = dims[NC];
    const int ncols = dims[NCOLS], nrows = dims[NROWS], ndrop = dims[NDROP];
    for (int k = 0; k < n; ++k) {
        double *y = step + k * ny, *gap = lam + k * (nx + nc), *rowl = gap + nx;
        for (int i = 0; i < nx; ++i) {
            y[i] = x[k * nx + i];
            gap[i] = pi[k * nx + i];
        }
        for (int m = 0; m < ncols; ++m) y[columns[m]] = u[k * ncols + m];
        for (int m = 0; m < ndrop; ++m) y[dropped[m]] = dropped_step[k * ndrop + m];
        for (int p = 0; p < nc; ++p) rowl[p] = 0.0;   /* a dropped row is unbounded: none */
        for (int p = 0; p < nrows; ++p) rowl[rows[p]] = lam_ug[k * nrows + p] - lam_lg[k * nrows + p];
    }
    for (int i = 0; i < nx; ++i) step[n * ny + i] = x[n * nx + i];
}

/* ---- one real-time iteration's QP in two calls (agents/control/rti_compiled.py) ---------- */
#include <string.h>

typedef long long casadi_int;   /* CasADi's generated code's default; checked from Python */
typedef int (*casadi_function)(const double **arg, double **res, casadi_int *iw, double *w, int mem);
typedef void (*stage_call)(int stage, void *first, void *second);
typedef void (*ipm_solve_call)(void *qp, void *sol, void *arg, void *ws);
typedef void (*ipm_get_call)(void *ws, void *value);

struct stage_calls {            /* as hpipm.py's _StageCalls binds them */
    int count;
    stage_call *calls;
    const int *stages;
    void **data;
};

struct linearization {          /* one controller's: rti_compiled.Linearization */
    int n, ny, nx, nc, nq, n_in, n_out, hessian_offset;
    casadi_function stage;
    const double **arg;
    double **res;
    casadi_int *iw;
    double *work;
    double *stage_in, *stage_out, *gap;
    const double *w, *lam, *q;
};

struct workspace {              /* one HPIPM workspace's: rti_compiled.Workspace */
    const int *dims, *columns, *rows, *dropped, *box;
    const double *const *in;
    const int *in_stride;
    double *const *out, *const *lbx, *const *ubx;
    int ncoupled, nseparate;
    const int *coupled, *separate;
    double floor;
    double *hessians, *cholesky_work;
    int *flags;
    struct stage_calls set, get;
    void *qp, *sol, *arg, *ws;
    ipm_solve_call solve;
    ipm_get_call get_status, get_iter;
    int status, iterations;
    const double *u, *x, *pi, *lam_lg, *lam_ug, *dropped_step;
    double *step, *lam;
};

/* The stage derivatives at the iterate (w, lam) with the stage parameters q, each stage's gap,
   and the Cholesky test of the convexification: returns the number of stages whose block
   needs the eigenvalue floor (their flags set), or -1 where the stage function failed. */
int rti_linearize(const struct linearization *s, const struct workspace *c)
{
    const int n = s->n, ny = s->ny, nx = s->nx, nc = s->nc, nq = s->nq;
    for (int k = 0; k < n; ++k) {
        double *in = s->stage_in + k * s->n_in, *out = s->stage_out + k * s->n_out;
        const double *lam = s->lam + k * (nx + nc);
        memcpy(in, s->w + k * ny, sizeof(double) * ny);          /* y_k */
        memcpy(in + ny, lam, sizeof(double) * nx);                /* the gap rows' multipliers */
        memcpy(in + ny + nx, lam + nx, sizeof(double) * nc);      /* the constraint rows' */
        memcpy(in + ny + nx + nc, s->q + k * nq, sizeof(double) * nq);  /* settings stay */
        s->arg[0] = in;
        s->res[0] = out;
        if (s->stage(s->arg, s->res, s->iw, s->work, 0)) return -1;
        for (int i = 0; i < nx; ++i) s->gap[k * nx + i] = out[i] - s->w[(k + 1) * ny + i];
    }
    convexify_definite(n, ny, s->stage_out + s->hessian_offset, s->n_out, c->ncoupled, c->coupled,
                       c->nseparate, c->separate, c->floor, c->hessians, c->cholesky_work, c->flags);
    int flagged = 0;
    for (int k = 0; k < n; ++k) flagged += c->flags[k];
    return flagged;
}

static void call_stages(const struct stage_calls *calls, void *shared, int data_first)
{
    for (int i = 0; i < calls->count; ++i) {
        if (data_first) calls->calls[i](calls->stages[i], calls->data[i], shared);
        else calls->calls[i](calls->stages[i], shared, calls->data[i]);
    }
}

/* The QP assembled into the workspace, handed to HPIPM, solved, and read back as the step and
   the rows' multipliers; returns HPIPM's status. */
int rti_solve(struct workspace *c)
{
    assemble(c->dims, c->columns, c->rows, c->dropped, c->box, c->in, c->in_stride, c->out, c->lbx, c->ubx);
    call_stages(&c->set, c->qp, 1);
    c->solve(c->qp, c->sol, c->arg, c->ws);
    c->get_status(c->ws, &c->status);
    c->get_iter(c->ws, &c->iterations);
    call_stages(&c->get, c->sol, 0);
    extract_solution(c->dims, c->columns, c->rows, c->dropped, c->u, c->x, c->pi, c->lam_lg, c->lam_ug,
                     c->dropped_step, c->step, c->lam);
    return c->status;
}

struct acceptance {             /* one controller's: rti_compiled.Acceptance */
    int n, ny, nx, n_rows, first_input, n_inputs;
    double attitude_limit, rate_limit;
    const double *input_limit;
    const double *w;
    double *stepped;
    int accepted;
};

/* RtiController's test of a QP's step, after rti_solve: the stepped plan w + step, and whether
   it is taken (accepted = 1): the rows' multipliers finite (np.isfinite(lam).all()), the plan
   plausible (numerics.plan_is_plausible: every planned state finite, |roll|, |pitch| within
   attitude_limit and |p|, |q|, |r| within rate_limit) and its first input usable
   (controller.usable_input: finite, |tau_i| within input_limit[i]). */
void rti_accept(struct acceptance *a, const struct workspace *c)
{
    const int n = a->n, ny = a->ny, nx = a->nx, n_w = n * ny + nx;
    int ok = 1;
    for (int i = 0; i < n_w; ++i) a->stepped[i] = a->w[i] + c->step[i];
    for (int i = 0; i < a->n_rows; ++i) ok &= isfinite(c->lam[i]) != 0;
    for (int k = 0; k <= n; ++k) {
        const double *state = a->stepped + k * ny;   /* xi_N follows the last stage's y */
        for (int i = 0; i < nx; ++i) ok &= isfinite(state[i]) != 0;
        for (int i = 3; i < 5; ++i) ok &= fabs(state[i]) <= a->attitude_limit;
        for (int i = 9; i < 12; ++i) ok &= fabs(state[i]) <= a->rate_limit;
    }
    for (int i = 0; i < a->n_inputs; ++i) {
        const double tau = a->stepped[a->first_input + i];
        ok &= isfinite(tau) && fabs(tau) <= a->input_limit[i];
    }
    a->accepted = ok;
}

/* rti_solve, then rti_accept: a QP solved and its step tested in one call. */
int rti_solve_and_accept(struct workspace *c, struct acceptance *a)
{
    const int status = rti_solve(c);
    rti_accept(a, c);
    return status;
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
SOLUTION = ("u", "x", "pi", "lam_lg", "lam_ug")
"""HPIPM's solution arrays (``OcpQpSolver.solution``) in ``extract_solution``'s order."""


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
    address, integer, real = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    library.convexify_definite.argtypes = [
        integer,
        integer,
        address,
        integer,
        integer,
        address,
        integer,
        address,
        real,
        address,
        address,
        address,
    ]
    library.convexify_definite.restype = None
    library.extract_solution.argtypes = [ints, ints, ints, ints, *[address] * 8]
    library.extract_solution.restype = None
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
        solution: dict[str, np.ndarray],
    ) -> None:
        self._assemble = library.assemble
        self._extract = library.extract_solution
        for name, array in (*data.items(), ("dropped_step", dropped_step), *solution.items()):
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
        self._keep += [solution[name] for name in SOLUTION]
        self._solution = [solution[name].ctypes.data for name in SOLUTION] + [dropped_step.ctypes.data]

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

    def extract(self, n_w: int, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
        """HPIPM's solution as the step in w's layout, shape (n_w,), and the rows' multipliers
        in CasADi's order, shape (n_rows,): new arrays, as ``HpipmQp.solve`` returns them."""
        step, lam = np.empty(n_w), np.empty(n_rows)
        self._extract(
            self._dims, *self._index_pointers[:3], *self._solution, step.ctypes.data, lam.ctypes.data
        )
        return step, lam


class CompiledConvexifier:
    """``agents.control.numerics.BlockConvexifier`` with its Cholesky test, copies and diagonal
    floor in C (``convexify_definite``); the blocks that fail the test get numpy's eigenvalue
    floor, as there. For N stage blocks of n_y rows; returns the same array each call,
    overwritten."""

    def __init__(self, library: ctypes.CDLL, blocks: BlockConvexifier, n: int, n_y: int) -> None:
        self._call = library.convexify_definite
        self.blocks = blocks
        self.coupled = _int32(blocks.coupled)
        self.separate = _int32(blocks.separate)
        self.work = np.empty(len(self.coupled) ** 2)
        """The Cholesky factor's room."""
        self.out = np.zeros((n, n_y, n_y))
        """The convexified blocks; only the pattern's entries are written, every call."""
        self.flags = np.zeros(n, dtype=np.int32)
        """1 where a block failed the Cholesky test and takes the eigenvalue floor."""

    def __call__(self, hessians: np.ndarray) -> np.ndarray:
        """The convexified stage blocks of ``hessians`` (N, n_y, n_y), as ``BlockConvexifier``."""
        n, n_y = self.out.shape[:2]
        if hessians.shape != self.out.shape:
            raise ValueError(f"hessians of shape {hessians.shape}, not {self.out.shape}")
        if hessians.dtype != np.float64 or hessians.strides[1:] != (8 * n_y, 8):
            hessians = np.ascontiguousarray(hessians, dtype=np.float64)
        self._call(
            n, n_y, hessians.ctypes.data, hessians.strides[0] // 8,
            len(self.coupled), self.coupled.ctypes.data, len(self.separate), self.separate.ctypes.data,
            self.blocks.floor, self.out.ctypes.data, self.work.ctypes.data, self.flags.ctypes.data,
        )  # fmt: skip
        self.floor_flagged(hessians)
        return self.out

    def floor_flagged(self, hessians: np.ndarray) -> None:
        """The eigenvalue floor of the flagged blocks of ``hessians`` into ``out``."""
        indefinite = np.flatnonzero(self.flags)
        if indefinite.size:
            coupled = self.blocks.coupled
            core = (indefinite[:, None, None], coupled[:, None], coupled)
            self.out[core] = convexify(hessians[core], self.blocks.floor)
