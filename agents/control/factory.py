"""The controller a mission names (``controller.solver``), built for one vehicle.

Apart from ``agents.control.controller`` so that the solver paths may import what they share
from there without an import cycle; ``acados_rti`` and ``rti`` are imported only when chosen
(acados is optional, and each path loads its own HPIPM).
"""

from __future__ import annotations

from agents.control.controller import Controller, NmpcController
from agents.vehicle.model import VehicleModel
from swarm.mission import ControllerSpec


def make_controller(
    model: VehicleModel,
    spec: ControllerSpec,
    dt: float,
    n_slots: int,
    cbf_slack_nonnegative: bool = True,
    wall_time_caps: bool = False,
) -> Controller:
    """The controller that ``spec.solver`` names, for a control step of ``dt`` [s] and
    ``n_slots`` CBF slots. ``cbf_slack_nonnegative=False`` (the baseline only) drops s_h ≥ 0;
    ``wall_time_caps`` caps each solve's wall time too (real time; see ``NmpcController``)."""
    if spec.solver == "rti":
        if not cbf_slack_nonnegative:
            raise ValueError("the rti path always bounds s_h ≥ 0; use the baseline to drop the bound")
        from agents.control.rti import RtiController

        return RtiController(model, spec, dt, n_slots, wall_time_caps=wall_time_caps)
    if spec.solver == "acados":
        if not cbf_slack_nonnegative:
            raise ValueError("the acados path always bounds s_h ≥ 0; use the baseline to drop the bound")
        from agents.control.acados_rti import AcadosRtiController

        return AcadosRtiController(model, spec, dt, n_slots)
    return NmpcController(model, spec, dt, n_slots, cbf_slack_nonnegative, wall_time_caps=wall_time_caps)
