"""The optional acados path (``agents.control.acados_rti``): the same stage-wise OCP by acados' SQP-RTI.

acados' HPIPM and the one the rti path loads from CasADi's wheel share their symbols, so the
acados path always runs in a process of its own: here in subprocesses, as ``swarm bench`` runs
it. On fixed OCP instances its real-time iterations, repeated, must land on the baseline's
optimum, as the rti path's do (``test_rti.py`` beside this file); in the bench it must fly the excerpt with
a command every step. No timing is asserted; ``swarm bench`` measures speed. Skipped where acados
is not installed (``python -m agents.compiled.blasfeo install``; ``make`` installs it), but for the clear
error that a mission asking for it then gets.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.control.acados_rti import AcadosUnavailable, acados_installed
from agents.vehicle.model import VehicleModel
from swarm.bench import compare_solvers, excerpt, print_bench
from swarm.mission import ControllerSpec, load_mission
from tests.support.ocp import INSTANCES, baseline_plan
from tests.support.repo import PAPER, REPO_ROOT, SWARM_CLI

needs_acados = pytest.mark.skipif(not acados_installed(), reason="acados is not installed here")

ITERATED_PLANS_SCRIPT = """
import json, sys
import numpy as np
from agents.control.acados_rti import AcadosRtiController
from agents.vehicle.model import VehicleModel
from swarm.mission import ControllerSpec, SolverOptions
from tests.support.ocp import DT, INSTANCES, cruise_target, padded

spec = ControllerSpec(solver="acados", solver_options=SolverOptions(sqp_iterations=20))
plans = {}
for name in sys.argv[1:]:
    parameters, earlier = padded(INSTANCES[name]()), padded(INSTANCES[name]())
    earlier.state = parameters.state - np.array([0.3, 0.2, -0.1] + [0.0] * 9)
    earlier.target = cruise_target(-0.3)
    controller = AcadosRtiController(VehicleModel(), spec, DT, 6)
    controller.make_step(earlier)
    step = controller.make_step(parameters)
    plans[name] = {"inputs": step.planned_inputs.tolist(), "status": step.status, "fallback": step.fallback}
print(json.dumps(plans))
"""


@needs_acados
def test_iterated_acados_steps_reach_baseline_optimum() -> None:
    """As ``test_iterated_qp_steps_reach_baseline_optimum`` for the rti path: from the converged
    plan of an instance 0.3 s earlier, twenty SQP-RTI steps at the instance land on the
    baseline's optimum of it."""
    done = subprocess.run(
        [sys.executable, "-c", ITERATED_PLANS_SCRIPT, *INSTANCES],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    plans = json.loads(done.stdout.strip().splitlines()[-1])
    model = VehicleModel()
    spec = ControllerSpec(solver="rti")
    for name, plan in plans.items():
        assert not plan["fallback"], (name, plan["status"])
        reference, status = baseline_plan(model, spec, INSTANCES[name]())
        assert status == "Solve_Succeeded"
        inputs = np.asarray(plan["inputs"])
        assert np.abs(inputs - reference).max() < 0.1, name
        assert np.abs(inputs[0] - reference[0]).max() < 0.05, name


@needs_acados
def test_bench_compares_acados_in_a_process_of_its_own(tmp_path: Path) -> None:
    """The rti path runs in this process (its HPIPM loaded here), acados beside it in another:
    both fly a 3 s excerpt with a command every step, and acados' own solve time is reported."""
    mission = excerpt(load_mission(PAPER), 3.0, n_agents=2)
    result = compare_solvers(mission, tmp_path, ("rti", "acados"))
    rti, acados = result["paths"]["rti"], result["paths"]["acados"]
    assert "error" not in acados, acados
    for figures in (rti, acados):
        assert figures["steps"] == 60 and figures["steps_without_command"] == 0
        assert figures["step_ms"]["median"] > 0
    assert acados["internal_solve_ms"]["median"] > 0 and rti["internal_solve_ms"] is None
    assert (tmp_path / "acados" / "path.log").exists()
    from rich.console import Console

    console = Console(record=True, width=120)
    print_bench(result, console)
    assert "of which the solver's own [ms]" in console.export_text()


@needs_acados
def test_acados_refuses_a_process_that_holds_the_rti_paths_hpipm(monkeypatch) -> None:
    """Loading both HPIPMs would crash the process in its first QP: a clear error instead."""
    import agents.control.acados_rti
    from agents.control import hpipm

    hpipm._library()
    monkeypatch.setattr(agents.control.acados_rti, "_template", None)
    with pytest.raises(AcadosUnavailable, match="process of its own"):
        agents.control.acados_rti.acados_template()


@needs_acados
def test_a_failed_acados_run_is_reported_not_raised(tmp_path: Path) -> None:
    """The peer column is optional: a path that cannot run (here: a mission its worker refuses,
    N = 1) is a row of n/a and its reason, not an exception."""
    import swarm.bench

    mission = excerpt(load_mission(PAPER), 1.0, n_agents=2)
    broken = mission.model_copy(update={"controller": mission.controller.model_copy(update={"horizon": 1})})
    figures = swarm.bench.own_process_path(broken, tmp_path / "acados")
    assert "error" in figures and "path.log" in figures["error"]


def test_a_mission_asking_for_acados_where_it_is_missing_gets_a_clear_error(monkeypatch) -> None:
    from typer.testing import CliRunner

    import agents.control.acados_rti
    from swarm.cli import app

    monkeypatch.setattr(agents.control.acados_rti, "acados_installed", lambda: False)
    paper = str(PAPER)
    for command in ("simulate", "run"):
        result = CliRunner().invoke(app, [command, paper, "--set", "controller.solver=acados"])
        assert result.exit_code == 2, result.output
        assert "acados is not installed here" in " ".join(result.output.split())


@needs_acados
def test_swarm_compile_builds_the_acados_solver_of_a_mission_that_asks_for_it(tmp_path: Path) -> None:
    """In a process of its own, as every acados use: the stage library, then acados' solver (the
    one the tests above built, so found in the cache here unless this test runs alone)."""
    from swarm.mission import dump_mission

    mission = load_mission(PAPER, ["controller.solver=acados"])
    path = tmp_path / "paper_acados.yaml"
    dump_mission(mission, path)
    done = subprocess.run([*SWARM_CLI, "compile", str(path)], cwd=REPO_ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    output = " ".join((done.stdout + done.stderr).split())  # the CLI prints on stderr
    assert "auv_stage_qp_s6" in output and "auv_acados_s6" in output
    assert output.count("compiled") + output.count("already in") == 2
