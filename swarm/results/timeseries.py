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
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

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
    "obstacle_clearance_plant_m", "chord_deviation_m",
)  # fmt: skip
LATER_COLUMNS: tuple[str, ...] = ("obstacle_clearance_plant_m", "chord_deviation_m")
"""Columns added since the first files were written: a row or a file without them (an older run
or recording) has them as NaN, which the summary's figures of them leave out.
``obstacle_clearance_plant_m``: the least obstacle clearance [m] over the plant steps of the
period after the row's step, (t_k, t_{k+1}]; ``chord_deviation_m``: how far [m] the plant steps of
that period stray from the straight chord between p_k and p_{k+1} (``swarm.sim.world.PlantPeriodGauge``)."""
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
        """One control step of one agent; ``row`` has exactly the keys ``AGENT_COLUMNS`` (or lacks
        ``LATER_COLUMNS``, an older recording's: NaN)."""
        stream = self._agents.get(agent_id)
        if stream is None:
            raise KeyError(f"no time series for agent {agent_id!r}; agents: {list(self._agents)}")
        if any(c not in row for c in LATER_COLUMNS):
            row = {**dict.fromkeys(LATER_COLUMNS, math.nan), **row}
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
        missing = [c for c in AGENT_COLUMNS if c not in columns and c not in LATER_COLUMNS]
        if missing:
            raise ValueError(f"{path}: missing columns {missing}")
        for column in LATER_COLUMNS:
            columns.setdefault(column, np.full(len(columns["step"]), np.nan))
        agents[agent_id] = columns
    obstacles_path = directory / OBSTACLES_FILE
    obstacles = read_csv_columns(obstacles_path) if obstacles_path.exists() else {}
    return Run(run_dir=run_dir, mission=mission, agents=agents, obstacles=obstacles)


