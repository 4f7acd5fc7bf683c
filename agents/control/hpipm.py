"""HPIPM's OCP QP solver called directly (ctypes), for the fast path's QP.

CasADi's ``conic`` interface to HPIPM hands every variable over as box-bounded (±``inf`` where
it is free) and copies the QP through its sparse matrices on each call. Called directly, the
QP has only the boxes it really has (the measured state at stage 0, the linear speeds, the
inputs and the slacks' lower bounds) and the rows left unused (an empty CBF slot) are masked
out rather than bounded at a large number. The library is the one CasADi's wheel ships
(``casadi/libhpipm.so``); the prototypes used here are those of its headers
(``casadi/include/hpipm_d_ocp_qp*.h``). It runs on the optimized BLASFEO when that is installed
(``agents.compiled.blasfeo``).

The QP, stage k = 0..N−1 (HPIPM's form, u_k before x_k in the cost):

    min  Σ_k ½ [u_k; x_k]ᵀ [R_k S_k; S_kᵀ Q_k] [u_k; x_k] + r_kᵀ u_k + q_kᵀ x_k  + ½ x_Nᵀ Q_N x_N + q_Nᵀ x_N
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k
         lg_k ≤ C_k x_k + D_k u_k ≤ ug_k,  lbx_k ≤ x_k[idxbx_k] ≤ ubx_k,  lbu_k ≤ u_k[idxbu_k] ≤ ubu_k

Matrices go in column-major, as HPIPM reads them.
"""

from __future__ import annotations

import ctypes
import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from agents.compiled import blasfeo

log = logging.getLogger(__name__)

MODES = ("speed_abs", "speed", "balance", "robust")
"""HPIPM's presets, in the order of its ``enum hpipm_mode``."""

STATUS_NAMES = {0: "success", 1: "max_iterations", 2: "min_step", 3: "nan", 4: "inconsistent"}
"""HPIPM's return codes (``hpipm_status``)."""


class _IpmArg(ctypes.Structure):
    """``struct d_ocp_qp_ipm_arg`` as ``casadi/include/hpipm_d_ocp_qp_ipm.h`` lays it out: for the
    fields the library has no setter for (``itref_corr_max``), and to read options back.
    ``OcpQpSolver`` checks the layout against the library's own setters before it writes
    through it."""

    _fields_ = [
        (name, ctypes.c_double)
        for name in (
            "mu0 alpha_min res_g_max res_b_max res_d_max res_m_max dual_gap_max reg_prim lam_min "
            "t_min tau_min lam0_min t0_min"
        ).split()
    ] + [
        (name, ctypes.c_int)
        for name in (
            "iter_max stat_max pred_corr cond_pred_corr itref_pred_max itref_corr_max warm_start "
            "square_root_alg lq_fact abs_form comp_dual_sol_eq comp_res_exit comp_res_pred split_step "
            "var_init_scheme t_lam_min t0_init update_fact_exit mode"
        ).split()
    ]


class HpipmUnavailable(RuntimeError):
    """libhpipm could not be loaded from CasADi's folder."""


def _library() -> ctypes.CDLL:
    blasfeo.load()  # the optimized BLASFEO, if installed, must be in the global scope first
    path = Path(ca.__file__).resolve().parent / "libhpipm.so"
    acados_hpipm = blasfeo.ACADOS_LIBRARIES / "libhpipm.so"
    if blasfeo.is_mapped(acados_hpipm):
        # The same symbols in another HPIPM version (``agents.control.acados_rti``): this process would
        # crash in the first call. Not HpipmUnavailable: CasADi's conic would load it all the same.
        raise RuntimeError(f"{acados_hpipm} is loaded here: the rti path needs a process of its own")
    try:
        return ctypes.CDLL(str(path))
    except OSError as error:
        raise HpipmUnavailable(f"cannot load {path}: {error}") from error


STAGE_CALLS_SOURCE = """
/* HPIPM's per-stage setters and getters, called in a loop from one ctypes call. Every one of
   them takes (int stage, pointer, pointer); agents/hpipm.py binds which pointer is which. */
typedef void (*stage_call)(int stage, void *first, void *second);

void call_with_data_first(int count, stage_call *calls, const int *stages, void **data, void *shared)
{
    for (int i = 0; i < count; ++i) calls[i](stages[i], data[i], shared);
}

void call_with_shared_first(int count, stage_call *calls, const int *stages, void *shared, void **data)
{
    for (int i = 0; i < count; ++i) calls[i](stages[i], shared, data[i]);
}
"""
"""Why: a QP's data goes to HPIPM through some 400 setter calls a step (20 stages, a dozen
fields each) and comes back through 100 getters; from Python each is a ctypes call, from C a
function call: one ctypes call each way instead of hundreds."""
STAGE_CALLS_HELPER = "hpipm_stage_calls"
"""The helper library's name in the cache."""


class _StageCalls:
    """A fixed list of HPIPM stage calls ``function(stage, …)``, made from C in one ctypes call
    where the helper ``STAGE_CALLS_SOURCE`` compiles, else one ctypes call each (the same calls
    in the same order either way)."""

    def __init__(self, calls: list[tuple[Any, int, ctypes.c_void_p]], data_first: bool) -> None:
        self._calls, self._data_first = calls, data_first
        self._arrays: tuple[ctypes.c_int, ctypes.Array, ctypes.Array, ctypes.Array] | None = None
        helper = _stage_calls_library()
        self.batched = helper is not None
        if helper is not None:
            self.count, self.functions, self.stages, self.data = self.c_arrays()
            self._call = helper.call_with_data_first if data_first else helper.call_with_shared_first

    def c_arrays(self) -> tuple[ctypes.c_int, ctypes.Array, ctypes.Array, ctypes.Array]:
        """The calls as C reads them: their count, and the function addresses, stages and data
        pointers, (count,) each; built on first use (the calls must be ctypes functions)."""
        if self._arrays is None:
            calls, count = self._calls, len(self._calls)
            self._arrays = (
                ctypes.c_int(count),
                (ctypes.c_void_p * count)(*(ctypes.cast(f, ctypes.c_void_p).value for f, _, _ in calls)),
                (ctypes.c_int * count)(*(k for _, k, _ in calls)),
                (ctypes.c_void_p * count)(*(pointer.value for _, _, pointer in calls)),
            )
        return self._arrays

    def __call__(self, shared: ctypes.c_void_p) -> None:
        if self.batched:
            if self._data_first:
                self._call(self.count, self.functions, self.stages, self.data, shared)
            else:
                self._call(self.count, self.functions, self.stages, shared, self.data)
        elif self._data_first:
            for function, k, data in self._calls:
                function(k, data, shared)
        else:
            for function, k, data in self._calls:
                function(k, shared, data)


def stage_calls_helper() -> Path:
    """The compiled ``STAGE_CALLS_SOURCE``, built into the solver cache if it is not there;
    raises ``agents.compiled.codegen.CompilationError`` where it cannot be."""
    from agents.compiled.codegen import compiled_source

    return compiled_source(STAGE_CALLS_HELPER, STAGE_CALLS_SOURCE)


@functools.cache
def _stage_calls_library() -> ctypes.CDLL | None:
    """The compiled helper, loaded once a process; None where it cannot be built."""
    from agents.compiled.codegen import load_helper

    helper = load_helper(stage_calls_helper, log, "HPIPM's stage calls one by one from Python")
    if helper is None:
        return None
    pointers = ctypes.POINTER(ctypes.c_void_p)
    for name, shared_first in (("call_with_data_first", False), ("call_with_shared_first", True)):
        call = getattr(helper, name)
        middle = [ctypes.c_void_p, pointers] if shared_first else [pointers, ctypes.c_void_p]
        call.argtypes = [ctypes.c_int, pointers, ctypes.POINTER(ctypes.c_int), *middle]
        call.restype = None
    return helper


@dataclass(frozen=True)
class OcpQpDimensions:
    """Sizes of the QP; ``idxbx[k]`` / ``idxbu[k]`` the boxed entries of x_k / u_k (k = 0..N)."""

    horizon: int
    nx: int
    nu: int
    ng: int
    idxbx: tuple[tuple[int, ...], ...]
    idxbu: tuple[int, ...]


@dataclass(frozen=True)
class NativeSolve:
    """An ``OcpQpSolver``'s HPIPM structures and calls, as addresses, for a solve done in C:
    the set calls, ``d_ocp_qp_ipm_solve(qp, sol, arg, ws)``, the status and iteration getters,
    the get calls, in ``OcpQpSolver.solve``'s order."""

    qp: int
    sol: int
    arg: int
    ws: int
    solve: int
    get_status: int
    get_iter: int
    set_calls: _StageCalls
    get_calls: _StageCalls


class OcpQpSolver:
    """One HPIPM workspace for QPs of fixed dimensions; ``solve()`` after setting the data.

    Per stage the caller writes into the arrays of ``data`` (float64, C-contiguous; matrices in
    column-major, i.e. as the transpose in C order) and ``solve()`` hands them to HPIPM, solves,
    and reads the primal and dual solution into ``solution``."""

    def __init__(
        self,
        dims: OcpQpDimensions,
        mode: str = "robust",
        iter_max: int = 100,
        tol_stat: float = 1e-6,
        tol_eq: float = 1e-8,
        tol_ineq: float = 1e-8,
        tol_comp: float = 1e-8,
        refinement_steps: int | None = None,
        initial_barrier: float | None = None,
    ) -> None:
        """``refinement_steps``: HPIPM's iterative refinement steps of each corrector step
        (``itref_corr_max``); ``None`` keeps the preset's (``balance``: 2, ``robust``: 4).
        ``initial_barrier``: HPIPM's ``mu0``; ``None`` keeps the preset's (``balance``: 10)."""
        if mode not in MODES:
            raise ValueError(f"unknown HPIPM mode {mode!r}; choose from {', '.join(MODES)}")
        self.dims = dims
        lib = self._lib = _library()
        for name in (
            "d_ocp_qp_dim_strsize",
            "d_ocp_qp_strsize",
            "d_ocp_qp_sol_strsize",
            "d_ocp_qp_ipm_arg_strsize",
            "d_ocp_qp_ipm_ws_strsize",
            "d_ocp_qp_dim_memsize",
            "d_ocp_qp_memsize",
            "d_ocp_qp_sol_memsize",
            "d_ocp_qp_ipm_arg_memsize",
            "d_ocp_qp_ipm_ws_memsize",
        ):
            getattr(lib, name).restype = ctypes.c_size_t
        n = dims.horizon
        self._buffers: list[ctypes.Array] = []  # HPIPM keeps pointers into these: keep them alive

        def block(size: int) -> ctypes.c_void_p:
            buffer = ctypes.create_string_buffer(int(size) + 64)
            self._buffers.append(buffer)
            address = ctypes.addressof(buffer)
            return ctypes.c_void_p(address + (-address) % 64)  # BLASFEO wants aligned memory

        self._dim = block(lib.d_ocp_qp_dim_strsize())
        lib.d_ocp_qp_dim_create(n, self._dim, block(lib.d_ocp_qp_dim_memsize(n)))
        for k in range(n + 1):
            lib.d_ocp_qp_dim_set_nx(k, dims.nx, self._dim)
            lib.d_ocp_qp_dim_set_nu(k, dims.nu if k < n else 0, self._dim)
            lib.d_ocp_qp_dim_set_nbx(k, len(dims.idxbx[k]), self._dim)
            lib.d_ocp_qp_dim_set_nbu(k, len(dims.idxbu) if k < n else 0, self._dim)
            lib.d_ocp_qp_dim_set_ng(k, dims.ng if k < n else 0, self._dim)
        self._qp = block(lib.d_ocp_qp_strsize())
        lib.d_ocp_qp_create(self._dim, self._qp, block(lib.d_ocp_qp_memsize(self._dim)))
        self._sol = block(lib.d_ocp_qp_sol_strsize())
        lib.d_ocp_qp_sol_create(self._dim, self._sol, block(lib.d_ocp_qp_sol_memsize(self._dim)))
        self._arg = block(lib.d_ocp_qp_ipm_arg_strsize())
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, block(lib.d_ocp_qp_ipm_arg_memsize(self._dim)))
        lib.d_ocp_qp_ipm_arg_set_default(MODES.index(mode), self._arg)
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(ctypes.c_int(iter_max)), self._arg)
        for name, value in (
            ("tol_stat", tol_stat),
            ("tol_eq", tol_eq),
            ("tol_ineq", tol_ineq),
            ("tol_comp", tol_comp),
        ):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{name}")(ctypes.byref(ctypes.c_double(value)), self._arg)
        if refinement_steps is not None:
            self._set_refinement_steps(mode, iter_max, tol_stat, refinement_steps)
        if initial_barrier is not None:
            if not initial_barrier > 0:
                raise ValueError(f"initial_barrier must be positive, got {initial_barrier}")
            lib.d_ocp_qp_ipm_arg_set_mu0(ctypes.byref(ctypes.c_double(initial_barrier)), self._arg)
        self._ws = block(lib.d_ocp_qp_ipm_ws_strsize())
        lib.d_ocp_qp_ipm_ws_create(
            self._dim, self._arg, self._ws, block(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg))
        )

        nx, nu, ng = dims.nx, dims.nu, dims.ng
        nbx = [len(idx) for idx in dims.idxbx]
        nbu = len(dims.idxbu)

        def zeros(*shape: int) -> np.ndarray:
            return np.zeros(shape)

        self.data = {
            "A": zeros(n, nx, nx),  # column-major: A[k] holds Aᵀ in C order
            "B": zeros(n, nu, nx),
            "b": zeros(n, nx),
            "Q": zeros(n + 1, nx, nx),
            "S": zeros(n, nx, nu),
            "R": zeros(n, nu, nu),
            "q": zeros(n + 1, nx),
            "r": zeros(n, nu),
            "C": zeros(n, nx, ng),
            "D": zeros(n, nu, ng),
            "lg": zeros(n, ng),
            "ug": zeros(n, ng),
            "lg_mask": np.ones((n, ng)),
            "ug_mask": np.ones((n, ng)),
            "lbu": zeros(n, nbu),
            "ubu": zeros(n, nbu),
            "lbu_mask": np.ones((n, nbu)),
            "ubu_mask": np.ones((n, nbu)),
        }
        self.lbx = [zeros(m) for m in nbx]
        self.ubx = [zeros(m) for m in nbx]
        self.solution = {
            "u": zeros(n, nu),
            "x": zeros(n + 1, nx),
            "pi": zeros(n, nx),
            "lam_lg": zeros(n, ng),
            "lam_ug": zeros(n, ng),
        }
        self.iterations = 0
        self.status = -1

        # Every call's arguments bound once (``_StageCalls``).
        def pointer(array: np.ndarray) -> ctypes.c_void_p:
            return ctypes.c_void_p(array.ctypes.data)

        stage_sets = ("A", "B", "b", "S", "R", "r", "C", "D", "lg", "ug", "lbu", "ubu")
        set_calls = [
            (getattr(lib, f"d_ocp_qp_set_{name}"), k, pointer(self.data[name][k]))
            for k in range(n)
            for name in stage_sets
        ]
        set_calls += [
            (getattr(lib, f"d_ocp_qp_set_{name}"), k, pointer(self.data[name][k]))
            for k in range(n + 1)
            for name in ("Q", "q")
        ]
        set_calls += [
            (getattr(lib, f"d_ocp_qp_set_{name}"), k, pointer(vector[k]))
            for k in range(n + 1)
            for name, vector in (("lbx", self.lbx), ("ubx", self.ubx))
            if nbx[k]
        ]
        # The masks after the bounds they mask.
        set_calls += [
            (getattr(lib, f"d_ocp_qp_set_{name}"), k, pointer(self.data[name][k]))
            for k in range(n)
            for name in ("lg_mask", "ug_mask", "lbu_mask", "ubu_mask")
        ]
        self._index_arrays = [np.asarray(idx, dtype=np.int32) for idx in dims.idxbx] + [
            np.asarray(dims.idxbu, dtype=np.int32)
        ]
        for k in range(n + 1):
            if nbx[k]:
                lib.d_ocp_qp_set_idxbx(k, pointer(self._index_arrays[k]), self._qp)
            if k < n and nbu:
                lib.d_ocp_qp_set_idxbu(k, pointer(self._index_arrays[-1]), self._qp)
        sol = self.solution
        self._set_calls = _StageCalls(set_calls, data_first=True)
        self._get_calls = _StageCalls(
            [
                (getattr(lib, f"d_ocp_qp_sol_get_{name}"), k, pointer(sol[name][k]))
                for name, stages in (("u", n), ("x", n + 1), ("pi", n), ("lam_lg", n), ("lam_ug", n))
                for k in range(stages)
            ],
            data_first=False,
        )
        self._iter = ctypes.c_int(0)
        self._status = ctypes.c_int(0)

    def _set_refinement_steps(self, mode: str, iter_max: int, tol_stat: float, steps: int) -> None:
        if steps < 0:
            raise ValueError(f"refinement_steps must be non-negative, got {steps}")
        arg = _IpmArg.from_address(self._arg.value)
        # What the setters wrote must read back through the mirrored layout, or it is not this one.
        if (arg.mode, arg.iter_max, arg.res_g_max) != (MODES.index(mode), iter_max, tol_stat):
            raise RuntimeError(
                "this libhpipm's d_ocp_qp_ipm_arg is not laid out as agents.control.hpipm expects: "
                "leave qp_refinement_steps unset (null) to use the preset's"
            )
        arg.itref_corr_max = steps

    @property
    def refinement_steps(self) -> int:
        """HPIPM's iterative refinement steps per corrector step, as set in its options."""
        return _IpmArg.from_address(self._arg.value).itref_corr_max

    @property
    def initial_barrier(self) -> float:
        """HPIPM's initial barrier parameter (``mu0``), as set in its options."""
        return _IpmArg.from_address(self._arg.value).mu0

    def solve(self) -> bool:
        """Hand the data to HPIPM, solve, read the solution; True on HPIPM's success."""
        qp, sol = self._qp, self._sol
        self._set_calls(qp)
        self._lib.d_ocp_qp_ipm_solve(qp, sol, self._arg, self._ws)
        self._lib.d_ocp_qp_ipm_get_status(self._ws, ctypes.byref(self._status))
        self._lib.d_ocp_qp_ipm_get_iter(self._ws, ctypes.byref(self._iter))
        self._get_calls(sol)
        self.status, self.iterations = self._status.value, self._iter.value
        return self.status == 0

    def native(self) -> NativeSolve:
        """What C needs to do ``solve()`` itself (``agents.control.rti_compiled``)."""
        lib = self._lib
        return NativeSolve(
            qp=self._qp.value,
            sol=self._sol.value,
            arg=self._arg.value,
            ws=self._ws.value,
            solve=ctypes.cast(lib.d_ocp_qp_ipm_solve, ctypes.c_void_p).value,
            get_status=ctypes.cast(lib.d_ocp_qp_ipm_get_status, ctypes.c_void_p).value,
            get_iter=ctypes.cast(lib.d_ocp_qp_ipm_get_iter, ctypes.c_void_p).value,
            set_calls=self._set_calls,
            get_calls=self._get_calls,
        )

    def took(self, status: int, iterations: int) -> None:
        """Record the status and iterations of a solve C did (``native``)."""
        self.status, self.iterations = status, iterations

    @property
    def status_name(self) -> str:
        return STATUS_NAMES.get(self.status, str(self.status))
