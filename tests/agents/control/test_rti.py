"""The fast solver path (``agents.control.rti`` and the modules it is built of) against the
paper-faithful baseline.

On fixed OCP instances, both paths must find the same optimum: the stage-wise NLP's converged
solve, and the real-time iteration's QP steps repeated to convergence (which only reach the
baseline's optimum if the stage derivatives, the multipliers' signs, the convexified Hessian and
the QP's structure are all right). Then a closed loop: the fast path keeps a vehicle out of an
obstacle on its path, with no fallback. No timing is asserted here; ``swarm bench`` measures speed.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from agents.compiled import blasfeo, codegen
from agents.control import first_solve, numerics, qp_workspaces
from agents.control import solution_cache as solution_cache_module
from agents.control.numerics import BlockConvexifier, convexify
from agents.control.ocp import build_stage_functions
from agents.control.qp_hpipm import HpipmQp
from agents.control.rti import RtiController
from agents.control.stage import build_stage_problem, stage_hessian_pattern, stage_parameters
from agents.control.stage_layout import StageWiseLayout
from agents.vehicle.model import N_STATE, VehicleModel
from swarm.mission import ControllerSpec, SolverOptions
from tests.support.closed_loop import OBSTACLE, OBSTACLE_RADIUS, fly, head_on_mission
from tests.support.ocp import (
    DT,
    HORIZON,
    INSTANCES,
    N_SLOTS,
    baseline_plan,
    cruise_target,
    instance,
    rest,
    solve_one_qp,
)
from tests.support.repo import MISSION_FILES, PAPER, REPO_ROOT


@pytest.fixture(autouse=True)
def solution_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Each test's converged first solves go to a folder of its own, empty at its start: the
    tests here check IPOPT's solve, not one kept by an earlier run."""
    folder = tmp_path / "solutions"
    monkeypatch.setattr(solution_cache_module, "cache_dir", lambda: folder)
    return folder


@pytest.mark.parametrize("name", list(INSTANCES))
def test_converged_solve_matches_baseline_optimum(model: VehicleModel, name: str) -> None:
    spec = ControllerSpec(solver="rti")
    parameters = INSTANCES[name]()
    reference, status = baseline_plan(model, spec, parameters)
    assert status == "Solve_Succeeded"
    step = RtiController(model, spec, DT, N_SLOTS).make_step(parameters)
    assert not step.fallback and step.status == "initial:Solve_Succeeded"
    np.testing.assert_allclose(step.planned_inputs, reference, atol=2e-3 * 50)
    assert np.abs(step.planned_inputs[0] - reference[0]).max() < 0.05


def test_first_solve_is_kept_and_taken_back_to_the_bit(model: VehicleModel, solution_cache: Path) -> None:
    """A converged first solve is stored under a key of everything it is computed from; the same
    solve asked for again is taken from there, and it is what IPOPT returns; another problem, or
    a damaged file, is solved."""
    parameters = INSTANCES["obstacle ahead"]()
    spec = ControllerSpec(solver="rti")
    solved = RtiController(model, spec, DT, N_SLOTS)
    solved.prepare(parameters)
    assert not solved.first_solve_cached
    w, lam = solved._w.copy(), solved._lam.copy()
    (stored,) = solution_cache.glob(f"{first_solve.FIRST_SOLVE}_*.npz")

    again = RtiController(model, spec, DT, N_SLOTS)
    again.prepare(parameters)
    assert again.first_solve_cached
    assert np.array_equal(again._w, w) and np.array_equal(again._lam, lam)
    first, second = solved.make_step(parameters), again.make_step(parameters)
    assert np.array_equal(first.planned_inputs, second.planned_inputs) and not first.fallback

    no_reuse = ControllerSpec(solver="rti", solver_options=SolverOptions(reuse_first_solve=False))
    fresh = RtiController(model, no_reuse, DT, N_SLOTS)
    fresh.prepare(parameters)
    assert not fresh.first_solve_cached
    assert np.array_equal(fresh._w, w) and np.array_equal(fresh._lam, lam)

    other = RtiController(model, spec, DT, N_SLOTS)
    other.prepare(INSTANCES["leader cruising"]())
    assert not other.first_solve_cached
    assert len(list(solution_cache.glob(f"{first_solve.FIRST_SOLVE}_*.npz"))) == 2

    stored.write_bytes(b"not an npz file")
    damaged = RtiController(model, spec, DT, N_SLOTS)
    damaged.prepare(parameters)
    assert not damaged.first_solve_cached and np.array_equal(damaged._w, w)
    mended = RtiController(model, spec, DT, N_SLOTS)
    mended.prepare(parameters)
    assert mended.first_solve_cached and np.array_equal(mended._w, w)


@pytest.mark.parametrize("name", list(INSTANCES))
def test_iterated_qp_steps_reach_baseline_optimum(model: VehicleModel, name: str) -> None:
    """The first iterate is the converged plan of an instance 0.3 s earlier, from another state;
    twenty QP steps at the instance itself must land on the baseline's optimum of it."""
    spec = ControllerSpec(solver="rti", solver_options=SolverOptions(sqp_iterations=20))
    parameters = INSTANCES[name]()
    earlier = INSTANCES[name]()
    earlier.state = parameters.state - np.array([0.3, 0.2, -0.1] + [0.0] * 9)
    earlier.target = cruise_target(-0.3)
    controller = RtiController(model, spec, DT, N_SLOTS)
    controller.make_step(earlier)
    step = controller.make_step(parameters)
    assert not step.fallback, step.status
    reference, status = baseline_plan(model, spec, parameters)
    assert status == "Solve_Succeeded"
    assert np.abs(step.planned_inputs - reference).max() < 0.1
    assert np.abs(step.planned_inputs[0] - reference[0]).max() < 0.05


def test_first_solve_derivatives_equal_casadis_own(model: VehicleModel) -> None:
    """IPOPT's gradient, constraint Jacobian and Hessian of the Lagrangian for the first solve
    come from the compiled stage derivatives; at an arbitrary point, multipliers and objective
    factor (zero included) they equal the ones CasADi derives from the same NLP itself."""
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    parameters = INSTANCES["obstacle ahead"]()
    controller.make_step(parameters)
    ours = controller.first_solve.derivatives()
    reference = controller.first_solve.build_solver(own_derivatives=False)  # CasADi's own, for reference
    rng = np.random.default_rng(4)
    w = controller._w + 0.01 * rng.standard_normal(controller.layout.n_w)
    lam = controller._lam + 0.1 * rng.standard_normal(controller.layout.n_rows)
    p = np.concatenate([stage_parameters(parameters, N_SLOTS).ravel(), controller.settings])

    def dense(values: object) -> np.ndarray:
        return np.array(ca.DM(values))

    for name, theirs in (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g")):
        for mine, expected in zip(ours[name](w, p), reference.get_function(theirs)(w, p), strict=True):
            expected = dense(expected)
            np.testing.assert_allclose(dense(mine), expected, atol=1e-9 * max(1.0, np.abs(expected).max()))
    for sigma in (1.0, 0.3, 0.0):
        expected = dense(reference.get_function("nlp_hess_l")(w, p, sigma, lam))
        mine = dense(ours["hess_lag"](w, p, sigma, lam))
        np.testing.assert_allclose(mine, expected, atol=1e-9 * max(1.0, np.abs(expected).max()))


def test_more_qps_where_the_problem_changed_under_the_plan(model: VehicleModel, monkeypatch) -> None:
    """One QP a step while the target moves on as planned; ``sqp_iterations_on_change`` QPs where
    it jumps (a formation switch) and where a CBF sphere comes on."""
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    solved = []
    solve_qp = controller.solve_qp
    monkeypatch.setattr(controller, "solve_qp", lambda: solved.append(1) or solve_qp())
    state = rest(-1.0, 0.5, 2.5)
    controller.make_step(instance(0.0, state))  # the converged first solve: no QP
    qps = []
    for t0, lateral_m, obstacle in ((0.1, 0.0, None), (0.2, 2.0, None), (0.3, 2.0, (3.0, 2.5, 2.5))):
        parameters = instance(t0, state, obstacle=obstacle)
        parameters.target[:, 1] += lateral_m
        before = len(solved)
        step = controller.make_step(parameters)
        assert not step.fallback, step.status
        qps.append(len(solved) - before)
    on_change = controller.spec.solver_options.sqp_iterations_on_change
    assert on_change > 1
    assert qps == [1, on_change, on_change]


@pytest.mark.parametrize("name", list(INSTANCES))
def test_direct_hpipm_solves_the_same_qp_as_casadis_conic(model: VehicleModel, name: str) -> None:
    """One QP, built at the same iterate, solved by HPIPM through CasADi's conic and directly:
    the same step and the same multipliers (CasADi's sign convention), at tight tolerances."""
    results = {}
    for interface in ("casadi", "direct"):
        controller, results[interface] = solve_one_qp(model, name, qp_interface=interface)
        assert isinstance(controller.qp, HpipmQp) == (interface == "direct")
    via_casadi, ok_casadi, _, _ = results["casadi"][:4]
    direct, ok_direct, status, _ = results["direct"][:4]
    assert ok_casadi and ok_direct, status
    step_scale = max(1.0, np.abs(via_casadi["x"]).max())
    np.testing.assert_allclose(direct["x"], via_casadi["x"], atol=1e-5 * step_scale)
    scale = max(1.0, np.abs(via_casadi["lam_a"]).max())
    np.testing.assert_allclose(direct["lam_a"], via_casadi["lam_a"], atol=1e-4 * scale)


@pytest.mark.parametrize("name", list(INSTANCES))
def test_qp_without_the_empty_slots_takes_the_same_step(model: VehicleModel, name: str) -> None:
    """The direct QP with the empty CBF slots' rows and slacks (and an unused range row) left
    out, against the whole QP: narrower, and the same step and multipliers, the empty slots'
    slacks (started away from their optimum) included."""
    results, widths = {}, {}
    for drop in (False, True):
        controller, results[drop] = solve_one_qp(model, name, empty_slack=0.4, qp_drop_empty_slots=drop)
        reduced = controller.qp.current
        assert reduced is not None
        widths[drop] = (reduced.solver.dims.nu, reduced.solver.dims.ng)
    dims = controller.layout.dims
    parameters = INSTANCES[name]()
    empty = int(np.sum(parameters.sphere_active < 0.5))
    unused_range = int(parameters.range_active < 0.5)
    assert widths[False] == (dims.n_z, dims.n_c)
    assert widths[True] == (dims.n_z - empty, dims.n_c - empty - unused_range)
    (whole, ok_whole, _, _), (narrow, ok_narrow, status, _) = results[False][:4], results[True][:4]
    assert ok_whole and ok_narrow, status
    np.testing.assert_allclose(narrow["x"], whole["x"], atol=1e-5 * max(1.0, np.abs(whole["x"]).max()))
    scale = max(1.0, np.abs(whole["lam_a"]).max())
    np.testing.assert_allclose(narrow["lam_a"], whole["lam_a"], atol=1e-4 * scale)


def test_qp_workspaces_are_kept_to_their_bound(model: VehicleModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """One workspace per set of slots in use, the least recently used given up beyond
    ``QP_WORKSPACES`` and set up again when that set comes back."""
    monkeypatch.setattr(qp_workspaces, "QP_WORKSPACES", 2)
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    kept, bounds = controller.qp.workspaces, controller.ocp.constraint_bounds
    workspaces = {}
    for name in INSTANCES:
        workspaces[name] = kept.get(*bounds(INSTANCES[name]()))
    assert len({id(w.solver) for w in workspaces.values()}) == 3  # three different sets in use
    assert len(kept) == 2
    first = next(iter(INSTANCES))
    again = kept.get(*bounds(INSTANCES[first]()))
    assert again is not workspaces[first]  # it had been given up
    np.testing.assert_array_equal(again.columns, workspaces[first].columns)
    last = list(INSTANCES)[-1]
    assert kept.get(*bounds(INSTANCES[last]())) is workspaces[last]
    assert len(kept) == 2


QP_SOLUTION_SCRIPT = """
import json, sys
from agents.compiled import blasfeo
from agents.vehicle.model import VehicleModel
from tests.support.ocp import solve_one_qp
_, qp = solve_one_qp(VehicleModel(), "obstacle ahead")
result, ok = qp.values, qp.solved
json.dump({"blasfeo": blasfeo.load().name, "optimized": blasfeo.load().library is not None,
           "ok": ok, "x": result["x"].tolist(), "lam_a": result["lam_a"].tolist()}, sys.stdout)
"""


@pytest.mark.skipif(
    blasfeo.load().library is None, reason=f"no optimized BLASFEO here: {blasfeo.load().reason}"
)
@pytest.mark.parametrize("name", list(INSTANCES))
def test_stage_calls_from_c_hand_hpipm_the_same_qp_as_from_python(
    model: VehicleModel, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """HPIPM's setters and getters called from the compiled helper (``agents.control.hpipm``,
    ``STAGE_CALLS_SOURCE``) and one ctypes call each: the same solution to the bit."""
    controller, batched = solve_one_qp(model, name, two_calls=False)
    solver = controller.qp.current.solver
    assert solver._set_calls.batched and solver._get_calls.batched
    monkeypatch.setattr(solver._set_calls, "batched", False)
    monkeypatch.setattr(solver._get_calls, "batched", False)
    for key in solver.solution:
        solver.solution[key][:] = np.nan
    one_by_one = controller.solve_qp()
    assert batched[1] and one_by_one[1] and batched[3] == one_by_one[3]
    for key in ("x", "lam_a"):
        np.testing.assert_array_equal(one_by_one[0][key], batched[0][key])


def test_stage_calls_without_a_compiler_go_one_by_one(
    monkeypatch: pytest.MonkeyPatch, compile_cache: Path
) -> None:
    from agents.control import hpipm

    monkeypatch.setattr(codegen, "compiler", lambda: None)
    hpipm._stage_calls_library.cache_clear()
    try:
        assert hpipm._stage_calls_library() is None
        calls: list[tuple[int, object, object]] = []
        stage_calls = hpipm._StageCalls(
            [(lambda k, a, b: calls.append((k, a, b)), k, ctypes.c_void_p(k + 10)) for k in range(3)],
            data_first=False,
        )
        assert not stage_calls.batched
        shared = ctypes.c_void_p(99)
        stage_calls(shared)
        assert [(k, a.value, b.value) for k, a, b in calls] == [(k, 99, k + 10) for k in range(3)]
    finally:
        hpipm._stage_calls_library.cache_clear()  # later callers look again, with a compiler


def test_optimized_blasfeo_solves_the_same_qp_as_casadis_generic_build() -> None:
    """The same QP solved in two processes, one on CasADi's generic BLASFEO and one on the
    optimized build loaded under CasADi's HPIPM (``agents.compiled.blasfeo``): the same step and
    multipliers, to round-off."""
    solutions = {}
    for choice in (blasfeo.GENERIC, ""):
        env = {**os.environ, blasfeo.ENVIRONMENT_VARIABLE: choice}
        done = subprocess.run(
            [sys.executable, "-c", QP_SOLUTION_SCRIPT],
            env=env,
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
        solutions[choice] = json.loads(done.stdout)
    generic, optimized = solutions[blasfeo.GENERIC], solutions[""]
    assert not generic["optimized"] and optimized["optimized"], optimized["blasfeo"]
    assert generic["ok"] and optimized["ok"]
    x = np.asarray(generic["x"])
    np.testing.assert_allclose(optimized["x"], x, atol=1e-7 * max(1.0, np.abs(x).max()))
    lam = np.asarray(generic["lam_a"])
    np.testing.assert_allclose(optimized["lam_a"], lam, atol=1e-6 * max(1.0, np.abs(lam).max()))


@pytest.mark.parametrize("name", list(INSTANCES))
def test_qp_without_iterative_refinement_takes_the_same_step(model: VehicleModel, name: str) -> None:
    """HPIPM's corrector refinement (``qp_refinement_steps``) reaches its options, and leaving
    it out (the default) takes the step the preset's two refinements take."""
    results = {}
    for steps in (None, 0):
        controller, results[steps] = solve_one_qp(model, name, qp_refinement_steps=steps)
        assert controller.qp.solver.refinement_steps == (2 if steps is None else 0)
    (refined, ok_refined, _, _), (plain, ok_plain, status, _) = results[None][:4], results[0][:4]
    assert ok_refined and ok_plain, status
    np.testing.assert_allclose(plain["x"], refined["x"], atol=1e-5 * max(1.0, np.abs(refined["x"]).max()))


@pytest.mark.parametrize("name", list(INSTANCES))
def test_initial_barrier_reaches_hpipm_and_takes_the_same_step(model: VehicleModel, name: str) -> None:
    """HPIPM's initial barrier parameter (``qp_initial_barrier``) reaches its options (``null``:
    the ``balance`` preset's 10), and the QP it starts solves to the step the preset's does, at
    tight tolerances: it changes the path of the interior-point iterations, not their end."""
    results = {}
    for barrier in (None, 100.0):
        controller, results[barrier] = solve_one_qp(model, name, qp_initial_barrier=barrier)
        assert controller.qp.solver.initial_barrier == (10.0 if barrier is None else barrier)
    (preset, ok_preset, _, _), (raised, ok_raised, status, _) = results[None][:4], results[100.0][:4]
    assert ok_preset and ok_raised, status
    np.testing.assert_allclose(raised["x"], preset["x"], atol=1e-5 * max(1.0, np.abs(preset["x"]).max()))


def test_initial_barrier_must_be_positive() -> None:
    with pytest.raises(ValueError, match="greater than 0"):
        SolverOptions(qp_initial_barrier=0.0)
    assert SolverOptions(qp_initial_barrier=None).qp_initial_barrier is None


def test_refinement_steps_are_bounded() -> None:
    with pytest.raises(ValueError, match="greater than or equal to 0"):
        SolverOptions(qp_refinement_steps=-1)
    assert SolverOptions(qp_refinement_steps=None).qp_refinement_steps is None


def test_warm_start_needs_casadis_interface() -> None:
    with pytest.raises(ValueError, match="qp_interface: casadi"):
        SolverOptions(qp_warm_start=True)
    assert SolverOptions(qp_warm_start=True, qp_interface="casadi").qp_warm_start


def test_one_qp_step_moves_toward_the_optimum(model: VehicleModel) -> None:
    """A single real-time iteration from a shifted plan is closer to the optimum than the plan."""
    parameters = INSTANCES["obstacle ahead"]()
    earlier = INSTANCES["obstacle ahead"]()
    earlier.state = parameters.state - np.array([0.3, 0.0, 0.0] + [0.0] * 9)
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    controller.make_step(earlier)
    shifted = controller.layout.inputs(controller._w).copy()
    step = controller.make_step(parameters)
    reference, _ = baseline_plan(model, ControllerSpec(), parameters)
    assert np.abs(step.planned_inputs - reference).max() < np.abs(shifted - reference).max()


def test_a_diverged_plan_gives_a_fallback_and_a_sane_next_plan(model: VehicleModel) -> None:
    """A plan with a yaw rate far past its soft bound makes the stage data overflow and CasADi
    raise on a NaN bound, which must not end the vehicle's process: such a step takes the
    fallback, and the next plan is finite and plausible."""
    parameters = INSTANCES["obstacle ahead"]()
    controller = RtiController(model, ControllerSpec(solver="rti"), DT, N_SLOTS)
    controller.make_step(parameters)
    stages = controller.layout.stages(controller._w)
    stages[12:, 11] = 40.0  # [rad/s; body] yaw rate: RK4 at dt = 0.1 s diverges from here
    stages[14:, 7] = 1e12
    step = controller.make_step(parameters)
    assert np.isfinite(step.tau).all() and np.abs(step.tau).max() <= 50.0
    for _ in range(3):
        step = controller.make_step(parameters)
        assert np.isfinite(step.tau).all()
    states = controller.layout.states(controller._w)
    assert np.isfinite(states).all() and np.abs(states[:, 9:12]).max() <= 3.0
    assert not step.fallback, step.status


def test_fast_path_keeps_vehicle_out_of_obstacle() -> None:
    clearance, final_x, failures = fly(head_on_mission(solver="rti"))
    assert clearance >= 0.0, f"clearance {clearance:.3f} m"
    assert final_x > OBSTACLE[0] + OBSTACLE_RADIUS
    assert failures == 0


def test_convexify_floors_eigenvalues_and_keeps_definite_blocks() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 6, 6))
    blocks = a + a.transpose(0, 2, 1)
    out = convexify(blocks.copy(), 1e-3)
    assert np.linalg.eigvalsh(out).min() >= 1e-3 - 1e-9
    definite = np.einsum("kij,klj->kil", a, a) + np.eye(6)
    np.testing.assert_allclose(convexify(definite.copy(), 1e-3), definite, atol=1e-9)


def test_block_convexifier_equals_the_whole_block_floor(model: VehicleModel) -> None:
    """Decomposing only the coupled rows gives the same matrix as the whole block's floor, on
    random symmetric blocks with the stage Hessian's structure."""
    problem = build_stage_problem(build_stage_functions(model, ControllerSpec(solver="rti"), DT), 6)
    pattern = stage_hessian_pattern(problem)
    convexifier = BlockConvexifier(pattern, 1e-3)
    assert 0 < len(convexifier.separate) < len(pattern)
    rng = np.random.default_rng(3)
    blocks = rng.normal(size=(20, *pattern.shape)) * pattern
    blocks = 0.5 * (blocks + blocks.transpose(0, 2, 1))
    coupled = convexifier.coupled
    blocks[:10, coupled, coupled] += 50.0  # these coupled parts are definite already
    np.testing.assert_allclose(convexifier(blocks), convexify(blocks, 1e-3), atol=1e-9)


def test_not_definite_finds_the_same_blocks_batched_and_one_by_one(monkeypatch) -> None:
    rng = np.random.default_rng(5)
    blocks = rng.normal(size=(12, 8, 8))
    blocks = blocks @ blocks.transpose(0, 2, 1)
    blocks[[1, 4, 9]] -= 40.0 * np.eye(8)
    batched = numerics.not_definite(blocks)
    monkeypatch.setattr(numerics, "_batched_cholesky", None)
    assert numerics.not_definite(blocks) == batched == [1, 4, 9]


def test_stage_parameters_columns_follow_the_horizon() -> None:
    parameters = instance(0.0, rest(0.0), obstacle=(2.2, 0.3, 2.0))
    parameters.sphere_centres[0, :, 0] = np.arange(HORIZON + 1)
    q = stage_parameters(parameters, N_SLOTS)
    assert q.shape == (HORIZON, StageWiseLayout(HORIZON, N_SLOTS).dims.n_q)
    np.testing.assert_array_equal(q[:, :N_STATE], parameters.target[:-1])
    np.testing.assert_array_equal(q[:, N_STATE : 2 * N_STATE], parameters.target[1:])
    start = 2 * N_STATE + 3 + 3 + 2
    np.testing.assert_array_equal(q[:, start], np.arange(HORIZON))  # slot 0's centre x at stage k
    np.testing.assert_array_equal(q[:, start + 3 * N_SLOTS], np.arange(1, HORIZON + 1))  # … at k+1
    np.testing.assert_array_equal(
        q[:, 2 * N_STATE : 2 * N_STATE + 3], np.tile(parameters.current_ned, (HORIZON, 1))
    )
    np.testing.assert_array_equal(q[:, 2 * N_STATE + 3 : 2 * N_STATE + 6], parameters.leader_positions[1:])
    np.testing.assert_array_equal(
        q[:, start - 2 : start], [[parameters.range_active, parameters.range_m]] * HORIZON
    )
    radii = start + 6 * N_SLOTS
    np.testing.assert_array_equal(
        q[:, radii : radii + N_SLOTS], np.tile(parameters.sphere_radii, (HORIZON, 1))
    )
    np.testing.assert_array_equal(q[:, radii + N_SLOTS :], np.tile(parameters.sphere_active, (HORIZON, 1)))


def test_unknown_solver_is_rejected_with_the_choices() -> None:
    with pytest.raises(ValueError, match="baseline.*rti"):
        ControllerSpec(solver="fast")


def test_swarm_compile_fills_the_cache_once(compile_cache: Path) -> None:
    from typer.testing import CliRunner

    from swarm.cli import app

    runner = CliRunner()
    first = runner.invoke(app, ["compile", str(PAPER)])
    assert first.exit_code == 0, first.output
    assert "compiled" in first.output
    assert len(list(compile_cache.glob("auv_stage_qp_s6_*.so"))) == 1
    for name in (
        "bluerov2_rk4_acc10",
        "current_estimator_predict",
        "cbf_filter_barriers",
        "hpipm_stage_calls",
        "rti_qp_assembly",
    ):
        assert len(list(compile_cache.glob(f"{name}_*.so"))) == 1, name
    again = runner.invoke(app, ["compile", str(MISSION_FILES / "faults" / "link_outage.yaml")])
    assert again.exit_code == 0, again.output
    assert "already in" in " ".join(again.output.split())  # rich wraps long lines
    assert "qpOASES" not in first.output + again.output  # the QP library's banner stays out
    bad = runner.invoke(app, ["compile", str(MISSION_FILES / "nope.yaml")])
    assert bad.exit_code == 2


def test_a_fresh_iterate_keeps_station_where_a_refused_plan_cannot_be_rolled_out(model: VehicleModel) -> None:
    """A refused plan whose inputs spin the vehicle (implausible when rolled out) is replaced by
    station keeping, not by zero thrust: a positively buoyant vehicle would otherwise rise."""
    from agents.control.stage_ocp import StageWiseOcp

    spec = ControllerSpec(solver="rti")
    ocp = StageWiseOcp(model, spec, DT, N_SLOTS)
    parameters = instance(0.0, np.r_[0, 0, 2, np.zeros(9)])
    parameters.current_ned = np.zeros(3)
    spinning = ocp.rest_iterate(parameters)
    inputs = ocp.layout.inputs(spinning)
    inputs[:, 3:] = 10.0  # full moments about every axis for the whole horizon
    ocp.layout.stages(spinning)[:, N_STATE : N_STATE + 6] = inputs
    fresh = ocp.fresh_iterate(parameters, spinning)
    held = ocp.station_keeping_input(parameters)
    np.testing.assert_allclose(ocp.layout.inputs(fresh), np.tile(held, (HORIZON, 1)))
    assert held[2] > 0, "it pushes down against the net buoyancy (NED: +z is down)"
    states = ocp.layout.states(fresh)
    assert np.max(np.abs(states[:, 2] - 2.0)) < 1e-3, "and so stays at its depth"
    assert numerics.plan_is_plausible(states, spec)


@pytest.mark.parametrize("n_slots", [0, 3, 6])
def test_the_layouts_gathers_are_its_blocks(n_slots: int) -> None:
    """``StageWiseLayout``'s planned states and Algorithm 1's Shift, each one indexing call,
    against the blocks they are defined by (w = [y_0, …, y_{N−1}, ξ_N]; rows by stage)."""
    layout = StageWiseLayout(HORIZON, n_slots)
    n, n_y = HORIZON, layout.dims.n_y
    w = np.random.default_rng(n_slots).standard_normal(layout.n_w)
    stages, terminal = w[: n * n_y].reshape(n, n_y), w[n * n_y :]

    np.testing.assert_array_equal(layout.states(w), np.vstack((stages[:, :N_STATE], terminal)))
    last = stages[-1].copy()
    np.testing.assert_array_equal(
        layout.shift_stages(w, terminal_state=False), np.concatenate((stages[1:].ravel(), last, terminal))
    )
    last[:N_STATE] = terminal
    np.testing.assert_array_equal(
        layout.shift_stages(w, terminal_state=True), np.concatenate((stages[1:].ravel(), last, terminal))
    )
    rows = np.random.default_rng(1).standard_normal(layout.n_rows).reshape(n, -1)
    np.testing.assert_array_equal(layout.shift_rows(rows.ravel()), np.vstack((rows[1:], rows[-1:])).ravel())
    flat_rows = rows.ravel()
    assert not np.shares_memory(layout.states(w), w)
    assert not np.shares_memory(layout.shift_rows(flat_rows), flat_rows)


@pytest.mark.parametrize(("horizon", "n_slots"), [(20, 6), (20, 0), (7, 3), (1, 1)])
def test_stage_parameters_gathered_are_the_blocks_that_define_them(horizon: int, n_slots: int) -> None:
    """``stage_parameters`` (one gather from ``OcpParameters.flatten()``) against its block-by-block
    definition, to the bit; parameters of another size are refused, not misread."""
    from agents.control.ocp import OcpParameters
    from agents.control.stage import _stage_parameter_blocks

    rng = np.random.default_rng(horizon + n_slots)
    parameters = OcpParameters(
        state=rng.standard_normal(N_STATE),
        target=rng.standard_normal((horizon + 1, N_STATE)),
        current_ned=rng.standard_normal(3),
        leader_positions=rng.standard_normal((horizon + 1, 3)),
        range_active=1.0,
        range_m=rng.uniform(1.0, 5.0),
        sphere_centres=rng.standard_normal((n_slots, horizon + 1, 3)),
        sphere_radii=rng.uniform(0.5, 2.0, n_slots),
        sphere_active=(rng.uniform(size=n_slots) > 0.5).astype(float),
    )

    gathered = stage_parameters(parameters, n_slots)
    np.testing.assert_array_equal(gathered, _stage_parameter_blocks(parameters, n_slots))
    assert gathered.shape == (horizon, StageWiseLayout(horizon, n_slots).dims.n_q)
    assert gathered.flags.writeable  # a new array, not a view of the cached index
    with pytest.raises(ValueError, match="CBF slots"):
        stage_parameters(parameters, n_slots + 1)
    with pytest.raises(ValueError, match="a horizon of N stages has N"):
        stage_parameters(dataclasses.replace(parameters, target=parameters.target[:1]), n_slots)
