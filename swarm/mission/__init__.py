"""The mission: what a team is to do, validated before anything runs (the bottom layer).

Schema (``schema``, ``controller``, ``faults``, ``security``, ``fields``), schedules of the
reference and formations (``schedules``), and loading with ``extends`` and ``--set`` (``loader``).
It imports no transport, solver or simulation. Positions [m; NED world], velocities [m/s; NED
world], angles [rad], times [s] from mission start unless said otherwise.
"""

from swarm.mission.controller import (
    ControllerSpec,
    SolverOptions,
    Weights,
)
from swarm.mission.faults import (
    FAULT_KINDS,
    FAULT_SYNTAX,
    PROCESS_FAULT_KINDS,
    FaultSpec,
    parse_fault,
)
from swarm.mission.fields import (
    AGENT_ID_PATTERN,
    MAX_TEAM,
    RESERVED_IDS,
    NonNegativeFloat,
    PositiveFloat,
    Vec3,
    Vec6,
    Vec12,
)
from swarm.mission.loader import (
    MissionError,
    apply_overrides,
    dump_mission,
    load_mission,
    mission_from_dict,
)
from swarm.mission.schedules import (
    AffineVector,
    FormationSegment,
    ReferenceSegment,
    Segment,
    formation_along,
    formation_at,
    reference_along,
    reference_at,
)
from swarm.mission.schema import (
    SCHEMA_VERSION,
    CurrentSpec,
    GaussMarkov,
    MetricsSpec,
    Mission,
    NetworkSpec,
    ObstacleSpec,
    TimingSpec,
    VehicleSpec,
)
from swarm.mission.security import (
    SecurityError,
    SecuritySpec,
    TlsSpec,
)

__all__ = [
    "AGENT_ID_PATTERN",
    "MAX_TEAM",
    "AffineVector",
    "ControllerSpec",
    "CurrentSpec",
    "FAULT_KINDS",
    "FAULT_SYNTAX",
    "FaultSpec",
    "FormationSegment",
    "GaussMarkov",
    "MetricsSpec",
    "Mission",
    "MissionError",
    "NetworkSpec",
    "NonNegativeFloat",
    "ObstacleSpec",
    "PROCESS_FAULT_KINDS",
    "PositiveFloat",
    "RESERVED_IDS",
    "ReferenceSegment",
    "SCHEMA_VERSION",
    "SecurityError",
    "SecuritySpec",
    "Segment",
    "SolverOptions",
    "TimingSpec",
    "TlsSpec",
    "Vec12",
    "Vec3",
    "Vec6",
    "VehicleSpec",
    "Weights",
    "apply_overrides",
    "dump_mission",
    "formation_along",
    "formation_at",
    "load_mission",
    "mission_from_dict",
    "parse_fault",
    "reference_along",
    "reference_at",
]
