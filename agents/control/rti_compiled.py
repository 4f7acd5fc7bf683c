"""A real-time iteration's QP in two compiled calls: linearize, then solve.

``RtiController.fill_qp`` and ``HpipmQp`` in Python take some sixty interpreter-level calls per
QP (copies into the stage function's input, the map's call, the gap, the convexification, the
assembly, HPIPM's calls, the solution's extraction), each a few microseconds around little work:
on a host with a slow CPython that, not the arithmetic, sets the step's time. Here the same work
is two ctypes calls into the project's C helper (``agents.control.qp_assembly``'s source):

1. ``rti_linearize``: the stage derivatives at the iterate, stage by stage through the compiled
   stage function itself (the function the CasADi map calls), each stage's gap, and the
   convexification's Cholesky test. Blocks that fail it take numpy's eigenvalue floor in
   between, as in ``agents.control.numerics``.
2. ``rti_solve_and_accept``: the assembly into the HPIPM workspace, HPIPM's setters, its solve
   and its getters, the step and multipliers in the controller's layout, and the controller's
   test of the step (the iterate plus the step, finite multipliers, a plausible plan, a usable
   first input).

The operations are those of the Python path in the same order, so the QP, its solution and a
closed loop are the same to the bit (``tests/agents/control/test_qp_assembly.py``). Everything C
reads is bound once per controller and per HPIPM workspace; a step copies its iterate and
parameters into buffers. Used where the stage derivatives and the helper are compiled and the
QP is solved through HPIPM's own interface; otherwise ``RtiController`` keeps the Python path.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.control.controller import usable_input_limit
from agents.control.hpipm import NativeSolve
from agents.control.numerics import plausibility_limits
from agents.control.qp import QpResult
from agents.control.qp_assembly import INPUTS, OUTPUTS, SOLUTION
from agents.control.qp_hpipm import HpipmQp
from agents.control.qp_workspaces import ReducedQp
from agents.control.stage import N_SETTINGS
from agents.control.stage_ocp import StageWiseOcp
from agents.vehicle.model import N_INPUT, N_STATE

_pointer = ctypes.c_void_p
CASADI_INT_BYTES = ctypes.sizeof(ctypes.c_longlong)
"""The width of ``casadi_int`` the C helper is written for (CasADi's default, ``long long``)."""


class _StageCallsC(ctypes.Structure):
    _fields_ = [("count", ctypes.c_int), ("calls", _pointer), ("stages", _pointer), ("data", _pointer)]


class Linearization(ctypes.Structure):
    """``struct linearization``: one controller's stage function and buffers."""

    _fields_ = [
        *((name, ctypes.c_int) for name in ("n", "ny", "nx", "nc", "nq", "n_in", "n_out", "hessian_offset")),
        *((name, _pointer) for name in "stage arg res iw work stage_in stage_out gap w lam q".split()),
    ]


class Workspace(ctypes.Structure):
    """``struct workspace``: one HPIPM workspace's arrays, index sets and calls."""

    _fields_ = [
        *((name, _pointer) for name in "dims columns rows dropped box in_ in_stride out lbx ubx".split()),
        ("ncoupled", ctypes.c_int),
        ("nseparate", ctypes.c_int),
        ("coupled", _pointer),
        ("separate", _pointer),
        ("floor", ctypes.c_double),
        *((name, _pointer) for name in ("hessians", "cholesky_work", "flags")),
        ("set", _StageCallsC),
        ("get", _StageCallsC),
        *((name, _pointer) for name in "qp sol arg ws solve get_status get_iter".split()),
        ("status", ctypes.c_int),
        ("iterations", ctypes.c_int),
        *((name, _pointer) for name in "u x pi lam_lg lam_ug dropped_step step lam".split()),
    ]


class Acceptance(ctypes.Structure):
    """``struct acceptance``: the test of a QP's step (``RtiController._attempt``'s) and its
    buffers."""

    _fields_ = [
        *((name, ctypes.c_int) for name in ("n", "ny", "nx", "n_rows", "first_input", "n_inputs")),
        ("attitude_limit", ctypes.c_double),
        ("rate_limit", ctypes.c_double),
        *((name, _pointer) for name in ("input_limit", "w", "stepped")),
        ("accepted", ctypes.c_int),
    ]


@dataclass
class _Bound:
    """A workspace's C view, its step and multipliers as C writes them, and what the view
    points into that nothing else keeps alive."""

    workspace: Workspace
    step: np.ndarray
    lam: np.ndarray
    keep: list


def _address(array: np.ndarray | ctypes.Array) -> int:
    if isinstance(array, np.ndarray):
        if not array.flags.c_contiguous:
            raise ValueError("compiled iteration buffers must be C-contiguous")
        return array.ctypes.data
    return ctypes.addressof(array)


class CompiledIteration:
    """``fill(w, lam, state, q, lbc, ubc)`` then ``solve()``: ``RtiController.fill_qp`` and
    ``HpipmQp.solve`` of the same QP, in two calls. ``stage_in`` / ``stage_out``: the
    controller's stage-function rows, (N, n_in) and (N, n_out); ``settings`` are in them."""

    def __init__(
        self,
        library: ctypes.CDLL,
        ocp: StageWiseOcp,
        backend: HpipmQp,
        stage_library: Path,
        stage_in: np.ndarray,
        stage_out: np.ndarray,
    ) -> None:
        self._library, self._ocp, self._backend = library, ocp, backend
        layout = self._layout = ocp.layout
        dims = layout.dims
        n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
        name = ocp.derivatives.name()
        stage = ctypes.CDLL(str(stage_library))
        int_size = getattr(stage, f"{name}_casadi_int_size")
        int_size.restype = ctypes.c_int
        if int_size() != CASADI_INT_BYTES:
            raise RuntimeError(f"{stage_library}: casadi_int is not long long; the C helper assumes it is")
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(stage, f"{name}_work")(*(ctypes.byref(size) for size in sizes))
        sz_arg, sz_res, sz_iw, sz_w = (max(1, size.value) for size in sizes)
        if stage_in.shape != (n, dims.n_in) or stage_out.shape != (n, dims.n_out):
            raise ValueError("stage_in / stage_out are not the controller's (N, n_in) / (N, n_out) rows")
        # Owned here, read by C on every call: the stage function's pointer arrays and work, and
        # the buffers a step copies its data into.
        self._arg = (ctypes.c_void_p * sz_arg)()
        self._res = (ctypes.c_void_p * sz_res)()
        self._iw = np.zeros(sz_iw, dtype=np.int64)
        self._work = np.zeros(sz_w)
        self.w = np.zeros(layout.n_w)
        self.lam = np.zeros(layout.n_rows)
        self.q = np.zeros((n, dims.n_q))
        self.state = np.zeros(N_STATE)
        self.lbc, self.ubc = np.zeros(n_c), np.zeros(n_c)
        self.gap = np.zeros((n, N_STATE))
        self._stage_in, self._stage_out = stage_in, stage_out
        self._stage_function = ctypes.cast(getattr(stage, name), ctypes.c_void_p).value
        self._stage = stage  # keeps the library loaded
        assert dims.n_in == n_y + N_STATE + n_c + dims.n_q + N_SETTINGS
        self._linearization = Linearization(
            n, n_y, N_STATE, n_c, dims.n_q, dims.n_in, dims.n_out, layout.out[6].start,
            self._stage_function, _address(self._arg), _address(self._res), _address(self._iw),
            _address(self._work), _address(stage_in), _address(stage_out), _address(self.gap),
            _address(self.w), _address(self.lam), _address(self.q),
        )  # fmt: skip
        self._linearize = library.rti_linearize
        self._linearize.argtypes = [ctypes.POINTER(Linearization), ctypes.POINTER(Workspace)]
        self._linearize.restype = ctypes.c_int
        attitude_limit, rate_limit = plausibility_limits(ocp.spec)
        self._input_limit = usable_input_limit(ocp.spec)
        self.stepped = np.zeros(layout.n_w)
        """w + Δw of the last QP solved (C writes it)."""
        self._acceptance = Acceptance(
            n, n_y, N_STATE, layout.n_rows, N_STATE, N_INPUT, attitude_limit, rate_limit,
            _address(self._input_limit), _address(self.w), _address(self.stepped), 0,
        )  # fmt: skip
        self._no_bound_multipliers = np.zeros(layout.n_w)
        """The variable bounds' multipliers HPIPM's interface does not return: zero."""
        self._no_bound_multipliers.flags.writeable = False
        self._solve = library.rti_solve_and_accept
        self._solve.argtypes = [ctypes.POINTER(Workspace), ctypes.POINTER(Acceptance)]
        self._solve.restype = ctypes.c_int
        self._current: tuple[ReducedQp, _Bound] | None = None

    def fill(
        self,
        w: np.ndarray,
        lam: np.ndarray,
        state: np.ndarray,
        q: np.ndarray,
        lbc: np.ndarray,
        ubc: np.ndarray,
    ) -> None:
        """Linearize at (w (n_w,), lam (n_rows,)) with the measured ``state`` (12,), the stage
        parameters ``q`` (N, n_q) and the constraint bounds (n_c,) each; the QP is then ready
        for ``solve``. Raises ``RuntimeError`` where the stage function fails, and
        ``numpy.linalg.LinAlgError`` where a block's eigenvalues cannot be found (NaN data)."""
        np.copyto(self.w, w)
        np.copyto(self.lam, lam)
        np.copyto(self.q, q)
        np.copyto(self.state, state)
        np.copyto(self.lbc, lbc)
        np.copyto(self.ubc, ubc)
        backend = self._backend
        backend.current = reduced = backend.workspaces.get(lbc, ubc)
        backend.filled_here = False
        bound = self._bound(reduced)
        self._current = reduced, bound
        flagged = self.linearized(bound.workspace)
        if flagged < 0:
            raise RuntimeError("the compiled stage derivatives returned an error")
        if flagged:
            layout = self._layout
            n, n_y = layout.horizon, layout.dims.n_y
            hessians = self._stage_out[:, layout.out[6]].reshape(n, n_y, n_y)
            reduced.compiled_convexify.floor_flagged(hessians)

    def solve(self) -> QpResult:
        """The QP ``fill`` set up, solved by HPIPM: as ``HpipmQp.solve`` returns it, with the
        step added to the iterate and tested (``QpResult.stepped``, ``acceptable``)."""
        if self._current is None:
            raise RuntimeError("CompiledIteration.solve before fill")
        reduced, bound = self._current
        status = self.solved(bound.workspace)
        solver = reduced.solver
        solver.took(status, bound.workspace.iterations)
        result = {"x": bound.step.copy(), "lam_a": bound.lam.copy(), "lam_x": self._no_bound_multipliers}
        stepped, acceptable = self.stepped.copy(), bool(self._acceptance.accepted)
        return QpResult(result, status == 0, solver.status_name, solver.iterations, stepped, acceptable)

    # ---- the two calls (``swarm.bench.profile`` times them) -----------------------------------
    def linearized(self, workspace: Workspace) -> int:
        """``rti_linearize``: the blocks flagged for the eigenvalue floor, or -1."""
        return self._linearize(ctypes.byref(self._linearization), ctypes.byref(workspace))

    def solved(self, workspace: Workspace) -> int:
        """``rti_solve_and_accept``: HPIPM's status; its iterations are in
        ``workspace.iterations``, the step's test in ``self._acceptance``."""
        return self._solve(ctypes.byref(workspace), ctypes.byref(self._acceptance))

    # ---- binding ---------------------------------------------------------------------------
    def _bound(self, reduced: ReducedQp) -> _Bound:
        """The C view of ``reduced``, bound on its first use and kept with it (so it lives as
        long as the workspace does)."""
        if isinstance(reduced.compiled_step, _Bound):
            return reduced.compiled_step
        backend, layout = self._backend, self._layout
        assembly = backend._assembly(reduced)
        convexifier = backend._convexifier(reduced)
        solver = reduced.solver
        out = self._stage_out
        sl = layout.out
        row = out.strides[0] // 8
        inputs = {
            "jac_next": (out.ctypes.data + 8 * sl[1].start, row),
            "grad": (out.ctypes.data + 8 * sl[3].start, row),
            "c": (out.ctypes.data + 8 * sl[4].start, row),
            "jac_c": (out.ctypes.data + 8 * sl[5].start, row),
            "hessians": (_address(convexifier.out), layout.dims.n_y**2),
            "gap": (_address(self.gap), N_STATE),
            "w": (_address(self.w), 0),
            "state": (_address(self.state), 0),
            "lbc": (_address(self.lbc), 0),
            "ubc": (_address(self.ubc), 0),
            "lbw": (_address(backend._lbw), 0),
            "ubw": (_address(backend._ubw), 0),
        }
        in_pointers = (ctypes.c_void_p * len(INPUTS))(*(inputs[name][0] for name in INPUTS))
        in_strides = (ctypes.c_int * len(INPUTS))(*(inputs[name][1] for name in INPUTS))
        native: NativeSolve = solver.native()
        step, lam = np.empty(layout.n_w), np.empty(layout.n_rows)

        def calls(stage_calls) -> _StageCallsC:  # noqa: ANN001 - hpipm's _StageCalls
            count, functions, stages, data = stage_calls.c_arrays()
            return _StageCallsC(count.value, _address(functions), _address(stages), _address(data))

        sol = solver.solution
        workspace = Workspace(
            _address(assembly._dims), *(pointer_value(p) for p in assembly._index_pointers),
            _address(in_pointers), _address(in_strides), _address(assembly._out),
            _address(assembly._lbx), _address(assembly._ubx),
            len(convexifier.coupled), len(convexifier.separate),
            _address(convexifier.coupled), _address(convexifier.separate), convexifier.blocks.floor,
            _address(convexifier.out), _address(convexifier.work), _address(convexifier.flags),
            calls(native.set_calls), calls(native.get_calls),
            native.qp, native.sol, native.arg, native.ws, native.solve, native.get_status, native.get_iter,
            -1, 0,
            *(_address(sol[name]) for name in SOLUTION), _address(reduced.dropped_step),
            _address(step), _address(lam),
        )  # fmt: skip
        assert len(OUTPUTS) + 1 == len(assembly._out)
        reduced.compiled_step = bound = _Bound(workspace, step, lam, [in_pointers, in_strides, native])
        return bound


def pointer_value(pointer: ctypes._Pointer) -> int:
    """The address a ctypes pointer holds."""
    return ctypes.cast(pointer, ctypes.c_void_p).value or 0
