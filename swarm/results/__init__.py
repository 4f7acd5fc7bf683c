"""Results of a run: the time-series files (``timeseries``), ground-truth metrics (``metrics``), the summary
(``summary``); plots (``plots``), the MCAP recording (``scene``, ``recording``) and replay (``replay``)
are imported by name.
"""

from swarm.results.metrics import (
    TeamGeometry,
    TrackingSeries,
    leader_distances,
    obstacle_clearances,
    reconfigurations,
    team_geometry,
    tracking_series,
)
from swarm.results.summary import (
    compute_summary,
    longest_run,
    print_summary_table,
    write_summary,
)
from swarm.results.timeseries import (
    AGENT_COLUMNS,
    FLUSH_EVERY_ROWS,
    INTEGER_COLUMNS,
    LATER_COLUMNS,
    MISSION_FILE,
    OBSTACLES_FILE,
    POSITION_COLUMNS,
    STRING_COLUMNS,
    SUMMARY_FILE,
    TIMESERIES_DIR,
    Run,
    TimeSeriesWriter,
    load_run,
    obstacle_columns,
    read_csv_columns,
)

__all__ = [
    "AGENT_COLUMNS",
    "FLUSH_EVERY_ROWS",
    "INTEGER_COLUMNS",
    "LATER_COLUMNS",
    "MISSION_FILE",
    "OBSTACLES_FILE",
    "POSITION_COLUMNS",
    "Run",
    "STRING_COLUMNS",
    "SUMMARY_FILE",
    "TIMESERIES_DIR",
    "TeamGeometry",
    "TimeSeriesWriter",
    "TrackingSeries",
    "compute_summary",
    "longest_run",
    "leader_distances",
    "load_run",
    "obstacle_clearances",
    "obstacle_columns",
    "print_summary_table",
    "read_csv_columns",
    "reconfigurations",
    "team_geometry",
    "tracking_series",
    "write_summary",
]
