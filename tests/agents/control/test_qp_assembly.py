"""The direct QP back end's compiled assembly, convexification and solution extraction
(``agents.control.qp_assembly``) against their numpy forms: on fixed OCP instances, with and
without the empty slots left out, every array HPIPM is handed is the same to the bit, and so are
the convexified Hessians, the step HPIPM takes and its multipliers, and a short closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.control import qp_assembly
from agents.control.controller import usable_input, usable_input_limit
from agents.control.numerics import plan_is_plausible, plausibility_limits
from agents.control.qp_hpipm import HpipmQp
from agents.control.qp_workspaces import ReducedQp
from agents.control.rti import RtiController
from agents.control.stage import stage_parameters
from agents.vehicle.model import N_STATE, VehicleModel
from swarm.mission import ControllerSpec, SolverOptions
from tests.support.ocp import DT, INSTANCES, N_SLOTS

pytestmark = pytest.mark.skipif(
    qp_assembly.assembly_library() is None, reason="no C compiler: the numpy assembly is the only one"
)


@pytest.fixture(autouse=True)
def solution_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The converged first solves to a folder of the test's own."""
    from agents.control import solution_cache

    monkeypatch.setattr(solution_cache, "cache_dir", lambda: tmp_path / "solutions")


def _poison(reduced: ReducedQp) -> None:
    """NaN into every entry a fill writes, so that one it leaves out shows."""
    solver = reduced.solver
    terminal = ("Q", "q")  # their last block, ξ_N's floor and zero gradient, is set once
    for key, array in solver.data.items():
        if key in terminal:
            array[:-1] = np.nan
        elif key != "lbu_mask":  # every input's lower bound is finite: set once, to ones
            array[:] = np.nan
    for array in (*solver.lbx, *solver.ubx, reduced.dropped_step):
        array[:] = np.nan


def _filled(controller: RtiController, compiled: bool, name: str, disturbed: bool) -> dict[str, np.ndarray]:
    """Every array of the workspace ``controller``'s QP of instance ``name`` is written into,
    through the compiled or the numpy assembly (NaN beforehand, so nothing left over passes)."""
    parameters = INSTANCES[name]()
    w, lam = controller._w.copy(), controller._lam.copy()
    w[:N_STATE] = parameters.state
    if disturbed:  # an iterate away from the converged one: bounds active, slacks off rest
        rng = np.random.default_rng(7)
        w = w + 0.05 * rng.standard_normal(w.shape)
        lam = lam + 0.5 * rng.standard_normal(lam.shape)
    backend = controller.qp
    assert isinstance(backend, HpipmQp)
    controller.iteration = None  # the assembly on its own (the two-call iteration's test is below)
    backend._library = qp_assembly.assembly_library() if compiled else None
    reduced = backend.workspaces.get(*controller.ocp.constraint_bounds(parameters))
    solver = reduced.solver
    _poison(reduced)
    controller.fill_qp(w, lam, parameters, stage_parameters(parameters, N_SLOTS))
    arrays = {f"data.{key}": value.copy() for key, value in solver.data.items()}
    arrays |= {f"lbx[{k}]": value.copy() for k, value in enumerate(solver.lbx)}
    arrays |= {f"ubx[{k}]": value.copy() for k, value in enumerate(solver.ubx)}
    arrays["dropped_step"] = reduced.dropped_step.copy()
    return arrays


@pytest.mark.parametrize("drop", [False, True])
def test_compiled_assembly_hands_hpipm_the_same_qp_to_the_bit(model: VehicleModel, drop: bool) -> None:
    """Every fixed instance, at the iterate a step reached and at one disturbed from it."""
    spec = ControllerSpec(solver="rti", solver_options=SolverOptions(qp_drop_empty_slots=drop))
    controller = RtiController(model, spec, DT, N_SLOTS)
    dropped = 0
    for name in INSTANCES:
        earlier = INSTANCES[name]()
        earlier.state = earlier.state - np.array([0.3, 0.2, -0.1] + [0.0] * 9)
        controller.make_step(earlier)
        for disturbed in (False, True):
            by_numpy = _filled(controller, compiled=False, name=name, disturbed=disturbed)
            by_c = _filled(controller, compiled=True, name=name, disturbed=disturbed)
            assert by_c.keys() == by_numpy.keys()
            for key in by_numpy:
                assert not np.isnan(by_numpy[key]).any(), (name, key)  # every entry written
                np.testing.assert_array_equal(by_c[key], by_numpy[key], err_msg=f"{name}: {key}")
            dropped += by_c["dropped_step"].size
    assert (dropped > 0) == drop  # the instances leave slots empty


def _numpy_path(controller: RtiController) -> None:
    controller.iteration = None
    controller.qp._library = None


def _compiled_pieces(controller: RtiController) -> None:
    controller.iteration = None  # the assembly, convexification and extraction each from Python


PATHS = {"numpy": _numpy_path, "compiled pieces": _compiled_pieces, "two calls": lambda controller: None}
"""The ways a controller can fill and solve its QP, all the same to the bit."""


def test_closed_loop_is_the_same_to_the_bit(model: VehicleModel) -> None:
    """Twenty real-time iterations from the same start, each path its own controller: the same
    inputs, plans, multipliers and QP iterations to the bit."""
    name = next(iter(INSTANCES))
    plans = {}
    for path, setup in PATHS.items():
        controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
        assert controller.iteration is not None  # compiled stage derivatives and helper: the default
        setup(controller)
        parameters = INSTANCES[name]()
        taus, iterations = [], []
        for _ in range(20):
            step = controller.make_step(parameters)
            taus.append(step.tau.copy())
            iterations.append(step.iterations)
            parameters.state = parameters.state + 0.02 * np.r_[1.0, 0.5, -0.2, np.zeros(9)]
        plans[path] = (np.array(taus), controller._w.copy(), controller._lam.copy(), iterations)
    for path in PATHS:
        for reached, expected in zip(plans[path], plans["numpy"], strict=True):
            np.testing.assert_array_equal(reached, expected, err_msg=path)


@pytest.mark.parametrize("drop", [False, True])
def test_two_call_iteration_hands_hpipm_the_same_qp_to_the_bit(model: VehicleModel, drop: bool) -> None:
    """Every fixed instance, at a converged and at a disturbed iterate: the QP the two calls
    assemble and the step and multipliers they read back equal the numpy path's."""
    spec = ControllerSpec(solver="rti", solver_options=SolverOptions(qp_drop_empty_slots=drop))
    controller = RtiController(model, spec, DT, N_SLOTS)
    iteration, backend = controller.iteration, controller.qp
    assert iteration is not None
    library = backend._library
    rng = np.random.default_rng(3)
    for name in INSTANCES:
        parameters = INSTANCES[name]()
        controller.make_step(parameters)
        for disturbed in (False, True):
            w, lam = controller._w.copy(), controller._lam.copy()
            w[:N_STATE] = parameters.state
            if disturbed:
                w, lam = w + 0.05 * rng.standard_normal(w.shape), lam + 0.5 * rng.standard_normal(lam.shape)
            q = stage_parameters(parameters, N_SLOTS)
            written = {}
            for path in ("two calls", "numpy"):
                controller.iteration, backend._library = (
                    (iteration, library) if path == "two calls" else (None, None)
                )
                controller.fill_qp(w, lam, parameters, q)
                result = controller.solve_qp()
                reduced = backend.current
                written[path] = [
                    *(a.copy() for a in reduced.solver.data.values()),
                    *(a.copy() for a in (*reduced.solver.lbx, *reduced.solver.ubx, reduced.dropped_step)),
                    *(result.values[key] for key in ("x", "lam_a", "lam_x")),
                    np.array([result.solved, result.iterations]),
                ]
                _poison(reduced)
            for by_c, by_numpy in zip(written["two calls"], written["numpy"], strict=True):
                np.testing.assert_array_equal(by_c, by_numpy, err_msg=f"{name}, disturbed={disturbed}")
    controller.iteration, backend._library = iteration, library


def test_compiled_test_of_a_step_is_the_controllers_own(model: VehicleModel) -> None:
    """``rti_accept`` against ``RtiController``'s Python test (finite multipliers,
    ``plan_is_plausible``, ``usable_input``) on steps made to sit on each side of each bound:
    the same verdict, and the same stepped plan to the bit."""
    import ctypes

    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    iteration = controller.iteration
    assert iteration is not None
    parameters = INSTANCES["obstacle ahead"]()
    controller.make_step(parameters)
    q = stage_parameters(parameters, N_SLOTS)
    controller.fill_qp(controller._w.copy(), controller._lam.copy(), parameters, q)
    qp = controller.solve_qp()
    _, bound = iteration._current
    layout, spec = controller.layout, controller.spec
    attitude, rate = plausibility_limits(spec)
    limit = usable_input_limit(spec)
    w0, step0, lam0 = iteration.w.copy(), qp.values["x"], qp.values["lam_a"]
    rng = np.random.default_rng(11)
    last = layout.horizon  # ξ_N: the terminal state, after the last stage

    def case(stage: int, column: int, value: float) -> tuple[np.ndarray, np.ndarray]:
        """The step that puts entry ``column`` of stage ``stage``'s y (ξ_N's, for N) at
        ``value`` (to rounding) in the stepped plan."""
        step = step0.copy()
        offset = stage * layout.dims.n_y + column
        step[offset] = value - w0[offset] if np.isfinite(value) else value
        return step, lam0

    cases = [(step0, lam0)]
    for row in (1, 7, last):
        for column, bound_value in ((3, attitude), (4, attitude), (9, rate), (11, rate)):
            for value in (bound_value, np.nextafter(bound_value, np.inf), -np.nextafter(bound_value, np.inf)):
                cases.append(case(row, column, value))
        cases.append(case(row, 0, np.nan))
        cases.append(case(row, 6, np.inf))
    for axis in (0, 5):
        for value in (limit[axis], np.nextafter(limit[axis], np.inf), -limit[axis], np.nan):
            cases.append(case(0, N_STATE + axis, value))
    bad_lam = lam0.copy()
    bad_lam[int(rng.integers(len(bad_lam)))] = np.inf
    cases.append((step0, bad_lam))
    verdicts = []
    for step, lam in cases:
        bound.step[:], bound.lam[:] = step, lam
        iteration._library.rti_accept(ctypes.byref(iteration._acceptance), ctypes.byref(bound.workspace))
        stepped = w0 + step
        expected = bool(
            np.isfinite(lam).all()
            and plan_is_plausible(layout.states(stepped), spec)
            and usable_input(layout.inputs(stepped)[0], spec)
        )
        assert bool(iteration._acceptance.accepted) == expected
        np.testing.assert_array_equal(iteration.stepped, stepped)
        verdicts.append(expected)
    assert verdicts[0] and sum(verdicts) >= 10 and len(verdicts) - sum(verdicts) >= 20


def test_two_call_iteration_needs_compiled_stage_derivatives(model: VehicleModel) -> None:
    """With the stage derivatives on CasADi's virtual machine, the QP is filled in Python."""
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS, compile_stages=False)
    assert controller.iteration is None


def test_assembly_refuses_arrays_it_cannot_write(model: VehicleModel) -> None:
    library = qp_assembly.assembly_library()
    dims = {key: 1 for key in ("n", "n_y", "nx", "n_c", "n_cols", "n_rows", "n_dropped", "n_box")}
    index = {key: np.zeros(1, dtype=int) for key in ("columns", "rows", "dropped", "box")}
    data = {name: np.zeros((1, 1)) for name in qp_assembly.OUTPUTS}
    data["A"] = np.zeros((2, 2)).T  # not C-contiguous
    boxes = [np.zeros(1)], [np.zeros(1)]
    with pytest.raises(ValueError, match="A must be C-contiguous"):
        qp_assembly.CompiledAssembly(library, dims, index, data, *boxes, np.zeros((1, 1)), {})


def test_without_a_compiler_the_qp_is_assembled_in_numpy(
    model: VehicleModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    from agents.compiled import codegen

    def no_compiler(*_: object, **__: object) -> None:
        raise codegen.CompilationError("no C compiler found (set CC, or install gcc)")

    monkeypatch.setattr(codegen, "compiled_source", no_compiler)
    qp_assembly.assembly_library.cache_clear()
    try:
        assert qp_assembly.assembly_library() is None
        controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
        assert controller.qp._library is None
        parameters = next(iter(INSTANCES.values()))()
        controller.make_step(parameters)  # the converged first solve
        step = controller.make_step(parameters)  # a real-time iteration: a QP assembled in numpy
        assert step.status == "success" and np.isfinite(step.tau).all()
    finally:
        qp_assembly.assembly_library.cache_clear()


def test_random_qp_data_are_assembled_the_same_to_the_bit(model: VehicleModel) -> None:
    """Random stage data (strided views like the stage function's output, bounds with and
    without infinities, gradients that push the dropped columns' steps onto their bounds): the
    compiled and the numpy assembly write the same arrays."""
    from agents.control.qp import StageQp

    spec = ControllerSpec(solver="rti", solver_options=SolverOptions(qp_drop_empty_slots=True))
    controller = RtiController(model, spec, DT, N_SLOTS)
    layout, dims = controller.layout, controller.layout.dims
    n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
    parameters = next(p() for p in INSTANCES.values() if (p().sphere_active < 0.5).any())
    lbc, ubc = controller.ocp.constraint_bounds(parameters)
    rng = np.random.default_rng(11)
    for trial in range(5):
        wide = rng.standard_normal((n, 12 * n_y + n_c * n_y + 7))  # views with a row stride
        hessians = rng.standard_normal((n, n_y, n_y))
        qp = StageQp(
            w=rng.uniform(-1.0, 2.0, layout.n_w),
            state=rng.standard_normal(N_STATE),
            jac_next=wide[:, 3 : 3 + 12 * n_y],
            grad=100.0 * rng.standard_normal((n, n_y)),
            c=rng.standard_normal((n, n_c)),
            jac_c=wide[:, 3 + 12 * n_y : 3 + 12 * n_y + n_c * n_y],
            hessians=hessians + hessians.transpose(0, 2, 1),
            gap=rng.standard_normal((n, N_STATE)),
            lbc=np.where(np.isfinite(lbc), lbc + rng.standard_normal(n_c), lbc),
            ubc=np.where(np.isfinite(ubc), ubc + rng.standard_normal(n_c), ubc),
        )
        written = {}
        for compiled in (False, True):
            backend = controller.qp
            backend._library = qp_assembly.assembly_library() if compiled else None
            if backend.current is not None:
                _poison(backend.current)
            backend.fill(qp)
            reduced = backend.current
            solver = reduced.solver
            written[compiled] = [
                *(a.copy() for a in solver.data.values()),
                *(a.copy() for a in (*solver.lbx, *solver.ubx)),
                reduced.dropped_step.copy(),
            ]
        assert len(reduced.dropped) > 0
        lower = qp.w[: n * n_y].reshape(n, n_y)[:, reduced.dropped]
        assert np.isclose(written[True][-1], -lower).any(), trial  # a step clipped to s_h ≥ 0
        for by_c, by_numpy in zip(written[True], written[False], strict=True):
            np.testing.assert_array_equal(by_c, by_numpy)


def test_compiled_convexification_is_numpys_to_the_bit() -> None:
    """Definite and indefinite blocks, with decoupled variables, in a strided view as the stage
    function gives them: the same convexified blocks as ``BlockConvexifier``; a NaN block is
    refused by both alike (the step catches it)."""
    from agents.control.numerics import BlockConvexifier

    rng = np.random.default_rng(5)
    n, n_y = 12, 9
    pattern = np.ones((n_y, n_y), dtype=bool)
    separate = [2, 7]
    pattern[separate], pattern[:, separate] = False, False
    pattern[separate, separate] = True
    blocks = np.zeros((n, n_y, n_y))
    for k in range(n):
        m = rng.standard_normal((n_y, n_y))
        blocks[k] = m @ m.T + (0.5 if k % 3 else -2.0) * np.eye(n_y)  # every third indefinite
    blocks[:, separate, separate] = rng.uniform(-1.0, 1.0, (n, len(separate)))  # some below the floor
    blocks *= pattern
    wide = np.zeros((n, n_y * n_y + 5))
    wide[:, 2 : 2 + n_y * n_y] = blocks.reshape(n, -1)
    strided = wide[:, 2 : 2 + n_y * n_y].reshape(n, n_y, n_y)
    numpy_form = BlockConvexifier(pattern, 1e-3)
    by_numpy = numpy_form(blocks.copy())
    compiled = qp_assembly.CompiledConvexifier(qp_assembly.assembly_library(), numpy_form, n, n_y)
    for _ in range(2):  # the second call overwrites the first's output
        np.testing.assert_array_equal(compiled(strided), by_numpy)
    assert compiled.flags.tolist() == [int(k % 3 == 0) for k in range(n)]  # only those decomposed
    assert (by_numpy[:, separate, separate] >= 1e-3).all()
    assert np.linalg.eigvalsh(by_numpy[np.arange(n) % 3 == 0]).min() >= 1e-3 * (1 - 1e-9)
    blocks[4, 0, 0] = np.nan
    for convexifier in (numpy_form, compiled):
        with pytest.raises(np.linalg.LinAlgError):
            convexifier(blocks.copy())


def test_compiled_extraction_is_numpys_to_the_bit(model: VehicleModel) -> None:
    """HPIPM's solution of a fixed instance, with empty slots left out, read back in C and in
    numpy: the same step and multipliers."""
    spec = ControllerSpec(solver="rti", solver_options=SolverOptions(qp_drop_empty_slots=True))
    controller = RtiController(model, spec, DT, N_SLOTS)
    parameters = next(p() for p in INSTANCES.values() if (p().sphere_active < 0.5).any())
    controller.make_step(parameters)
    controller.iteration = None  # the extraction on its own
    backend = controller.qp
    results = {}
    for compiled in (True, False):
        backend._library = qp_assembly.assembly_library() if compiled else None
        controller.fill_qp(controller._w, controller._lam, parameters, stage_parameters(parameters, N_SLOTS))
        results[compiled] = backend.solve()
    assert len(backend.current.dropped) > 0 and results[True].solved
    for key in ("x", "lam_a", "lam_x"):
        np.testing.assert_array_equal(results[True].values[key], results[False].values[key])


def test_a_stage_library_the_iteration_cannot_use_leaves_the_python_path(
    model: VehicleModel, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A stage library whose integer width the C helper does not expect: said, and the step is
    still taken (filled and solved from Python)."""
    from agents.control import rti_compiled

    monkeypatch.setattr(rti_compiled, "CASADI_INT_BYTES", 4)  # "casadi_int is not long long"
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    assert controller.iteration is None
    assert "filled and solved from Python" in caplog.text and "long long" in caplog.text
    parameters = next(iter(INSTANCES.values()))()
    controller.make_step(parameters)
    step = controller.make_step(parameters)
    assert step.status == "success" and np.isfinite(step.tau).all()
