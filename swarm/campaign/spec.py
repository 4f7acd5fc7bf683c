"""The generator's spec: the ranges every generated mission is drawn from
(``mission_files/campaign/spec.yaml``).

One pydantic model per part of a mission (team, reference, formation, obstacles, current,
initial offsets), unknown keys rejected, every range a ``[low, high]`` pair checked in order.
Positions [m; NED world], speeds [m/s], times [s], angles [deg] where a field says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from swarm.mission.fields import NonNegativeFloat, PositiveFloat
from swarm.strict import Strict

Probability = Annotated[float, Field(ge=0, le=1)]
FloatRange = tuple[float, float]
"""``[low, high]``, low ≤ high, both inclusive."""
IntRange = tuple[int, int]

REFERENCE_KINDS = ("line", "turn", "helix", "depth_change", "speed_change")
OBSTACLE_KINDS = ("on_path", "crossing", "head_on")


class SpecError(Exception):
    """A spec file that cannot be used; the message names the file and the field."""


def _ordered(value: tuple, low_bound: float | None = None) -> tuple:
    low, high = value
    if low > high:
        raise ValueError(f"range [{low}, {high}]: low must not exceed high")
    if low_bound is not None and low < low_bound:
        raise ValueError(f"range [{low}, {high}]: must be ≥ {low_bound}")
    return value


class Ranged(Strict):
    """A model whose tuple fields are ranges: each one ordered and non-negative."""

    @field_validator("*", mode="after")
    @classmethod
    def _ranges(cls, value: object) -> object:
        if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value):
            return _ordered(value, 0.0)
        return value


class TeamRanges(Ranged):
    """The chain."""

    vehicles: IntRange = (2, 8)
    """How many vehicles, one chain auv1 → auv2 → … (the head knows the reference)."""
    cruise_speed_m_s: PositiveFloat = 1.0
    """The vehicles' cruise speed: the reference never asks more of the head. A BlueROV2 tops
    out near 1.5 m/s (Blue Robotics' specification); 1 m/s leaves the followers, which fly the
    head's speed plus their formation changes, room under the controller's 2 m/s bound."""
    communication_range_m: PositiveFloat = 20.0
    """d_c of every generated mission (the paper's 20 m)."""


class ReferenceRanges(Ranged):
    """AUV1's reference: a chain of pieces, each an affine segment or, for curves, chords."""

    kinds: dict[Literal["line", "turn", "helix", "depth_change", "speed_change"], NonNegativeFloat] = {
        "line": 1.0,
        "turn": 1.0,
        "helix": 1.0,
        "depth_change": 1.0,
        "speed_change": 1.0,
    }
    """Relative weight of each kind of piece. ``line``: straight and level at the present speed;
    ``turn``: a level arc; ``helix``: an arc while climbing or diving; ``depth_change``: straight
    while climbing or diving; ``speed_change``: straight and level at a newly drawn speed."""
    piece_duration_s: FloatRange = (8.0, 20.0)
    """How long each piece lasts; pieces follow one another to the mission's end."""
    speed_m_s: FloatRange = (0.3, 1.0)
    """Horizontal speed of the reference; the high end is at most the cruise speed (checked)."""
    turn_radius_m: FloatRange = (8.0, 30.0)
    """Radius of turns and helices."""
    vertical_speed_m_s: FloatRange = (0.1, 0.3)
    """Climb or dive rate of helices and depth changes."""
    depth_m: FloatRange = (2.0, 30.0)
    """The reference's depth stays within this band (a climb or dive turns round at its edge)."""
    chord_s: PositiveFloat = 2.0
    """A curve is flown as straight chords this long (reference segments are affine in time); the
    yaw reference follows the heading, continuously."""


class FormationRanges(Ranged):
    """The followers' formation vectors and their switches."""

    switches: IntRange = (0, 3)
    """Formation switches after the first formation, at least ``min_gap_s`` apart."""
    min_gap_s: PositiveFloat = 10.0
    """Shortest time between switches, and from the start to the first."""
    settle_after_last_s: NonNegativeFloat = 25.0
    """The last switch comes at least this long (and at least ``min_gap_s``) before the
    mission's end: time for a chain to catch up with its last formation and hold it, so that
    the campaign has steady windows to judge its followers on (``metrics.transient_s`` plus the
    catch-up time after a switch are left out of them)."""
    separation_m: FloatRange = (3.0, 8.0)
    """|A_i| of a follower, the distance asked from its leader."""
    lateral_jitter: Annotated[float, Field(ge=0, le=1)] = 0.3
    """Each follower's vector leaves the formation's line by up to this fraction of its length."""
    vertical_fraction: Annotated[float, Field(ge=0, le=1)] = 0.2
    """The formation's direction has a vertical part of at most this fraction."""
    max_rotation_deg: Annotated[float, Field(gt=0, le=180)] = 90.0
    """A switch turns the formation's direction by at most this: the paper's Table 1 turns it
    by about 90° (from below and aside to behind); 180 lets a follower swap sides through its
    leader."""
    beyond_d_c_probability: Probability = 0.2
    """Chance that a switch asks one follower for a separation beyond d_c."""
    beyond_d_c_factor: FloatRange = (1.05, 1.5)
    """Such a separation, as a multiple of d_c."""
    min_target_separation_m: PositiveFloat = 2.5
    """Any two vehicles' formation targets are at least this far apart (else the formation is
    drawn again): no formation asks two vehicles for the same place."""

    @field_validator("beyond_d_c_factor")
    @classmethod
    def _beyond(cls, value: FloatRange) -> FloatRange:
        if value[0] <= 1.0:
            raise ValueError(f"beyond_d_c_factor {list(value)}: must be above 1 (a multiple of d_c)")
        return value


class ObstacleRanges(Ranged):
    """Sphere obstacles placed against the reference path."""

    count: IntRange = (0, 4)
    """How many obstacles."""
    kinds: dict[Literal["on_path", "crossing", "head_on"], NonNegativeFloat] = {
        "on_path": 1.0,
        "crossing": 1.0,
        "head_on": 1.0,
    }
    """Relative weight of each kind. ``on_path``: static, centred near the reference path;
    ``crossing``: moving across the path, at the path's point when the head is due there;
    ``head_on``: moving along the path against the head, meeting it there."""
    radius_m: FloatRange = (0.3, 3.0)
    """r_ob."""
    speed_m_s: FloatRange = (0.1, 0.5)
    """Speed of moving obstacles."""
    encounter_s: FloatRange = (10.0, 50.0)
    """When the head is due at the obstacle (clipped to 5 s before the mission's end)."""
    path_offset: Annotated[float, Field(ge=0, le=1)] = 0.5
    """An on-path obstacle's centre lies off the path by up to this fraction of its radius."""
    start_clearance_m: NonNegativeFloat = 2.0
    """At t = 0 every vehicle is at least this far outside every obstacle's r_ob + r_rb."""
    gap_m: NonNegativeFloat = 3.0
    """Static obstacles leave at least this gap between their surfaces (a passage)."""


class CurrentRanges(Ranged):
    """The ocean current: a horizontal mean with Gauss-Markov variation."""

    probability: Probability = 0.7
    """Chance that a mission has a current at all."""
    speed_m_s: FloatRange = (0.0, 0.5)
    """Speed of the mean current, in a horizontal direction drawn uniformly."""
    std_m_s: FloatRange = (0.01, 0.05)
    """Stationary standard deviation of each NED component of the variation."""
    time_constant_s: FloatRange = (10.0, 60.0)
    """Correlation time of the variation."""


class OffsetRanges(Ranged):
    """Where the vehicles start against their targets at t = 0."""

    offset_m: FloatRange = (0.0, 3.0)
    """Distance of each vehicle's start from its target (the reference for the head, leader plus
    formation vector for a follower), in a direction drawn uniformly."""
    outside_d_c_probability: Probability = 0.15
    """Chance that a follower starts out of acoustic range of its leader instead."""
    outside_d_c_factor: FloatRange = (1.05, 1.3)
    """That start's distance from its leader, as a multiple of d_c."""
    min_separation_m: PositiveFloat = 1.5
    """Any two vehicles start at least this far apart (above 2·r_rb, so none starts in contact)."""
    yaw_deg: FloatRange = (0.0, 30.0)
    """Each vehicle's initial yaw differs from the reference's heading by up to this."""


class GeneratorSpec(Strict):
    """What ``swarm generate`` draws missions from. The mission of seed s is the same on every
    machine (numpy's PCG64 seeded with s alone, ``swarm.campaign.generate``)."""

    version: Literal[1]
    """Version of this spec format."""
    name: str = "gen"
    """Missions are named ``<name>-<seed>``, the seed in four digits or more (``gen-0042``)."""
    duration_s: FloatRange = (40.0, 60.0)
    """Mission length."""
    settle_s: NonNegativeFloat = 15.0
    """The missions' ``metrics.settle_s``: the steady RMS is judged from then on."""
    link_preset: Literal["ideal", "propagation", "modem", "acoustic"] = "propagation"
    """The missions' ``link.preset`` (the shipped missions fly ``propagation``)."""
    team: TeamRanges = TeamRanges()
    reference: ReferenceRanges = ReferenceRanges()
    formation: FormationRanges = FormationRanges()
    obstacles: ObstacleRanges = ObstacleRanges()
    current: CurrentRanges = CurrentRanges()
    initial: OffsetRanges = OffsetRanges()
    max_draws: Annotated[int, Field(ge=1, le=10_000)] = 200
    """A draw that makes an invalid mission (vehicles too close, a vehicle inside an obstacle) is
    drawn again, this many times at most; then generation stops with an error."""

    @field_validator("duration_s")
    @classmethod
    def _duration(cls, value: FloatRange) -> FloatRange:
        _ordered(value)
        if value[0] <= 0:
            raise ValueError(f"duration_s {list(value)}: must be positive")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> GeneratorSpec:
        if self.reference.speed_m_s[1] > self.team.cruise_speed_m_s:
            raise ValueError(
                f"reference.speed_m_s {list(self.reference.speed_m_s)}: above the cruise speed "
                f"team.cruise_speed_m_s = {self.team.cruise_speed_m_s} m/s"
            )
        if self.team.vehicles[0] < 1:
            raise ValueError(f"team.vehicles {list(self.team.vehicles)}: at least one vehicle")
        if self.formation.separation_m[1] >= self.team.communication_range_m:
            raise ValueError(
                f"formation.separation_m {list(self.formation.separation_m)}: must stay within d_c = "
                f"{self.team.communication_range_m} m (beyond_d_c_* asks for more on purpose)"
            )
        if self.reference.depth_m[0] >= self.reference.depth_m[1]:
            raise ValueError(f"reference.depth_m {list(self.reference.depth_m)}: an empty band")
        if not any(self.reference.kinds.values()):
            raise ValueError("reference.kinds: every weight is zero")
        if self.obstacles.count[1] > 0 and not any(self.obstacles.kinds.values()):
            raise ValueError("obstacles.kinds: every weight is zero")
        if self.reference.piece_duration_s[0] <= 0:
            raise ValueError("reference.piece_duration_s: must be positive")
        return self


def load_spec(path: str | Path) -> GeneratorSpec:
    """Read and validate a spec file; raise SpecError naming the file and each bad field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SpecError(f"{path}: cannot read spec file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise SpecError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path}: a spec file must be a YAML mapping")
    try:
        return GeneratorSpec.model_validate(data)
    except ValidationError as exc:
        lines = [f"{path}: invalid generator spec ({exc.error_count()} problem(s))"]
        for item in exc.errors():
            location = ".".join(str(part) for part in item["loc"]) or "(top level)"
            lines.append(f"  {location}: {item['msg'].removeprefix('Value error, ')}")
        raise SpecError("\n".join(lines)) from None


def spec_table(spec: GeneratorSpec) -> str:
    """The spec's every field, its value in ``spec`` and its description, as a markdown table
    (the ranges in docs/campaign.md: ``swarm generate SPEC --table``)."""
    lines = ["| field | value | what it is |", "|---|---|---|"]

    def cell(value: object) -> str:
        if isinstance(value, tuple):
            return "[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]"
        if isinstance(value, dict):
            return ", ".join(f"{k}: {v:g}" for k, v in value.items())
        return f"{value:g}" if isinstance(value, float) else str(value)

    def visit(model: Strict, prefix: str) -> None:
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, Strict):
                visit(value, f"{prefix}{name}.")
                continue
            text = " ".join((info.description or "").split()).replace("|", "\\|")
            lines.append(f"| `{prefix}{name}` | {cell(value)} | {text} |")

    visit(spec, "")
    return "\n".join(lines) + "\n"
