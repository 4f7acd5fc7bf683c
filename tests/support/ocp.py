"""Fixed OCP instances for the solver paths' tests (``tests/agents/control``), and what the
paper-faithful baseline makes of them: the rti path, the acados path (in processes of their own,
which import this module) and the fallback on an injected failure are checked on the same ones.
"""

from __future__ import annotations

import numpy as np

from agents.control.controller import NmpcController
from agents.control.ocp import OcpParameters
from agents.control.rti import RtiController
from agents.control.stage import stage_parameters
from agents.vehicle.model import N_STATE, VehicleModel
from swarm.mission import ControllerSpec, SolverOptions

DT = 0.1
N_SLOTS = 3
HORIZON = 20
PAPER_SLOTS = 6
"""The CBF slots of the paper mission's vehicles: the acados path's instances are padded to it,
so that one generated solver serves its tests and the paper mission."""


def cruise_target(t0: float, speed: float = 0.5) -> np.ndarray:
    """ξ_r(t0 + m·dt), m = 0..N: along x at ``speed`` m/s, 2 m deep [m, rad; NED | m/s; body]."""
    times = t0 + DT * np.arange(HORIZON + 1)
    target = np.zeros((HORIZON + 1, N_STATE))
    target[:, 0] = speed * times
    target[:, 2] = 2.0
    target[:, 6] = speed
    return target


def instance(
    t0: float,
    state: np.ndarray,
    obstacle: tuple[float, float, float] | None = None,
    leader: np.ndarray | None = None,
) -> OcpParameters:
    """A leader cruising (optionally toward a sphere), or a follower with a leader at ``leader``."""
    centres = np.zeros((N_SLOTS, HORIZON + 1, 3))
    active = np.zeros(N_SLOTS)
    if obstacle is not None:
        centres[0, :, :] = obstacle
        active[0] = 1.0
    leader_positions = np.zeros((HORIZON + 1, 3)) if leader is None else np.tile(leader, (HORIZON + 1, 1))
    return OcpParameters(
        state=state,
        target=cruise_target(t0),
        current_ned=np.array([0.1, -0.05, 0.0]),
        leader_positions=leader_positions,
        range_active=0.0 if leader is None else 1.0,
        range_m=6.0,
        sphere_centres=centres,
        sphere_radii=np.full(N_SLOTS, 1.5),
        sphere_active=active,
    )


def rest(x: float, y: float = 0.0, z: float = 2.0) -> np.ndarray:
    state = np.zeros(N_STATE)
    state[:3] = x, y, z
    return state


INSTANCES = {
    "leader cruising": lambda: instance(0.0, rest(-1.0, 0.5, 2.5)),
    "obstacle ahead": lambda: instance(0.0, rest(0.0), obstacle=(2.2, 0.3, 2.0)),
    "follower at the range limit": lambda: instance(
        0.0, rest(0.0, 1.0, 2.0), leader=np.array([-5.0, 0.0, 2.0])
    ),
}


def baseline_plan(
    model: VehicleModel, spec: ControllerSpec, parameters: OcpParameters
) -> tuple[np.ndarray, str]:
    controller = NmpcController(model, spec, DT, N_SLOTS)
    step = controller.make_step(parameters)
    return step.planned_inputs, step.status


def solve_one_qp(
    model: VehicleModel,
    name: str,
    empty_slack: float | None = None,
    two_calls: bool = True,
    **options: object,
) -> tuple[RtiController, tuple]:
    """One QP of instance ``name``, built at the converged plan of the instance from a state
    0.3 m away and solved at tight tolerances: the controller and its QP back end's result.
    ``empty_slack``: the iterate's s_h of the empty slots moved there first. ``two_calls=False``:
    through the back end from Python, not ``agents.control.rti_compiled``."""
    parameters = INSTANCES[name]()
    earlier = INSTANCES[name]()
    earlier.state = parameters.state - np.array([0.3, 0.2, -0.1] + [0.0] * 9)
    tight = SolverOptions(qp_stationarity_tolerance=1e-8, qp_feasibility_tolerance=1e-9, **options)
    controller = RtiController(model, ControllerSpec(solver="rti", solver_options=tight), DT, N_SLOTS)
    if not two_calls:
        controller.iteration = None
    controller.make_step(earlier)
    w, lam = controller._w.copy(), controller._lam.copy()
    w[:N_STATE] = parameters.state
    if empty_slack is not None:
        stages = controller.layout.stages(w)
        empty = np.flatnonzero(parameters.sphere_active < 0.5)
        stages[:, controller.layout.cbf_slack_columns.start + empty] = empty_slack
    controller.fill_qp(w, lam, parameters, stage_parameters(parameters, N_SLOTS))
    return controller, controller.solve_qp()


def padded(parameters: OcpParameters, n_slots: int = PAPER_SLOTS) -> OcpParameters:
    """An instance of ``INSTANCES`` (three CBF slots) with empty slots up to ``n_slots``."""
    extra = n_slots - len(parameters.sphere_radii)
    centres = parameters.sphere_centres
    parameters.sphere_centres = np.concatenate([centres, np.zeros((extra, *centres.shape[1:]))])
    parameters.sphere_radii = np.concatenate([parameters.sphere_radii, np.full(extra, 0.5)])
    parameters.sphere_active = np.concatenate([parameters.sphere_active, np.zeros(extra)])
    return parameters
