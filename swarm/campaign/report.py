"""A campaign's report: ``report.md`` with the verdict counts, the distributions' quantiles, the
missions that failed and why, and one figure per distribution (histogram and empirical CDF, with
the criterion's bound). Several campaigns (e.g. the same missions on two solver paths) are drawn
side by side. Figures on matplotlib's Agg canvas, as ``swarm.results.plots`` draws them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.campaign.criteria import CRITERIA_NAMES, PASS_PREFIX, Criteria

REPORT_FILE = "report.md"
DPI = 110


def _distributions(criteria: Criteria) -> tuple[tuple[str, str, str, Any], ...]:
    """(column, axis label, file, bound) of each distribution drawn."""
    return (
        ("team.min_obstacle_clearance_plant_m", "min obstacle clearance, plant steps [m]", "clearance.png",
         criteria.min_obstacle_clearance_m),
        ("team.min_inter_agent_distance_plant_m", "min inter-vehicle distance, plant steps [m]",
         "inter_vehicle.png",
         None),
        ("team.connectivity_fraction", "connectivity (fraction of steps, all pairs within d_c)",
         "connectivity.png", None),
        ("reachable_followers.max_steady_rms_m", "worst follower steady RMS [m]", "steady_rms.png",
         criteria.max_steady_rms_m),
        ("worst.solver.longest_fallback_streak_s", "longest fallback streak [s]", "fallback_streak.png",
         criteria.max_fallback_streak_s),
    )  # fmt: skip


def _values(rows: Sequence[dict[str, Any]], column: str) -> np.ndarray:
    values = [row.get(column) for row in rows]
    return np.array([float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)])


def _inter_vehicle_bound(criteria: Criteria, rows: Sequence[dict[str, Any]]) -> float | None:
    radii = _values(rows, "team.r_rb_m")
    return criteria.min_inter_vehicle_factor * float(radii.max()) if radii.size else None


def _figure(
    series: dict[str, Sequence[dict[str, Any]]], column: str, label: str, bound: float | None, path: Path
) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    figure = Figure(figsize=(9.0, 3.4), dpi=DPI)
    FigureCanvasAgg(figure)
    histogram, ecdf = figure.subplots(1, 2)
    everything = np.concatenate([_values(rows, column) for rows in series.values()] or [np.zeros(0)])
    bins = np.histogram_bin_edges(everything, bins=20) if everything.size else 10
    for name, rows in series.items():
        values = np.sort(_values(rows, column))
        tag = f"{name} (n = {values.size})"
        if values.size:
            histogram.hist(values, bins=bins, alpha=0.6, label=tag)
            ecdf.step(values, np.arange(1, values.size + 1) / values.size, where="post", label=tag)
    for axes in (histogram, ecdf):
        if bound is not None:
            axes.axvline(bound, color="tab:red", linestyle="--", linewidth=1.0, label="criterion")
        axes.set_xlabel(label)
        axes.grid(True, alpha=0.3)
    histogram.set_ylabel("missions")
    histogram.yaxis.set_major_locator(MaxNLocator(integer=True))
    ecdf.set_ylabel("fraction of missions ≤ x")
    ecdf.set_ylim(0, 1.02)
    ecdf.legend(fontsize=8, loc="lower right")
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.17, top=0.95, wspace=0.25)
    figure.savefig(path)
    return path


def _quantiles(values: np.ndarray) -> list[str]:
    if not values.size:
        return ["—"] * 5
    return [f"{q:.3f}" for q in (values.min(), *np.percentile(values, [5, 50, 95]), values.max())]


def _count(rows: Sequence[dict[str, Any]], column: str, verdict: str) -> int:
    return sum(1 for row in rows if row.get(column) == verdict)


def _bound_text(criteria: Criteria) -> dict[str, str]:
    return {
        "collision_free_obstacles": f"min obstacle clearance ≥ {criteria.min_obstacle_clearance_m:g} m",
        "collision_free_vehicles": f"min inter-vehicle distance ≥ {criteria.min_inter_vehicle_factor:g}·r_rb",
        "every_step_commanded": f"steps without a command ≤ {criteria.max_steps_without_command}",
        "fallback_streak": f"longest fallback streak ≤ {criteria.max_fallback_streak_s:g} s",
        "in_range": "followers that started within d_c stay within d_c",
        "followers_converge": f"reachable followers' steady RMS ≤ {criteria.max_steady_rms_m:g} m",
    }


def write_report(
    series: dict[str, Sequence[dict[str, Any]]],
    out_dir: Path,
    criteria: Criteria,
    title: str = "Campaign",
    command: str | None = None,
) -> Path:
    """``out_dir/report.md`` and its figures for one or more campaigns (``series``: label → rows)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = list(series)
    lines = [f"# {title}", ""]
    if command:
        lines += [f"Made by `{command}`.", ""]
    lines += [
        "| | " + " | ".join(labels) + " |",
        "|---|" + "---:|" * len(labels),
        "| missions | " + " | ".join(str(len(series[n])) for n in labels) + " |",
        "| passed every criterion | "
        + " | ".join(str(_count(series[n], "pass", "pass")) for n in labels)
        + " |",
        "| errored (no result) | "
        + " | ".join(str(sum(1 for r in series[n] if r.get("error"))) for n in labels)
        + " |",
    ]
    for name in labels:
        wall = _values(series[name], "wall_s")
        if wall.size:
            lines.append(
                f"| wall time a mission, median / max [s] ({name}) | "
                + " | ".join(f"{np.median(wall):.1f} / {wall.max():.1f}" if n == name else "" for n in labels)
                + " |"
            )
    lines += ["", "## Criteria", "", "Pass / fail / not judged (`swarm/campaign/criteria.py`).", ""]
    lines += ["| criterion | bound | " + " | ".join(labels) + " |", "|---|---|" + "---:|" * len(labels)]
    bounds = _bound_text(criteria)
    for criterion in CRITERIA_NAMES:
        column = f"{PASS_PREFIX}{criterion}"
        cells = [
            " / ".join(str(_count(series[n], column, v)) for v in ("pass", "fail", "n/a")) for n in labels
        ]
        lines.append(f"| `{criterion}` | {bounds[criterion]} | " + " | ".join(cells) + " |")

    lines += ["", "## Distributions", "", "| figure | campaign | min | p5 | median | p95 | max |",
              "|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    figures = []
    every_row = [row for rows in series.values() for row in rows]
    for column, label, file, bound in _distributions(criteria):
        if column == "team.min_inter_agent_distance_plant_m":
            bound = _inter_vehicle_bound(criteria, every_row)
        for name in labels:
            lines.append(
                f"| {label} | {name} | " + " | ".join(_quantiles(_values(series[name], column))) + " |"
            )
        figures.append(_figure(series, column, label, bound, out_dir / file))
    lines.append("")
    for path in figures:
        lines += [f"![{path.stem}]({path.name})", ""]

    for name in labels:
        failed = [row for row in series[name] if row.get("pass") != "pass"]
        lines += [f"## Missions that failed ({name}): {len(failed)}", ""]
        if failed:
            lines += ["| mission | failed criteria | error |", "|---|---|---|"]
            for row in sorted(failed, key=lambda r: str(r.get("mission"))):
                which = [c for c in CRITERIA_NAMES if row.get(f"{PASS_PREFIX}{c}") == "fail"]
                error = str(row.get("error") or "").replace("|", "/")[:160]
                lines.append(f"| {row.get('mission')} | {', '.join(which)} | {error} |")
            lines.append("")
    path = out_dir / REPORT_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
