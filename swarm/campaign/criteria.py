"""What a campaign judges: one mission's figures as a flat row (``mission_figures``), and the
declared pass/fail criteria (``Criteria``, the one place they are written, with the issue's
list as defaults; ``--criteria FILE`` gives others).

A row holds every figure of the run's ``summary.json`` flattened: ``team.<figure>`` and, for each
per-agent figure, its worst over the agents (``worst.<figure>``: the least of the ``min_*``
figures and of ``steady_fraction``, the largest of the others), and the followers' worst steady
RMS. To those it adds what the summary does not hold and the criteria need, from the run's time
series: steps without a command (an input that is not finite, or a step an agent did not
record); the followers that started within d_c of their leader, and how many of those were
ever farther than d_c from it; the worst steady RMS of the followers whose chain from the
head started connected.
Distances [m], times [s].
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from pydantic import Field, ValidationError

from swarm.mission.fields import NonNegativeFloat
from swarm.strict import Strict

WORST_IS_LEAST = frozenset({"steady_fraction"})
"""Per-agent figures whose worst is their least (beside every ``min_*``)."""
PASS_PREFIX = "pass."
"""Columns ``pass.<criterion>``: ``pass``, ``fail`` or ``n/a`` (nothing to judge)."""


class CriteriaError(Exception):
    """A criteria file that cannot be used; the message names the file and the field."""


class Criteria(Strict):
    """The pass/fail criteria of a campaign's missions (the issue's list). Each is judged on a
    row of ``mission_figures``; a mission passes when none fails."""

    min_obstacle_clearance_m: float = 0.0
    """``collision_free_obstacles``: every vehicle's least clearance to every obstacle
    (centre distance − r_rb − r_ob) at the plant's resolution,
    ``team.min_obstacle_clearance_plant_m``, is at least this."""
    min_inter_vehicle_factor: NonNegativeFloat = 2.0
    """``collision_free_vehicles``: the least distance between two vehicles,
    ``team.min_inter_agent_distance_plant_m`` (a lower bound at the plant's resolution), is at
    least this times r_rb (2·r_rb: safety spheres that do not overlap)."""
    max_steps_without_command: Annotated[int, Field(ge=0)] = 0
    """``every_step_commanded``: steps at which some vehicle had no finite input, at most."""
    max_fallback_streak_s: NonNegativeFloat = 1.0
    """``fallback_streak``: every vehicle's longest run of steps without a new plan (fallbacks
    and missed steps), ``solver.longest_fallback_streak_s``, at most this long."""
    keep_in_range: bool = True
    """``in_range``: every follower that started within d_c of its leader is never farther than
    d_c from it (a follower that starts out of range is not judged: it has heard nothing)."""
    max_steady_rms_m: NonNegativeFloat = 0.5
    """``followers_converge``: every follower whose target is reachable has a steady RMS
    tracking error of at most this. Reachable: every link of the chain from the head down to
    it started within d_c (else it, or a vehicle above it, has heard no leader: it holds, and
    no formation vector is relayed past the gap), and it has steady windows at all
    (``metrics``: the summary leaves out transients, obstacle neighbourhoods and requests
    beyond d_c)."""

    def judge(self, row: dict[str, Any]) -> dict[str, str]:
        """``pass.<criterion>`` → ``pass``, ``fail`` or ``n/a`` for one row, and ``pass`` overall."""
        verdicts = {
            "collision_free_obstacles": _at_least(
                row.get("team.min_obstacle_clearance_plant_m"), self.min_obstacle_clearance_m, empty_ok=True
            ),
            "collision_free_vehicles": _at_least(
                row.get("team.min_inter_agent_distance_plant_m"),
                self.min_inter_vehicle_factor * float(row.get("team.r_rb_m") or 0.0),
                empty_ok=True,
            ),
            "every_step_commanded": _at_most(
                row.get("steps_without_command"), self.max_steps_without_command
            ),
            "fallback_streak": _at_most(
                row.get("worst.solver.longest_fallback_streak_s"), self.max_fallback_streak_s
            ),
            "in_range": _at_most(row.get("followers_in_range_broken"), 0) if self.keep_in_range else "n/a",
            "followers_converge": _at_most(
                row.get("reachable_followers.max_steady_rms_m"), self.max_steady_rms_m
            ),
        }
        if row.get("error"):
            verdicts = {name: "fail" for name in verdicts}
        out = {f"{PASS_PREFIX}{name}": verdict for name, verdict in verdicts.items()}
        out["pass"] = "fail" if row.get("error") or "fail" in verdicts.values() else "pass"
        return out


CRITERIA_NAMES = (
    "collision_free_obstacles",
    "collision_free_vehicles",
    "every_step_commanded",
    "fallback_streak",
    "in_range",
    "followers_converge",
)


def _at_least(value: Any, bound: float, empty_ok: bool = False) -> str:
    if value is None or value == "":
        return "n/a" if empty_ok else "fail"
    return "pass" if float(value) >= bound else "fail"


def _at_most(value: Any, bound: float) -> str:
    if value is None or value == "":
        return "n/a"
    return "pass" if float(value) <= bound else "fail"


def load_criteria(path: str | Path | None) -> Criteria:
    """The criteria of a YAML file (None: the defaults); CriteriaError names each bad field."""
    if path is None:
        return Criteria()
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
        return Criteria.model_validate(data)
    except OSError as exc:
        raise CriteriaError(f"{path}: cannot read criteria file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise CriteriaError(f"{path}: not valid YAML: {exc}") from None
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or '(top level)'}: {e['msg']}" for e in exc.errors()
        )
        raise CriteriaError(f"{path}: invalid criteria: {problems}") from None


# ---- a mission's figures ---------------------------------------------------------------------


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flat(f"{prefix}.{key}" if prefix else str(key), item, out)
    elif isinstance(value, (bool, int, float, str)) or value is None:
        out[prefix] = value


def _worst(agents: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """``worst.<figure>`` over the agents, for every numeric per-agent figure."""
    flats = []
    for agent in agents.values():
        flat: dict[str, Any] = {}
        _flat("", agent, flat)
        flats.append(flat)
    keys = sorted({key for flat in flats for key in flat})
    out: dict[str, Any] = {}
    for key in keys:
        present = [flat[key] for flat in flats if key in flat]
        if any(isinstance(v, (str, bool)) for v in present):
            continue  # role, leader: not figures
        values = [v for v in present if v is not None]
        name = key.rsplit(".", 1)[-1]
        least = name.startswith("min_") or name in WORST_IS_LEAST
        out[f"worst.{key}"] = (min(values) if least else max(values)) if values else None
    return out


def mission_figures(run_dir: Path) -> dict[str, Any]:
    """A flat row of one run's figures: its summary.json flattened and the time-series figures
    the criteria need (module docstring)."""
    from swarm.results import leader_distances, load_run, team_geometry

    summary = json.loads((Path(run_dir) / "summary.json").read_text())
    row: dict[str, Any] = {}
    mission = summary.get("mission", {})
    row["mission.chain_length"] = len(mission.get("chain", []))
    row["mission.n_obstacles"] = mission.get("n_obstacles")
    row["mission.seed"] = mission.get("seed")
    _flat("team", summary.get("team", {}), row)
    row["simulate_wall_s"] = summary.get("wall_s")
    agents = summary.get("agents", {})
    row.update(_worst(agents))

    run = load_run(run_dir)
    row["controller.solver"] = run.mission.controller.solver
    n_steps = run.mission.n_steps
    missing = np.zeros(n_steps, dtype=bool)
    for columns in run.agents.values():
        tau = np.column_stack([columns[f"tau_{axis}"] for axis in ("X", "Y", "Z", "K", "M", "N")])
        recorded = np.zeros(n_steps, dtype=bool)
        steps = columns["step"].astype(int)
        inside = (steps >= 0) & (steps < n_steps)
        recorded[steps[inside]] = np.isfinite(tau[inside]).all(axis=1)
        missing |= ~recorded
    row["steps_without_command"] = int(np.count_nonzero(missing))

    d_c = run.mission.communication_range_m
    distances = leader_distances(run, team_geometry(run))
    started_in, broken, out_of_range, steady = 0, 0, 0, []
    chain_connected = True  # every link from the head down to this follower started within d_c
    for follower in run.mission.chain_order()[1:]:
        vehicle = run.mission.vehicle(follower)
        leader = run.mission.vehicle(vehicle.leader)
        start = float(np.linalg.norm(np.subtract(vehicle.initial_pose[:3], leader.initial_pose[:3])))
        chain_connected = chain_connected and start <= d_c
        if start <= d_c:
            started_in += 1
            if np.nanmax(distances[follower], initial=0.0) > d_c:
                broken += 1
        else:
            out_of_range += 1
        rms = agents.get(follower, {}).get("steady_rms_tracking_error_m")
        if chain_connected and rms is not None:
            steady.append(rms)
    row["followers_started_in_range"] = started_in
    row["followers_started_out_of_range"] = out_of_range
    row["followers_in_range_broken"] = broken if started_in else None
    row["reachable_followers.max_steady_rms_m"] = max(steady) if steady else None
    row["reachable_followers.judged"] = len(steady)
    return row
