"""``summary.json``: the judged figures of a run (``compute_summary``), and their table for the terminal.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from agents.control.outcome import StepOutcome
from swarm.results.metrics import (
    _fraction,
    _json_safe,
    _max,
    _min,
    _rms,
    inter_agent_distance_bounds,
    leader_distances,
    obstacle_clearances,
    reconfigurations,
    team_geometry,
    tracking_series,
)
from swarm.results.timeseries import SUMMARY_FILE, Run


def longest_run(mask: np.ndarray) -> int:
    """The length of the longest run of consecutive ``True`` in a 1-D boolean array."""
    if not mask.any():
        return 0
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


def _plant_min(sampled: np.ndarray, plant: Iterable[np.ndarray], periods: int) -> float | None:
    """The least of a figure at the plant's resolution: ``plant``'s values and the control
    steps' ``sampled`` ones; None when the plant's are missing (files written before those
    columns) though there were periods to measure, rather than the control steps' figure alone."""
    values = np.concatenate([np.asarray(v, dtype=float).reshape(-1) for v in plant])
    if periods and not np.isfinite(values).any() and np.asarray(sampled).size:
        return None
    return _min(np.concatenate([np.asarray(sampled, dtype=float).reshape(-1), values]))


def _solver_stats(columns: dict[str, np.ndarray], dt: float) -> dict[str, Any]:
    # Real time: a step the vehicle's computer missed holds the last input and solves nothing.
    solved = columns["status"] != StepOutcome.DEADLINE_MISS.status()
    solve_ms = columns["solve_ms"][solved]
    timed = solve_ms[np.isfinite(solve_ms)]
    no_new_plan = columns["fallback"] == 1  # fallbacks and missed steps alike
    return {
        "solves": int(np.count_nonzero(solved)),
        "failures": int(np.count_nonzero(no_new_plan & solved)),
        "deadline_misses": int(np.count_nonzero(~solved)),
        "fallback_fraction": _fraction(no_new_plan),
        "longest_fallback_streak_s": longest_run(no_new_plan) * dt,
        "median_ms": float(np.median(timed)) if timed.size else None,
        "p99_ms": float(np.percentile(timed, 99)) if timed.size else None,
        "max_ms": float(np.max(timed)) if timed.size else None,
    }


def _age_of_information(columns: dict[str, np.ndarray]) -> dict[str, float | None]:
    """Mean and max age [s] of the leader state a follower acted on, over the steps it had one
    (``leader_msg_age_s``: its step's time minus the leader message's time stamp)."""
    age = np.asarray(columns["leader_msg_age_s"], dtype=float)
    age = age[np.isfinite(age)]
    return {
        "mean_s": float(age.mean()) if age.size else None,
        "max_s": float(age.max()) if age.size else None,
    }


def compute_summary(run: Run) -> dict[str, Any]:
    """The content of summary.json, from ground truth only.

    Geometric metrics are over the steps every file recorded (``team_geometry``); solver and
    mode statistics over each agent's own rows.
    """
    mission = run.mission
    geometry = team_geometry(run)
    r_rb = mission.controller.safety_radius_m
    d_c = mission.communication_range_m
    order = mission.chain_order()
    n = len(geometry.t)

    clearances = obstacle_clearances(geometry, r_rb)
    all_clearances = np.concatenate([c.reshape(-1) for c in clearances.values()])
    # At the plant's resolution: each row's period as the vehicle's own plant measured it, with
    # the control steps themselves (``_plant_min``; the first step is no period's end).
    plant_clearances = {agent_id: run.agents[agent_id]["obstacle_clearance_plant_m"] for agent_id in order}

    pair_distances = []
    for i, a in enumerate(order):
        for b in order[i + 1 :]:
            pair_distances.append(np.linalg.norm(geometry.positions[a] - geometry.positions[b], axis=1))
    all_pairs = np.concatenate(pair_distances) if pair_distances else np.zeros(0)
    pair_bounds = inter_agent_distance_bounds(run, geometry)

    to_leader = leader_distances(run, geometry)
    if to_leader:
        link_distances = np.column_stack(list(to_leader.values()))
        # A link counts where both ends exist and one follows the other.
        connected = np.all((link_distances <= d_c) | np.isnan(link_distances), axis=1)
        max_leader_distance = _max(link_distances.reshape(-1))
    else:
        connected = np.ones(n, dtype=bool)
        max_leader_distance = None

    team = {
        "min_obstacle_clearance_m": _min(all_clearances),
        "min_inter_agent_distance_m": _min(all_pairs),
        "min_obstacle_clearance_plant_m": _plant_min(all_clearances, plant_clearances.values(), n),
        "min_inter_agent_distance_plant_m": _plant_min(all_pairs, [pair_bounds], n if len(order) > 1 else 0),
        "connectivity_fraction": _fraction(connected),
        "max_leader_distance_m": max_leader_distance,
        "d_c_m": d_c,
        "r_rb_m": r_rb,
        "duration_s": float(geometry.t[-1] - geometry.t[0]) if n else 0.0,
        "steps": n,
    }

    tracking = tracking_series(run, geometry)
    agents: dict[str, Any] = {}
    for agent_id in order:
        columns = run.agents[agent_id]
        series = tracking[agent_id]
        leader = mission.vehicle(agent_id).leader
        agents[agent_id] = {
            "role": "leader" if leader is None else "follower",
            "leader": leader,
            "rms_tracking_error_m": _rms(series.error[series.settled]),
            "steady_rms_tracking_error_m": _rms(series.error[series.steady]),
            "max_tracking_error_m": _max(series.error[series.settled]),
            "steady_fraction": _fraction(series.steady),
            "min_obstacle_clearance_m": _min(clearances[agent_id].reshape(-1)),
            "min_obstacle_clearance_plant_m": _plant_min(
                clearances[agent_id].reshape(-1), [plant_clearances[agent_id]], len(columns["step"])
            ),
            "solver": _solver_stats(columns, mission.timing.control_dt_s),
            "input_saturation_fraction": _fraction(columns["saturated"] == 1),
            "filter_active_fraction": _fraction(columns["filter_active"] == 1),
            "hold_fraction": _fraction(columns["mode"] == "hold"),
        }
        if leader is not None:
            agents[agent_id]["leader_age_of_information_s"] = _age_of_information(columns)

    summary = {
        "mission": {
            "name": mission.name,
            "seed": mission.seed,
            "duration_s": mission.duration_s,
            "control_dt_s": mission.timing.control_dt_s,
            "chain": order,
            "n_obstacles": len(mission.obstacles),
            "metrics": mission.metrics.model_dump(),
        },
        "team": team,
        "agents": agents,
        "reconfigurations": reconfigurations(run),
    }
    return _json_safe(summary)


def write_summary(run_dir: Path, summary: dict[str, Any]) -> Path:
    """Write ``run_dir/summary.json`` (indent 2, sorted keys, NaN as null); return its path."""
    path = Path(run_dir) / SUMMARY_FILE
    text = json.dumps(_json_safe(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"
    # Written beside and renamed, so a reader never sees half a summary.
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)
    return path


# ---- display ---------------------------------------------------------------------------------


def _cell(value: Any, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _agent_cells(agent: dict[str, Any]) -> list[tuple[str, str]]:
    solver = agent.get("solver", {})
    timings = " / ".join(_cell(solver.get(key), 1) for key in ("median_ms", "p99_ms", "max_ms"))
    return [
        ("role", _cell(agent.get("role"))),
        ("leader", _cell(agent.get("leader"))),
        ("rms tracking error [m]", _cell(agent.get("rms_tracking_error_m"))),
        ("steady rms tracking error [m]", _cell(agent.get("steady_rms_tracking_error_m"))),
        ("max tracking error [m]", _cell(agent.get("max_tracking_error_m"))),
        ("steady fraction", _cell(agent.get("steady_fraction"), 2)),
        ("min obstacle clearance [m]", _cell(agent.get("min_obstacle_clearance_m"))),
        ("… at the plant's steps [m]", _cell(agent.get("min_obstacle_clearance_plant_m"))),
        ("solves / failures", f"{_cell(solver.get('solves'))} / {_cell(solver.get('failures'))}"),
        ("longest fallback streak [s]", _cell(solver.get("longest_fallback_streak_s"), 1)),
        ("solve median / p99 / max [ms]", timings),
        ("input saturation fraction", _cell(agent.get("input_saturation_fraction"), 2)),
        ("filter active fraction", _cell(agent.get("filter_active_fraction"), 2)),
        ("hold fraction", _cell(agent.get("hold_fraction"), 2)),
    ]


def print_summary_table(summary: dict[str, Any], console: Console | None = None) -> None:
    """Print summary.json's team metrics and per-agent metrics as two rich tables."""
    console = Console() if console is None else console
    name = summary.get("mission", {}).get("name", "")
    team = summary.get("team", {})
    team_table = Table(title=f"Team — {name}" if name else "Team")
    team_table.add_column("metric")
    team_table.add_column("value", justify="right")
    for key in sorted(team):
        team_table.add_row(key, _cell(team[key]))
    console.print(team_table)

    # One column per agent: chains are short, and a row per agent would not fit 80 columns.
    agents = summary.get("agents", {})
    agents_table = Table(title="Agents")
    agents_table.add_column("metric")
    for agent_id in agents:
        agents_table.add_column(agent_id, justify="right")
    columns = [_agent_cells(agent) for agent in agents.values()]
    labels = [label for label, _ in columns[0]] if columns else []
    for i, label in enumerate(labels):
        agents_table.add_row(label, *(cells[i][1] for cells in columns))
    console.print(agents_table)
