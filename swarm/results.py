"""Results of a run: the time-series files, their reading back, and summary.json.

Owns the on-disk format of a run directory's results:

- ``DIR/timeseries/<agent_id>.csv``: one row per control step, columns ``AGENT_COLUMNS``;
- ``DIR/timeseries/obstacles.csv``: ``step, t`` then ``o{j}_x, o{j}_y, o{j}_z, o{j}_r`` per obstacle;
- ``DIR/summary.json``: the judged metrics (``compute_summary``), top-level keys ``mission``,
  ``team`` and ``agents`` (drivers may merge in more keys before ``write_summary``).

The CSVs are plain (no comment lines, one row per line) so that any CSV reader, pandas included,
reads them, and floats are written at repr precision so that they round-trip exactly. The
summary is computed from ground truth only (true states, recorded obstacle truth, the mission),
never from what the agents believed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from swarm.mission import Mission, load_mission

AGENT_COLUMNS: tuple[str, ...] = (
    "step", "t",
    "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r",
    "target_x", "target_y", "target_z", "target_phi", "target_theta", "target_psi",
    "target_u", "target_v", "target_w", "target_p", "target_q", "target_r",
    "tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N",
    "applied_X", "applied_Y", "applied_Z", "applied_K", "applied_M", "applied_N",
    "s_v", "s_h_min", "solve_ms", "iterations", "status", "fallback", "filter_active", "saturated",
    "mode",
    "current_est_n", "current_est_e", "current_est_d", "current_n", "current_e", "current_d",
    "leader_msg_age_s", "leader",
)  # fmt: skip
STRING_COLUMNS: tuple[str, ...] = ("status", "mode", "leader")
# Counts and flags are written without a trailing ".0" so the files read naturally; they are
# still parsed as floats (a count may be NaN when no solve happened).
INTEGER_COLUMNS: tuple[str, ...] = ("step", "iterations", "fallback", "filter_active", "saturated")

TIMESERIES_DIR = "timeseries"
OBSTACLES_FILE = "obstacles.csv"
MISSION_FILE = "mission.yaml"
SUMMARY_FILE = "summary.json"
POSITION_COLUMNS: tuple[str, str, str] = ("x", "y", "z")
FLUSH_EVERY_ROWS = 50


def obstacle_columns(n_obstacles: int) -> tuple[str, ...]:
    """Header of obstacles.csv for ``n_obstacles`` obstacles (mission order)."""
    columns = ["step", "t"]
    for j in range(n_obstacles):
        columns += [f"o{j}_x", f"o{j}_y", f"o{j}_z", f"o{j}_r"]
    return tuple(columns)


# ---- writing ---------------------------------------------------------------------------------


def _format_number(value: Any, integer: bool) -> str:
    number = float(value)
    if integer and math.isfinite(number) and number.is_integer():
        return str(int(number))
    # repr of a Python float is the shortest string that parses back to the same double.
    return repr(number)


def _format_string(value: Any) -> str:
    # One row per line is what lets a reader drop a half-written last line after a crash.
    return "" if value is None else str(value).replace("\r", " ").replace("\n", " ")


class _CsvStream:
    """One CSV file written row by row; rows reach the file in whole lines, in batches."""

    def __init__(self, path: Path, columns: Sequence[str], flush_every: int) -> None:
        self.path = path
        self.columns = tuple(columns)
        self._flush_every = flush_every
        self._file = open(path, "w", newline="", encoding="utf-8")
        self._pending = io.StringIO()
        self._writer = csv.writer(self._pending, lineterminator="\n")
        self._n_pending = 0
        self.rows_written = 0
        self._writer.writerow(self.columns)
        self.flush()

    def write(self, fields: list[str]) -> None:
        self._writer.writerow(fields)
        self._n_pending += 1
        self.rows_written += 1
        if self._n_pending >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        # Pending rows are kept out of the file's own buffer, so that buffer never spills a
        # partial line to disk; they go in one write, then to the OS.
        text = self._pending.getvalue()
        if text:
            self._file.write(text)
            self._pending.seek(0)
            self._pending.truncate()
            self._n_pending = 0
        self._file.flush()

    def close(self) -> None:
        if self._file.closed:
            return
        self.flush()
        self._file.close()


class TimeSeriesWriter:
    """Streams the per-step rows of a run to ``out_dir/timeseries/`` as they come.

    Rows are flushed every ``flush_every`` rows per file and on ``close``, so a run that
    crashes midway leaves every flushed row readable. Use as a context manager.
    """

    def __init__(
        self,
        out_dir: Path,
        agent_ids: list[str],
        n_obstacles: int,
        flush_every: int = FLUSH_EVERY_ROWS,
        keep_rows: bool = False,
    ) -> None:
        """``keep_rows``: also keep every row in memory, for ``run`` (the figures of ``swarm
        run`` without reading the files back)."""
        if flush_every < 1:
            raise ValueError(f"flush_every must be at least 1, got {flush_every}")
        if len(set(agent_ids)) != len(agent_ids):
            raise ValueError(f"duplicate agent ids: {agent_ids}")
        stem = Path(OBSTACLES_FILE).stem
        if stem in agent_ids:
            raise ValueError(f"an agent cannot be called {stem!r}: its file would be {OBSTACLES_FILE}")
        if n_obstacles < 0:
            raise ValueError(f"n_obstacles must be non-negative, got {n_obstacles}")
        self.directory = Path(out_dir) / TIMESERIES_DIR
        self.directory.mkdir(parents=True, exist_ok=True)
        self.n_obstacles = n_obstacles
        self._agents: dict[str, _CsvStream] = {}
        self._obstacles: _CsvStream | None = None
        self._kept: dict[str, list[list[Any]]] | None = (
            {name: [] for name in [*agent_ids, OBSTACLES_FILE]} if keep_rows else None
        )
        try:
            for agent_id in agent_ids:
                self._agents[agent_id] = _CsvStream(
                    self.directory / f"{agent_id}.csv", AGENT_COLUMNS, flush_every
                )
            self._obstacles = _CsvStream(
                self.directory / OBSTACLES_FILE, obstacle_columns(n_obstacles), flush_every
            )
        except BaseException:
            self.close()
            raise

    def add_agent_row(self, agent_id: str, row: dict[str, Any]) -> None:
        """One control step of one agent; ``row`` has exactly the keys ``AGENT_COLUMNS``."""
        stream = self._agents.get(agent_id)
        if stream is None:
            raise KeyError(f"no time series for agent {agent_id!r}; agents: {list(self._agents)}")
        if len(row) != len(AGENT_COLUMNS) or not all(c in row for c in AGENT_COLUMNS):
            missing = [c for c in AGENT_COLUMNS if c not in row]
            extra = sorted(set(row) - set(AGENT_COLUMNS))
            raise ValueError(f"{agent_id} row: missing columns {missing}, unknown columns {extra}")
        values: list[Any] = []
        fields: list[str] = []
        for column in AGENT_COLUMNS:
            if column in STRING_COLUMNS:
                text = _format_string(row[column])
                values.append(text)
                fields.append(text)
            else:
                number = float(row[column])
                values.append(number)
                fields.append(_format_number(number, column in INTEGER_COLUMNS))
        stream.write(fields)
        self._keep(agent_id, values)

    def add_obstacle_row(self, step: int, t: float, obstacles: list[tuple[np.ndarray, float]]) -> None:
        """True obstacle centres [m; NED world] and radii [m] at step ``step`` (mission order)."""
        if self._obstacles is None:
            raise RuntimeError("writer is closed")
        if len(obstacles) != self.n_obstacles:
            raise ValueError(f"expected {self.n_obstacles} obstacles, got {len(obstacles)}")
        values = [float(step), float(t)]
        for centre, radius in obstacles:
            centre = np.asarray(centre, dtype=float).reshape(-1)
            if centre.shape != (3,):
                raise ValueError(f"obstacle centre must be a 3-vector, got shape {centre.shape}")
            values += [*centre.tolist(), float(radius)]
        self._obstacles.write([_format_number(v, integer=i == 0) for i, v in enumerate(values)])
        self._keep(OBSTACLES_FILE, values)

    def _keep(self, name: str, values: list[Any]) -> None:
        # What the file reads back as: numbers as floats (repr round-trips them exactly), strings
        # as written.
        if self._kept is not None:
            self._kept[name].append(values)

    def run(self, run_dir: Path, mission: Mission) -> Run:
        """What ``load_run(run_dir)`` reads once the files are closed, from the rows kept in
        memory (``keep_rows``), without reading the files and the mission back (0.22 s for the
        paper mission)."""
        if self._kept is None:
            raise RuntimeError("this writer keeps no rows (keep_rows=False)")
        agents = {
            agent_id: _columns(AGENT_COLUMNS, self._kept[agent_id], STRING_COLUMNS)
            for agent_id in self._agents
        }
        obstacle_header = obstacle_columns(self.n_obstacles)
        obstacles = _columns(obstacle_header, self._kept[OBSTACLES_FILE])
        return Run(run_dir=Path(run_dir), mission=mission, agents=agents, obstacles=obstacles)

    def flush(self) -> None:
        for stream in self._streams():
            stream.flush()

    def close(self) -> None:
        """Write every pending row and close the files; closing twice is harmless."""
        for stream in self._streams():
            stream.close()

    def _streams(self) -> Iterable[_CsvStream]:
        yield from self._agents.values()
        if self._obstacles is not None:
            yield self._obstacles

    def __enter__(self) -> TimeSeriesWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


# ---- reading ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """A run directory read back: the mission and every time series, column → array."""

    run_dir: Path
    mission: Mission
    agents: dict[str, dict[str, np.ndarray]]
    """Agent id (chain order) → column → array (floats; ``STRING_COLUMNS`` as str arrays)."""
    obstacles: dict[str, np.ndarray]
    """Column of obstacles.csv → float array."""

    @property
    def n_obstacles(self) -> int:
        return sum(1 for column in self.obstacles if column.endswith("_r") and column.startswith("o"))


def read_csv_columns(path: Path, string_columns: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Read one time-series CSV into column → array. Only complete lines count: a last line
    without its newline is the half-written row of a crashed run and is dropped."""
    text = Path(path).read_text(encoding="utf-8")
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise ValueError(f"{path}: no header line")
    header = rows[0]
    body = [r for r in rows[1:] if r]
    for number, r in enumerate(body, start=2):
        if len(r) != len(header):
            raise ValueError(f"{path}: line {number} has {len(r)} fields, the header {len(header)}")
    return _columns(header, body, string_columns)


def _columns(
    header: Sequence[str], body: Sequence[Sequence[Any]], string_columns: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Rows of a time series (the fields of its CSV, or the values ``TimeSeriesWriter`` kept)
    as column → array; an empty field is NaN."""
    columns: dict[str, np.ndarray] = {}
    by_column = list(zip(*body, strict=True)) if body else [() for _ in header]
    for name, values in zip(header, by_column, strict=True):
        if name in string_columns:
            columns[name] = np.array(values, dtype=str)
            continue
        try:  # NumPy parses the decimal strings as float() does, and much faster
            numbers = np.array(values, dtype=float)
        except ValueError:
            numbers = np.array([float(v) if v != "" else math.nan for v in values], dtype=float)
        if name == "step":
            if not np.isfinite(numbers).all():  # a row without its step is no row of the series
                raise ValueError("the step column has an empty or non-finite field")
            numbers = numbers.astype(np.int64)
        columns[name] = numbers
    return columns


def load_run(run_dir: Path) -> Run:
    """Read ``run_dir``: its mission.yaml and every agent's and the obstacles' time series."""
    run_dir = Path(run_dir)
    mission = load_mission(run_dir / MISSION_FILE)
    directory = run_dir / TIMESERIES_DIR
    agents: dict[str, dict[str, np.ndarray]] = {}
    for agent_id in mission.chain_order():
        path = directory / f"{agent_id}.csv"
        if not path.exists():
            raise FileNotFoundError(f"{path}: no time series for agent {agent_id} of {mission.name!r}")
        columns = read_csv_columns(path, STRING_COLUMNS)
        missing = [c for c in AGENT_COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"{path}: missing columns {missing}")
        agents[agent_id] = columns
    obstacles_path = directory / OBSTACLES_FILE
    obstacles = read_csv_columns(obstacles_path) if obstacles_path.exists() else {}
    return Run(run_dir=run_dir, mission=mission, agents=agents, obstacles=obstacles)


# ---- ground-truth geometry ---------------------------------------------------------------------


@dataclass(frozen=True)
class TeamGeometry:
    """True positions of every agent and obstacle on the steps that all files recorded."""

    steps: np.ndarray
    """Step numbers, ascending (n,)."""
    t: np.ndarray
    """Mission time [s] (n,)."""
    positions: dict[str, np.ndarray]
    """Agent id → true position [m; NED world] (n, 3)."""
    obstacle_centres: np.ndarray
    """(n, J, 3) [m; NED world]."""
    obstacle_radii: np.ndarray
    """(n, J) [m]."""


def _rows_at(steps: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    order = np.argsort(steps, kind="stable")
    return order[np.searchsorted(steps[order], wanted)]


def _aligned(columns: dict[str, np.ndarray], name: str, steps: np.ndarray, missing: Any) -> np.ndarray:
    """Column ``name`` of one agent at ``steps``, ``missing`` where the agent has no row."""
    values = columns[name]
    out = np.full(len(steps), missing, dtype=values.dtype if values.dtype.kind in "fc" else object)
    present = np.isin(steps, columns["step"])
    out[present] = values[_rows_at(columns["step"], steps[present])]
    return out


def team_geometry(run: Run) -> TeamGeometry:
    """Align every agent and the obstacles on the steps any agent recorded. An agent without a row
    at a step (lost: killed, or its process crashed) has NaN positions there, which team metrics
    leave out; obstacles missing from obstacles.csv are placed from the mission (the same function
    that wrote the file)."""
    from swarm.world import obstacles_at

    steps = np.unique(np.concatenate([columns["step"] for columns in run.agents.values()]))
    dt = run.mission.timing.control_dt_s
    t = steps * dt
    positions: dict[str, np.ndarray] = {}
    for agent_id, columns in run.agents.items():
        positions[agent_id] = np.column_stack([_aligned(columns, c, steps, np.nan) for c in POSITION_COLUMNS])
        recorded_t = _aligned(columns, "t", steps, np.nan)
        t = np.where(np.isnan(recorded_t), t, recorded_t)
    n_obstacles = run.n_obstacles or len(run.mission.obstacles)
    centres = np.zeros((len(steps), n_obstacles, 3))
    radii = np.zeros((len(steps), n_obstacles))
    recorded = run.obstacles.get("step", np.zeros(0)) if run.n_obstacles else np.zeros(0)
    in_file = np.isin(steps, recorded)
    if in_file.any():
        rows = _rows_at(recorded, steps[in_file])
        for j in range(n_obstacles):
            centres[in_file, j] = np.column_stack([run.obstacles[f"o{j}_{axis}"][rows] for axis in "xyz"])
            radii[in_file, j] = run.obstacles[f"o{j}_r"][rows]
    for k in np.nonzero(~in_file)[0]:
        for j, obstacle in enumerate(obstacles_at(run.mission, float(t[k]))):
            centres[k, j], radii[k, j] = obstacle.position, obstacle.radius
    return TeamGeometry(steps, t, positions, centres, radii)


def obstacle_clearances(geometry: TeamGeometry, r_rb: float) -> dict[str, np.ndarray]:
    """Agent id → (n, J) surface clearance ‖p_i − o_j‖ − r_rb − r_ob [m]; negative is a collision."""
    return {
        agent_id: np.linalg.norm(p[:, None, :] - geometry.obstacle_centres, axis=2)
        - r_rb
        - geometry.obstacle_radii
        for agent_id, p in geometry.positions.items()
    }


def leader_distances(run: Run, geometry: TeamGeometry) -> dict[str, np.ndarray]:
    """Follower id → centre distance to the leader it followed at each step [m] (n,), chain
    order: the mission's leader, or after a reconfiguration the one its ``leader`` column names;
    NaN while it followed no one (detached) or either vehicle has no row."""
    out: dict[str, np.ndarray] = {}
    for agent_id in run.mission.chain_order():
        mission_leader = run.mission.vehicle(agent_id).leader
        if mission_leader is None:
            continue
        columns = run.agents[agent_id]
        if "leader" in columns:
            followed = _aligned(columns, "leader", geometry.steps, mission_leader)
        else:
            followed = np.full(len(geometry.steps), mission_leader, dtype=object)
        distance = np.full(len(geometry.steps), np.nan)
        for leader in set(followed) - {"-"}:
            if leader in geometry.positions:
                at = followed == leader
                delta = geometry.positions[agent_id][at] - geometry.positions[leader][at]
                distance[at] = np.linalg.norm(delta, axis=1)
        out[agent_id] = distance
    return out


def reconfigurations(run: Run) -> list[dict[str, Any]]:
    """Every change of the leader an agent followed, from its ``leader`` column: time, agent,
    from, to ("-": followed no one, holding)."""
    events = []
    for agent_id, columns in run.agents.items():
        if "leader" not in columns or not len(columns["leader"]):
            continue
        leaders = columns["leader"]
        for k in np.nonzero(leaders[1:] != leaders[:-1])[0] + 1:
            events.append(
                {
                    "t": float(columns["t"][k]),
                    "agent": agent_id,
                    "from": str(leaders[k - 1]),
                    "to": str(leaders[k]),
                }
            )
    return sorted(events, key=lambda e: (e["t"], e["agent"]))


@dataclass(frozen=True)
class TrackingSeries:
    """Truth tracking error of one agent and the windows it is judged on."""

    t: np.ndarray
    error: np.ndarray
    """‖p − reference position‖ [m] (n,)."""
    reference: np.ndarray
    """The position the agent should be at [m; NED world] (n, 3)."""
    settled: np.ndarray
    """t ≥ settle_s (n,) bool."""
    steady: np.ndarray
    """Settled and outside transients, obstacle neighbourhoods and out-of-range requests (n,) bool."""


def _switch_mask(t: np.ndarray, index: np.ndarray, transient_s: float) -> np.ndarray:
    """True within transient_s of each step whose segment index differs from the previous step's."""
    inside = np.zeros(len(t), dtype=bool)
    for k in np.nonzero(index[1:] != index[:-1])[0] + 1:
        # The tolerance keeps a step at exactly t_switch + transient_s out of the transient
        # despite rounding in t.
        inside |= (t >= t[k]) & (t < t[k] + transient_s - 1e-9)
    return inside


def tracking_series(run: Run, geometry: TeamGeometry | None = None) -> dict[str, TrackingSeries]:
    """Agent id → truth tracking error. The head is judged against η_r,pos(t); a follower
    against p_L(t) + A_i,pos(t), with p_L its leader's TRUE position at the same step."""
    geometry = team_geometry(run) if geometry is None else geometry
    mission = run.mission
    metrics = mission.metrics
    t = geometry.t
    poses, _, reference_index = mission.reference_along(t)
    reference = poses[:, :3]
    reference_switch = _switch_mask(t, reference_index, metrics.transient_s)
    settled = t >= metrics.settle_s
    reach = geometry.obstacle_radii + mission.controller.safety_radius_m + metrics.obstacle_margin_m

    out: dict[str, TrackingSeries] = {}
    for agent_id in mission.chain_order():
        leader = mission.vehicle(agent_id).leader
        if leader is None:
            target = reference
            excluded = reference_switch.copy()
        else:
            vectors, _, formation_index = mission.formation_along(agent_id, t)
            offset = vectors[:, :3]
            target = geometry.positions[leader] + offset
            # The head's path switching moves every follower's target too.
            excluded = reference_switch | _switch_mask(t, formation_index, metrics.transient_s)
            excluded |= np.linalg.norm(offset, axis=1) > mission.communication_range_m
        if reach.shape[1]:
            near = np.linalg.norm(target[:, None, :] - geometry.obstacle_centres, axis=2) <= reach
            excluded |= near.any(axis=1)
        error = np.linalg.norm(geometry.positions[agent_id] - target, axis=1)
        out[agent_id] = TrackingSeries(t, error, target, settled, settled & ~excluded)
    return out


# ---- summary ---------------------------------------------------------------------------------


def _json_safe(value: Any) -> Any:
    """Plain Python types for json; NaN and infinities become None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_json_safe(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        return number if math.isfinite(number) else None
    return value


def _finite(values: np.ndarray) -> np.ndarray:
    """The values that exist (NaN marks a vehicle without data at a step)."""
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def _min(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.min(values)) if values.size else None


def _max(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.max(values)) if values.size else None


def _rms(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else None


def _fraction(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if mask.size else None


DEADLINE_MISS_STATUS = "deadline_miss"
"""Status of a real-time step the vehicle missed (``agents.process``)."""


def _solver_stats(columns: dict[str, np.ndarray]) -> dict[str, Any]:
    # Real time: a step the vehicle's computer missed holds the last input and solves nothing.
    solved = columns["status"] != DEADLINE_MISS_STATUS
    solve_ms = columns["solve_ms"][solved]
    timed = solve_ms[np.isfinite(solve_ms)]
    return {
        "solves": int(np.count_nonzero(solved)),
        "failures": int(np.count_nonzero((columns["fallback"] == 1) & solved)),
        "deadline_misses": int(np.count_nonzero(~solved)),
        "median_ms": float(np.median(timed)) if timed.size else None,
        "p99_ms": float(np.percentile(timed, 99)) if timed.size else None,
        "max_ms": float(np.max(timed)) if timed.size else None,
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

    pair_distances = []
    for i, a in enumerate(order):
        for b in order[i + 1 :]:
            pair_distances.append(np.linalg.norm(geometry.positions[a] - geometry.positions[b], axis=1))
    all_pairs = np.concatenate(pair_distances) if pair_distances else np.zeros(0)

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
            "solver": _solver_stats(columns),
            "input_saturation_fraction": _fraction(columns["saturated"] == 1),
            "filter_active_fraction": _fraction(columns["filter_active"] == 1),
            "hold_fraction": _fraction(columns["mode"] == "hold"),
        }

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
        ("solves / failures", f"{_cell(solver.get('solves'))} / {_cell(solver.get('failures'))}"),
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
