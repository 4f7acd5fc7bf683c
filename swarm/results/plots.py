"""Figures of a run, drawn from its time series (``swarm.results.Run``) into PNG files.

Owns the figure set: the 3-D trajectories (paper Fig. 3), poses against targets (Fig. 4),
commanded forces against their bounds (Fig. 5), leader distances and obstacle clearances, and
the truth tracking errors with the windows the summary does not judge. Figures are drawn on
matplotlib's Agg canvas directly, without pyplot, so nothing needs a display or touches global
figure state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from swarm.results import Run, TeamGeometry, obstacle_clearances, team_geometry, tracking_series

DPI = 110
POSE_ROWS: tuple[tuple[str, str], ...] = (
    ("x", "x north [m]"),
    ("y", "y east [m]"),
    ("z", "z down [m]"),
    ("phi", "φ roll [rad]"),
    ("theta", "θ pitch [rad]"),
    ("psi", "ψ yaw [rad]"),
)
CONTROL_ROWS: tuple[tuple[str, str], ...] = (
    ("tau_X", "τ_X surge [N]"),
    ("tau_Y", "τ_Y sway [N]"),
    ("tau_Z", "τ_Z heave [N]"),
    ("tau_K", "τ_K roll [N·m]"),
    ("tau_M", "τ_M pitch [N·m]"),
    ("tau_N", "τ_N yaw [N·m]"),
)
STATIC_OBSTACLE_COLOUR = "0.45"
MOVING_OBSTACLE_COLOUR = "tab:pink"  # the paper draws the moving obstacle's path in pink
REFERENCE_COLOUR = "black"


def _colours(agent_ids: list[str]) -> dict[str, str]:
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:olive"]
    return {agent_id: palette[i % len(palette)] for i, agent_id in enumerate(agent_ids)}


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(figure)
    return figure


@dataclass(frozen=True)
class Margins:
    """Space around the axes [in] and between stacked axes [fraction of an axes' height], fixed
    per figure instead of ``tight_layout``, which lays out every text once more before the save:
    0.48 s of CPU for the five figures of the paper mission, a quarter of their drawing. The
    values are what ``tight_layout`` chose there (left 0.53–0.79 in, hspace 0.11–0.18), widened
    so that tick labels two characters longer still fit."""

    left: float
    right: float = 0.2
    top: float = 0.4
    bottom: float = 0.62
    hspace: float = 0.0

    def apply(self, figure: Figure) -> None:
        width, height = figure.get_size_inches()
        figure.subplots_adjust(
            left=self.left / width,
            right=1.0 - self.right / width,
            top=1.0 - self.top / height,
            bottom=self.bottom / height,
            hspace=self.hspace,
        )


STACKED = Margins(left=0.95, hspace=0.16)
"""Stacked time plots whose y tick labels are up to about four characters (poses, forces)."""
TITLED_STACKS = Margins(left=0.8, hspace=0.24)
"""Stacked plots with a title over every axes and short y tick labels (tracking errors)."""
THREE_D = Margins(left=0.15, right=0.15, top=0.4, bottom=0.15)


def _save(figure: Figure, path: Path, margins: Margins) -> Path:
    margins.apply(figure)
    figure.savefig(path, dpi=DPI)
    return path


def _sphere(ax: Axes, centre: np.ndarray, radius: float, colour: str, alpha: float) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 20), np.linspace(0, np.pi, 12))
    ax.plot_surface(
        centre[0] + radius * np.cos(u) * np.sin(v),
        centre[1] + radius * np.sin(u) * np.sin(v),
        centre[2] + radius * np.cos(v),
        color=colour,
        alpha=alpha,
        linewidth=0,
        shade=True,
    )


def _obstacle_paths(run: Run, geometry: TeamGeometry) -> list[tuple[np.ndarray, float]]:
    """Per obstacle: centres over the recorded steps (n, 3) and radius. Falls back to the
    mission when nothing was recorded, so the figure still shows where they were."""
    if geometry.obstacle_centres.shape[1] and len(geometry.t):
        return [
            (geometry.obstacle_centres[:, j, :], float(geometry.obstacle_radii[0, j]))
            for j in range(geometry.obstacle_centres.shape[1])
        ]
    times = geometry.t if len(geometry.t) else np.array([0.0, run.mission.duration_s])
    return [(np.array([o.position_at(float(t)) for t in times]), o.radius) for o in run.mission.obstacles]


def _trajectories_3d(run: Run, geometry: TeamGeometry, colours: dict[str, str], path: Path) -> Path:
    figure = _new_figure(9.0, 7.5)
    ax = figure.add_subplot(projection="3d")
    extent: list[np.ndarray] = []
    handles: list[Line2D | Patch] = []
    head = run.mission.head

    for agent_id, columns in run.agents.items():
        p = np.column_stack([columns["x"], columns["y"], columns["z"]])
        if not len(p):
            continue
        extent.append(p)
        colour = colours[agent_id]
        (line,) = ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, linewidth=1.6, label=agent_id)
        ax.scatter(*p[0], color=colour, marker="o", s=25)
        ax.scatter(*p[-1], color=colour, marker="s", s=25)
        handles.append(line)

    head_t = run.agents[head]["t"]
    times = head_t if len(head_t) else np.linspace(0.0, run.mission.duration_s, 200)
    reference = run.mission.reference_along(np.asarray(times, dtype=float))[0][:, :3]
    extent.append(reference)
    (line,) = ax.plot(
        reference[:, 0], reference[:, 1], reference[:, 2],
        linestyle="--", color=REFERENCE_COLOUR, linewidth=1.0, label=f"{head} reference",
    )  # fmt: skip
    handles.append(line)

    any_static = any_moving = False
    for centres, radius in _obstacle_paths(run, geometry):
        moving = bool(np.ptp(centres, axis=0).max() > 1e-9)
        extent.append(centres - radius)
        extent.append(centres + radius)
        if moving:
            any_moving = True
            ax.plot(centres[:, 0], centres[:, 1], centres[:, 2], color=MOVING_OBSTACLE_COLOUR, linewidth=2.0)
            for k in np.linspace(0, len(centres) - 1, 4).round().astype(int):
                _sphere(ax, centres[k], radius, MOVING_OBSTACLE_COLOUR, 0.3)
        else:
            any_static = True
            _sphere(ax, centres[0], radius, STATIC_OBSTACLE_COLOUR, 0.35)
    if any_static:
        handles.append(Patch(color=STATIC_OBSTACLE_COLOUR, alpha=0.5, label="static obstacle"))
    if any_moving:
        handles.append(Line2D([], [], color=MOVING_OBSTACLE_COLOUR, linewidth=2.0, label="moving obstacle"))
    handles.append(Line2D([], [], color="0.3", marker="o", linestyle="", label="start"))
    handles.append(Line2D([], [], color="0.3", marker="s", linestyle="", label="end"))

    if extent:
        points = np.vstack(extent)
        points = points[np.all(np.isfinite(points), axis=1)]
        if len(points):
            low, high = points.min(axis=0), points.max(axis=0)
            # Equal scale on every axis keeps spheres round; a narrow axis (missions are long
            # and flat) gets wider limits rather than a squashed box, so its ticks stay legible.
            span = np.maximum(high - low, 0.3 * max(float((high - low).max()), 1.0))
            centre = (low + high) / 2
            ax.set_xlim(centre[0] - span[0] / 2, centre[0] + span[0] / 2)
            ax.set_ylim(centre[1] - span[1] / 2, centre[1] + span[1] / 2)
            ax.set_zlim(centre[2] - span[2] / 2, centre[2] + span[2] / 2)
            ax.set_box_aspect(span, zoom=0.95)
            for axis, length in zip((ax.xaxis, ax.yaxis, ax.zaxis), span, strict=True):
                n_ticks = max(3, int(round(8 * length / span.max())))
                axis.set_major_locator(MaxNLocator(n_ticks))
    ax.invert_zaxis()  # NED: down is down
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y east [m]")
    ax.set_zlabel("z down [m]")
    ax.set_title(f"Trajectories — {run.mission.name}")
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    return _save(figure, path, THREE_D)


def _poses(run: Run, geometry: TeamGeometry, colours: dict[str, str], path: Path) -> Path:
    figure = _new_figure(10.0, 13.0)
    axes = figure.subplots(len(POSE_ROWS), 1, sharex=True)
    for ax, (column, label) in zip(axes, POSE_ROWS, strict=True):
        for agent_id, columns in run.agents.items():
            colour = colours[agent_id]
            ax.plot(columns["t"], columns[column], color=colour, linewidth=1.3, label=agent_id)
            ax.plot(
                columns["t"], columns[f"target_{column}"],
                color=colour, linestyle="--", linewidth=1.0, alpha=0.8, label=f"{agent_id} target",
            )  # fmt: skip
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper left", ncol=len(run.agents), fontsize=8)
    axes[0].set_title("Pose (solid) and the controller's own target (dashed)")
    axes[-1].set_xlabel("t [s]")
    return _save(figure, path, STACKED)


def _controls(run: Run, geometry: TeamGeometry, colours: dict[str, str], path: Path) -> Path:
    controller = run.mission.controller
    figure = _new_figure(10.0, 13.0)
    axes = figure.subplots(len(CONTROL_ROWS), 1, sharex=True)
    for i, (ax, (column, label)) in enumerate(zip(axes, CONTROL_ROWS, strict=True)):
        limit = controller.force_limit_n if i < 3 else controller.torque_limit_nm
        for agent_id, columns in run.agents.items():
            ax.plot(columns["t"], columns[column], color=colours[agent_id], linewidth=1.0, label=agent_id)
        ax.axhline(limit, color="black", linestyle=":", linewidth=1.0, label="limit")
        ax.axhline(-limit, color="black", linestyle=":", linewidth=1.0)
        ax.set_ylim(-1.15 * limit, 1.15 * limit)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", ncol=len(run.agents) + 1, fontsize=8)
    axes[0].set_title("Commanded generalized force after the safety filter")
    axes[-1].set_xlabel("t [s]")
    return _save(figure, path, STACKED)


def _leader_distances(run: Run, geometry: TeamGeometry, colours: dict[str, str], path: Path) -> Path:
    mission = run.mission
    figure = _new_figure(10.0, 7.5)
    top, bottom = figure.subplots(2, 1, sharex=True)
    for agent_id in mission.chain_order():
        leader = mission.vehicle(agent_id).leader
        if leader is None:
            continue
        distance = np.linalg.norm(geometry.positions[agent_id] - geometry.positions[leader], axis=1)
        top.plot(geometry.t, distance, color=colours[agent_id], label=f"{leader} – {agent_id}")
    top.axhline(
        mission.communication_range_m, color="tab:red", linestyle="--",
        label=f"d_c = {mission.communication_range_m:g} m",
    )  # fmt: skip
    top.set_ylabel("leader distance [m]")
    top.set_title("Leader-follower distance (true positions)")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper left", fontsize=8)

    clearances = obstacle_clearances(geometry, mission.controller.safety_radius_m)
    if geometry.obstacle_centres.shape[1]:
        for agent_id, clearance in clearances.items():
            bottom.plot(geometry.t, clearance.min(axis=1), color=colours[agent_id], label=agent_id)
        bottom.axhline(0.0, color="tab:red", linestyle="--", label="contact")
        bottom.legend(loc="upper left", fontsize=8)
    else:
        bottom.text(0.5, 0.5, "no obstacles", ha="center", va="center", transform=bottom.transAxes)
    bottom.set_ylabel("obstacle clearance [m]")
    bottom.set_title("Min over obstacles of ‖p − o‖ − r_rb − r_ob")
    bottom.set_xlabel("t [s]")
    bottom.grid(True, alpha=0.3)
    return _save(figure, path, STACKED)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every maximal run of True in mask."""
    runs: list[tuple[int, int]] = []
    start = None
    for k, value in enumerate(mask):
        if value and start is None:
            start = k
        elif not value and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(mask) - 1))
    return runs


def _tracking_errors(run: Run, geometry: TeamGeometry, colours: dict[str, str], path: Path) -> Path:
    series = tracking_series(run, geometry)
    figure = _new_figure(10.0, 2.6 * len(series) + 1.0)
    axes = figure.subplots(len(series), 1, sharex=True, squeeze=False)[:, 0]
    half_step = run.mission.timing.control_dt_s / 2
    for ax, (agent_id, s) in zip(axes, series.items(), strict=True):
        for first, last in _runs(~s.steady):
            ax.axvspan(s.t[first] - half_step, s.t[last] + half_step, color="0.85", linewidth=0)
        ax.plot(s.t, s.error, color=colours[agent_id], linewidth=1.2, label=agent_id)
        steady = s.error[s.steady]
        rms = f"{np.sqrt(np.mean(steady**2)):.3f} m" if steady.size else "—"
        leader = run.mission.vehicle(agent_id).leader
        against = "η_r" if leader is None else f"p_{leader} + A"
        ax.set_title(f"{agent_id}: ‖p − ({against})‖, steady RMS {rms}", fontsize=10)
        ax.set_ylabel("error [m]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        ax.legend(
            handles=[
                Line2D([], [], color=colours[agent_id], label=agent_id),
                Patch(color="0.85", label="not judged (settling, transient, obstacle, out of range)"),
            ],
            loc="upper right",
            fontsize=8,
        )
    axes[-1].set_xlabel("t [s]")
    return _save(figure, path, TITLED_STACKS)


FigureDrawer = Callable[[Run, TeamGeometry, dict[str, str], Path], Path]
FIGURES: dict[str, FigureDrawer] = {
    "trajectories_3d.png": _trajectories_3d,
    "poses.png": _poses,
    "controls.png": _controls,
    "leader_distances.png": _leader_distances,
    "tracking_errors.png": _tracking_errors,
}
"""Every figure of a run: its file name and what draws it, in the order they are listed."""
SLOWEST_FIRST = (
    "controls.png",
    "poses.png",
    "tracking_errors.png",
    "leader_distances.png",
    "trajectories_3d.png",
)
"""The order the workers take the figures in: costliest first, so that two workers end at about
the same time."""


def draw_figure(name: str, run: Run, out_dir: Path, geometry: TeamGeometry | None = None) -> Path:
    """Draw one figure of ``FIGURES`` into ``out_dir`` (created if needed); return its path.
    ``geometry``: ``team_geometry(run)``, when the caller has it (0.1 s on the paper mission)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    geometry = team_geometry(run) if geometry is None else geometry
    return FIGURES[name](run, geometry, _colours(list(run.agents)), out_dir / name)


def make_plots(run: Run, out_dir: Path) -> list[Path]:
    """Draw every figure of ``run`` into ``out_dir`` (created if needed), one after the other, in
    this process; return the PNG paths."""
    geometry = team_geometry(run)
    return [draw_figure(name, run, out_dir, geometry) for name in FIGURES]
