"""Tests of swarm.results (time-series files, summary.json) and swarm.results.plots, on a tiny synthetic
run whose every metric can be worked out by hand.

The synthetic run (dt = 0.5 s, t = 0 … 40 s, 81 steps; r_rb = 0.5 m, d_c = 20 m):

- auv1 (head) tracks η_r = [t, 0, 0] with a constant true offset of 0.3 m east:
  p1 = [t, 0.3, 0].
- auv2 follows auv1 with A_2 = [-4, 0, 0] on [0, 20], [-25, 0, 0] on (20, 30] (beyond d_c),
  [-6, 0, 0] on (30, 40]; its true position is p1 + A_2 + [0, 0, 0.4], except 1.4 m below
  instead of 0.4 m during the transient after the switch at 30 s (t = 30.5 … 34).
- One static obstacle at (8, 0.3, 1.8), radius 1 m; obstacle_margin 1 m, so the steady windows
  exclude a reference within 2.5 m of its centre.
- The agents' own targets are deliberately wrong: the summary must not use them.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm.mission import load_mission, mission_from_dict
from swarm.results import (
    AGENT_COLUMNS,
    LATER_COLUMNS,
    STRING_COLUMNS,
    TimeSeriesWriter,
    compute_summary,
    load_run,
    longest_run,
    print_summary_table,
    read_csv_columns,
    tracking_series,
    write_summary,
)
from swarm.results.plots import FIGURES, SLOWEST_FIRST, make_plots
from swarm.runtime.plot_workers import PlotWorkers

DT = 0.5
N_STEPS = 81  # t = 0, 0.5, …, 40
OBSTACLE = np.array([8.0, 0.3, 1.8])
OBSTACLE_RADIUS = 1.0


def mission_dict() -> dict:
    return {
        "version": 1,
        "name": "tiny",
        "duration_s": 40.0,
        "timing": {"control_dt_s": DT, "plant_dt_s": DT},
        "team": [
            {"id": "auv1", "initial_pose": [0, 0.3, 0, 0, 0, 0]},
            {"id": "auv2", "leader": "auv1", "initial_pose": [-4, 0.3, 0.4, 0, 0, 0]},
        ],
        "reference": [
            {"start_s": 0, "end_s": 40, "pose": {"a": [0, 0, 0, 0, 0, 0], "b": [1, 0, 0, 0, 0, 0]}}
        ],
        "formation": [
            {"start_s": 0, "end_s": 20, "vectors": {"auv2": {"a": [-4, 0, 0, 0, 0, 0]}}},
            {"start_s": 20, "end_s": 30, "vectors": {"auv2": {"a": [-25, 0, 0, 0, 0, 0]}}},
            {"start_s": 30, "end_s": 40, "vectors": {"auv2": {"a": [-6, 0, 0, 0, 0, 0]}}},
        ],
        "obstacles": [{"position": OBSTACLE.tolist(), "radius": OBSTACLE_RADIUS}],
        "communication_range_m": 20.0,
        "controller": {"safety_radius_m": 0.5},
        "metrics": {"settle_s": 5.0, "transient_s": 4.0, "obstacle_margin_m": 1.0},
    }


def formation_x(t: float) -> float:
    if t <= 20:
        return -4.0
    if t <= 30:
        return -25.0
    return -6.0


def follower_depth_offset(t: float) -> float:
    return 1.4 if 30.5 <= t <= 34.0 else 0.4


def agent_row(step: int, t: float, position: np.ndarray) -> dict:
    row: dict = {column: 0.0 for column in AGENT_COLUMNS}
    row.update(step=step, t=t, x=position[0], y=position[1], z=position[2])
    # A belief far from the truth: any use of target_* in the summary shows up in the numbers.
    row.update(target_x=position[0] + 3.0, target_y=position[1] - 2.0, target_z=position[2] + 1.0)
    row.update(tau_X=10.0 * math.sin(t), tau_N=2.0 * math.cos(t))
    row.update(
        solve_ms=float(step),
        iterations=12,
        status="fallback:Restoration_Failed" if step % 10 == 0 else "Solve_Succeeded",
        fallback=1 if step % 10 == 0 else 0,
        filter_active=1 if step % 2 == 0 else 0,
        saturated=1 if step < 8 else 0,
        mode="hold" if step >= N_STEPS - 3 else "track",
        leader_msg_age_s=math.nan,
        leader="-",
        # Not measured here (as in a file written before these columns): the plant-resolution
        # figures have their own tests.
        obstacle_clearance_plant_m=math.nan,
        chord_deviation_m=math.nan,
    )
    return row


def write_tiny_run(run_dir: Path, mission: dict | None = None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    mission = mission_dict() if mission is None else mission
    mission_from_dict(mission)  # the file must be a valid mission
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(mission, sort_keys=False))
    with TimeSeriesWriter(run_dir, ["auv1", "auv2"], n_obstacles=1) as writer:
        for step in range(N_STEPS):
            t = step * DT
            p1 = np.array([t, 0.3, 0.0])
            p2 = p1 + np.array([formation_x(t), 0.0, follower_depth_offset(t)])
            writer.add_agent_row("auv1", agent_row(step, t, p1))
            follower = agent_row(step, t, p2)
            follower["leader_msg_age_s"] = 0.0
            follower["leader"] = "auv1"
            writer.add_agent_row("auv2", follower)
            writer.add_obstacle_row(step, t, [(OBSTACLE.copy(), OBSTACLE_RADIUS)])


@pytest.fixture()
def tiny_run(tmp_path: Path) -> Path:
    run_dir = tmp_path / "run"
    write_tiny_run(run_dir)
    return run_dir


# ---- files -----------------------------------------------------------------------------------


def test_writer_round_trips_numbers_and_strings_exactly(tmp_path: Path) -> None:
    awkward = [0.1 + 0.2, 1.0 / 3.0, -1e-300, 123456789.123456789, math.pi * 1e7, 5e-324]
    with TimeSeriesWriter(tmp_path, ["auv1"], n_obstacles=2) as writer:
        for step, value in enumerate(awkward):
            row = {column: value for column in AGENT_COLUMNS}
            row.update(step=step, status='odd, "quoted"\nstatus', mode="track", leader_msg_age_s=math.nan)
            writer.add_agent_row("auv1", row)
            writer.add_obstacle_row(step, value, [(np.array([value, 1.0, 2.0]), 0.5), (np.zeros(3), value)])

    header = (tmp_path / "timeseries" / "auv1.csv").read_text().splitlines()[0]
    assert header == ",".join(AGENT_COLUMNS)
    columns = read_csv_columns(tmp_path / "timeseries" / "auv1.csv", STRING_COLUMNS)
    assert columns["step"].tolist() == list(range(len(awkward)))
    assert columns["x"].tolist() == awkward  # bit-exact, not approximately
    assert columns["solve_ms"].tolist() == awkward
    assert np.isnan(columns["leader_msg_age_s"]).all()
    assert columns["status"].tolist() == ['odd, "quoted" status'] * len(awkward)
    assert columns["mode"].dtype.kind == "U"

    obstacles = read_csv_columns(tmp_path / "timeseries" / "obstacles.csv")
    assert list(obstacles) == ["step", "t", "o0_x", "o0_y", "o0_z", "o0_r", "o1_x", "o1_y", "o1_z", "o1_r"]
    assert obstacles["o0_x"].tolist() == awkward
    assert obstacles["o1_r"].tolist() == awkward


def test_kept_rows_are_what_load_run_reads_back(tmp_path: Path) -> None:
    """``swarm run`` draws its figures and writes its summary from the rows the writer kept:
    they must be the files' content, array for array (dtype, NaN, strings as written)."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(mission_dict(), sort_keys=False))
    mission = load_mission(run_dir / "mission.yaml")
    awkward = [0.1 + 0.2, -1e-300, 123456789.123456789, 5e-324, math.inf, 2.0**60]
    with TimeSeriesWriter(run_dir, ["auv1", "auv2"], n_obstacles=1, keep_rows=True) as writer:
        for step in range(N_STEPS):
            t = step * DT
            for agent_id in ("auv1", "auv2"):
                row = agent_row(step, t, np.array([t, awkward[step % len(awkward)], 0.0]))
                row["status"] = 'odd, "quoted"\nstatus' if step == 3 else row["status"]
                row["iterations"] = math.nan if step == 4 else row["iterations"]
                writer.add_agent_row(agent_id, row)
            writer.add_obstacle_row(step, t, [(OBSTACLE.copy(), awkward[step % len(awkward)])])
    kept = writer.run(run_dir, mission)
    read = load_run(run_dir)
    assert kept.run_dir == read.run_dir and kept.mission == read.mission
    for kept_columns, read_columns in [
        *((kept.agents[a], read.agents[a]) for a in ("auv1", "auv2")),
        (kept.obstacles, read.obstacles),
    ]:
        assert list(kept_columns) == list(read_columns)
        for name, array in read_columns.items():
            assert kept_columns[name].dtype == array.dtype, name
            assert np.array_equal(kept_columns[name], array, equal_nan=array.dtype.kind == "f"), name
    assert read.agents["auv1"]["status"][3] == 'odd, "quoted" status'
    assert np.isnan(read.agents["auv1"]["iterations"][4])

    with TimeSeriesWriter(tmp_path / "other", ["auv1"], n_obstacles=0) as plain:
        pass
    with pytest.raises(RuntimeError, match="keeps no rows"):
        plain.run(tmp_path / "other", mission)


def test_writer_rejects_malformed_rows(tmp_path: Path) -> None:
    with TimeSeriesWriter(tmp_path, ["auv1"], n_obstacles=1) as writer:
        row = {column: 0.0 for column in AGENT_COLUMNS}
        with pytest.raises(KeyError):
            writer.add_agent_row("auv9", row)
        with pytest.raises(ValueError, match="missing columns \\['t'\\]"):
            writer.add_agent_row("auv1", {k: v for k, v in row.items() if k != "t"})
        with pytest.raises(ValueError, match="unknown columns \\['extra'\\]"):
            writer.add_agent_row("auv1", {**row, "extra": 1.0})
        with pytest.raises(ValueError, match="expected 1 obstacles"):
            writer.add_obstacle_row(0, 0.0, [])
    with pytest.raises(ValueError, match="obstacles"):
        TimeSeriesWriter(tmp_path / "other", ["obstacles"], n_obstacles=0)


def test_pandas_reads_the_files(tiny_run: Path) -> None:
    pd = pytest.importorskip("pandas")
    frame = pd.read_csv(tiny_run / "timeseries" / "auv2.csv")
    assert list(frame.columns) == list(AGENT_COLUMNS)
    assert len(frame) == N_STEPS
    assert frame["x"].iloc[-1] == 40.0 - 6.0


CRASHING_WRITER = textwrap.dedent(
    """
    import os, sys
    from pathlib import Path
    import numpy as np
    from swarm.results import AGENT_COLUMNS, TimeSeriesWriter

    writer = TimeSeriesWriter(Path(sys.argv[1]), ["auv1", "auv2"], n_obstacles=1, flush_every=50)
    for step in range(120):
        for agent_id in ("auv1", "auv2"):
            row = {column: float(step) for column in AGENT_COLUMNS}
            row.update(status="Solve_Succeeded", mode="track")
            writer.add_agent_row(agent_id, row)
        writer.add_obstacle_row(step, float(step), [(np.zeros(3), 1.0)])
    os._exit(3)  # dies without closing the writer or running any clean-up
    """
)


def test_crash_midway_leaves_flushed_rows_readable(tmp_path: Path) -> None:
    run_dir = tmp_path / "crashed"
    result = subprocess.run([sys.executable, "-c", CRASHING_WRITER, str(run_dir)], check=False)
    assert result.returncode == 3
    for name in ("auv1", "auv2", "obstacles"):
        columns = read_csv_columns(run_dir / "timeseries" / f"{name}.csv", STRING_COLUMNS)
        # Rows 0-99 went out in the flushes at 50 and 100; rows 100-119 were still pending.
        assert columns["step"].tolist() == list(range(100))
        assert columns["t"].tolist() == [float(k) for k in range(100)]


def test_half_written_last_line_is_dropped(tiny_run: Path) -> None:
    path = tiny_run / "timeseries" / "auv1.csv"
    with open(path, "a") as f:
        f.write("81,40.5,41.0,0.3")  # a crash in the middle of a row
    run = load_run(tiny_run)
    assert len(run.agents["auv1"]["step"]) == N_STEPS
    assert compute_summary(run)["team"]["steps"] == N_STEPS


def test_a_row_without_its_step_is_refused(tiny_run: Path) -> None:
    path = tiny_run / "timeseries" / "auv1.csv"
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = "," + lines[2].split(",", 1)[1]  # the first data row's step left empty
    path.write_text("".join(lines))
    with pytest.raises(ValueError, match="step"):
        load_run(tiny_run)


def test_agents_cut_off_at_different_steps_are_aligned(tiny_run: Path) -> None:
    path = tiny_run / "timeseries" / "auv2.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: 1 + 60]))  # header + steps 0-59
    run = load_run(tiny_run)
    summary = compute_summary(run)
    # Team metrics run over every step any agent recorded; where auv2 has no row it is left out
    # (its pair distance and link are NaN there, not zero).
    assert summary["team"]["steps"] == N_STEPS
    assert summary["team"]["duration_s"] == 40.0
    # The pair is more than d_c apart on steps 41-60; auv2's rows stop at 59, so 19 of them count
    # against connectivity and the steps without auv2 do not.
    assert summary["team"]["connectivity_fraction"] == pytest.approx(62 / 81, abs=1e-15)
    assert summary["team"]["max_leader_distance_m"] == pytest.approx(math.sqrt(625.16), abs=1e-12)
    assert summary["agents"]["auv1"]["solver"]["solves"] == N_STEPS
    assert summary["agents"]["auv2"]["solver"]["solves"] == 60


# ---- summary ---------------------------------------------------------------------------------


def test_team_metrics_are_ground_truth(tiny_run: Path) -> None:
    team = compute_summary(load_run(tiny_run))["team"]
    # auv2 passes 1.8 − 0.4 = 1.4 m from the obstacle centre at t = 12 s: 1.4 − 0.5 − 1.0.
    assert team["min_obstacle_clearance_m"] == pytest.approx(-0.1, abs=1e-12)
    # Closest in the first formation: ‖[-4, 0, 0.4]‖.
    assert team["min_inter_agent_distance_m"] == pytest.approx(math.sqrt(16.16), abs=1e-12)
    # The pair is ‖[-25, 0, 0.4]‖ > d_c apart on (20, 30]: the 20 steps t = 20.5 … 30.
    assert team["connectivity_fraction"] == pytest.approx(61 / 81, abs=1e-15)
    assert team["max_leader_distance_m"] == pytest.approx(math.sqrt(625.16), abs=1e-12)
    assert team["d_c_m"] == 20.0
    assert team["r_rb_m"] == 0.5
    assert team["duration_s"] == 40.0
    assert team["steps"] == N_STEPS


def test_tracking_errors_rms_and_steady_windows(tiny_run: Path) -> None:
    summary = compute_summary(load_run(tiny_run))
    leader, follower = summary["agents"]["auv1"], summary["agents"]["auv2"]

    assert leader["role"] == "leader" and leader["leader"] is None
    assert follower["role"] == "follower" and follower["leader"] == "auv1"

    # Head: a constant 0.3 m from η_r. Its steady window is t ≥ 5 (71 steps) minus the 7 steps
    # t = 6.5 … 9.5 when η_r = [t, 0, 0] is within 2.5 m of the obstacle centre.
    assert leader["rms_tracking_error_m"] == pytest.approx(0.3, abs=1e-12)
    assert leader["steady_rms_tracking_error_m"] == pytest.approx(0.3, abs=1e-12)
    assert leader["max_tracking_error_m"] == pytest.approx(0.3, abs=1e-12)
    assert leader["steady_fraction"] == pytest.approx(64 / 81, abs=1e-15)

    # Follower, against the head's TRUE position: 0.4 m, 1.4 m on the 8 steps t = 30.5 … 34.
    assert follower["rms_tracking_error_m"] == pytest.approx(
        math.sqrt((63 * 0.16 + 8 * 1.96) / 71), abs=1e-12
    )
    assert follower["max_tracking_error_m"] == pytest.approx(1.4, abs=1e-12)
    # Excluded from its 71 settled steps: the 15 steps t = 6.5 … 13.5 when the head's target
    # (6.5 … 9.5, then transient_s = 4 s after) or its own p1 + A (10.5 … 13.5) is within
    # 2.5 m of the obstacle, and the 40 steps from 20.5 on: the switch at 20 s moves A by 21 m,
    # which at the 1 m/s the follower can gain on its target (2 m/s bound, 1 m/s reference)
    # takes 21 s to catch up, plus transient_s. The large errors all fall in that transient.
    assert follower["steady_rms_tracking_error_m"] == pytest.approx(0.4, abs=1e-12)
    assert follower["steady_fraction"] == pytest.approx(16 / 81, abs=1e-15)


def test_steady_window_masks_step_by_step(tiny_run: Path) -> None:
    series = tracking_series(load_run(tiny_run))
    t = series["auv2"].t
    excluded = t[series["auv2"].settled & ~series["auv2"].steady].tolist()
    expected = (
        [6.5 + 0.5 * k for k in range(15)]  # the head's obstacle neighbourhood (+4 s), then its own
        + [20.5 + 0.5 * k for k in range(40)]  # A beyond d_c, within the switches' catch-up
    )
    assert excluded == expected
    # The reference the follower is judged against is built from the leader's truth.
    np.testing.assert_allclose(series["auv2"].reference[24], [12.0 - 4.0, 0.3, 0.0], atol=1e-12)


def test_transient_after_formation_switch_alone(tmp_path: Path) -> None:
    # Without the out-of-range segment and the obstacle, only the two transients remain: after
    # the switch at 20 s (A moves 21 m: 1 s of catch-up at the 21 m/s a 22 m/s speed bound
    # gains on the 1 m/s reference, plus transient_s = 4 s: 10 steps) and after the one at 30 s
    # (19 m: 0.9 s + 4 s, 10 steps).
    mission = mission_dict()
    mission["formation"][1]["vectors"]["auv2"]["a"] = [-25, 0, 0, 0, 0, 0]
    mission["communication_range_m"] = 30.0
    mission["controller"]["linear_speed_limit_m_s"] = 22.0
    mission["metrics"]["obstacle_margin_m"] = 0.0
    mission["obstacles"][0]["position"] = [8.0, 0.3, 100.0]
    run_dir = tmp_path / "run"
    write_tiny_run(run_dir, mission)
    # The recorded obstacle stays where write_tiny_run puts it; move it as the mission says.
    path = run_dir / "timeseries" / "obstacles.csv"
    path.write_text(path.read_text().replace(",1.8,", ",100.0,"))
    run = load_run(run_dir)
    follower = compute_summary(run)["agents"]["auv2"]
    assert follower["steady_fraction"] == pytest.approx((71 - 20) / 81, abs=1e-15)
    series = tracking_series(run)["auv2"]
    excluded = series.t[series.settled & ~series.steady].tolist()
    assert excluded == [20.5 + 0.5 * k for k in range(10)] + [30.5 + 0.5 * k for k in range(10)]
    assert follower["steady_rms_tracking_error_m"] == pytest.approx(0.4, abs=1e-12)
    assert compute_summary(run)["team"]["connectivity_fraction"] == 1.0


def _steady_exclusions(tmp_path: Path, reference: list[dict]) -> list[float]:
    """The head's settled steps left out of its steady window, with ``reference`` as its path."""
    mission = mission_dict()
    mission["reference"] = reference
    run_dir = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    write_tiny_run(run_dir, mission)
    series = tracking_series(load_run(run_dir))["auv1"]
    return series.t[series.settled & ~series.steady].tolist()


def _pieces(joints: list[tuple[float, list[float], list[float]]], end: float) -> list[dict]:
    """Reference segments from (start, position there, velocity) joints, each piece running to
    the next joint: a + b·t with a = position − velocity·start."""
    segments = []
    for i, (start, position, velocity) in enumerate(joints):
        stop = joints[i + 1][0] if i + 1 < len(joints) else end
        a = [p - v * start for p, v in zip(position, velocity, strict=True)] + [0, 0, 0]
        segments.append({"start_s": start, "end_s": stop, "pose": {"a": a, "b": [*velocity, 0, 0, 0]}})
    return segments


def test_a_path_of_many_continuous_pieces_has_no_switch(tmp_path: Path) -> None:
    """The tiny run's η_r = [t, 0, 0] as one piece, as 40 pieces of 1 s, and with a gentle
    corner (0.05 m/s sideways from t = 25 s, below ``switch_rate_jump_m_s``): the same steady
    window, the obstacle's neighbourhood alone left out. A change of speed (0.5 m/s) or a jump
    of 2 cm in position at 25 s is a switch: its 4 s transient is left out too, and after the
    jump also its 0.02 s of catch-up at the 1 m/s margin, which takes in the step at 29.5 s."""
    obstacle = [6.5 + 0.5 * k for k in range(7)]
    transient = [25.5 + 0.5 * k for k in range(8)]
    one_piece = _pieces([(0.0, [0, 0, 0], [1, 0, 0])], 40.0)
    many = _pieces([(float(k), [float(k), 0, 0], [1, 0, 0]) for k in range(40)], 40.0)
    corner = _pieces([(0.0, [0, 0, 0], [1, 0, 0]), (25.0, [25, 0, 0], [1, 0.05, 0])], 40.0)
    faster = _pieces([(0.0, [0, 0, 0], [1, 0, 0]), (25.0, [25, 0, 0], [1.5, 0, 0])], 40.0)
    shifted = _pieces([(0.0, [0, 0, 0], [1, 0, 0]), (25.0, [25, 0.02, 0], [1, 0, 0])], 40.0)
    assert _steady_exclusions(tmp_path, one_piece) == obstacle
    assert _steady_exclusions(tmp_path, many) == obstacle
    assert _steady_exclusions(tmp_path, corner) == obstacle
    assert _steady_exclusions(tmp_path, faster) == obstacle + transient
    assert _steady_exclusions(tmp_path, shifted) == obstacle + transient + [29.5]


def test_the_end_of_the_path_is_a_switch_when_the_pose_is_then_held(tmp_path: Path) -> None:
    """η_r stops at 25 s and is held after: the velocity jumps from 1 m/s to zero."""
    held = _pieces([(0.0, [0, 0, 0], [1, 0, 0])], 25.0)
    assert _steady_exclusions(tmp_path, held) == [6.5 + 0.5 * k for k in range(7)] + [
        25.5 + 0.5 * k for k in range(8)
    ]


def _pair_run(run_dir: Path, auv2_path: list[list[float]], deviation: tuple[float, float]) -> Path:
    """auv1 still at the origin, auv2 at ``auv2_path`` (one position a step); each row's
    ``chord_deviation_m`` (auv1's, auv2's) and a plant clearance of 5 m for auv1."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(mission_dict(), sort_keys=False))
    with TimeSeriesWriter(run_dir, ["auv1", "auv2"], n_obstacles=1) as writer:
        for step, p2 in enumerate(auv2_path):
            t = step * DT
            placed = zip(("auv1", "auv2"), ([0.0, 0.0, 0.0], p2), deviation, strict=True)
            for agent_id, position, delta in placed:
                row = agent_row(step, t, np.array(position))
                row.update(chord_deviation_m=delta, obstacle_clearance_plant_m=5.0)
                writer.add_agent_row(agent_id, row)
            writer.add_obstacle_row(step, t, [(OBSTACLE.copy(), OBSTACLE_RADIUS)])
    return run_dir


def test_inter_agent_distance_at_plant_resolution_sees_a_pass_between_control_steps(tmp_path: Path) -> None:
    """auv2 passes auv1 1.2 m abeam halfway between two control steps: 2.33 m apart at both, and
    at least 1.2 m − δ₁ − δ₂ at every plant step between (the chord's nearest point, less how
    far each vehicle may stray from its chord)."""
    path = [[-2.0, 1.2, 0.0], [2.0, 1.2, 0.0], [6.0, 1.2, 0.0]]
    straight = compute_summary(load_run(_pair_run(tmp_path / "straight", path, (0.0, 0.0))))["team"]
    assert straight["min_inter_agent_distance_m"] == pytest.approx(math.sqrt(4 + 1.44), abs=1e-12)
    assert straight["min_inter_agent_distance_plant_m"] == pytest.approx(1.2, abs=1e-12)
    strayed = compute_summary(load_run(_pair_run(tmp_path / "strayed", path, (0.01, 0.02))))["team"]
    assert strayed["min_inter_agent_distance_plant_m"] == pytest.approx(1.2 - 0.03, abs=1e-12)


def test_obstacle_clearance_at_plant_resolution_is_the_least_of_periods_and_samples(tiny_run: Path) -> None:
    path = tiny_run / "timeseries" / "auv2.csv"
    columns = read_csv_columns(path, STRING_COLUMNS)
    assert np.isnan(columns["obstacle_clearance_plant_m"]).all()
    lines = path.read_text().splitlines(keepends=True)
    # Every period clear by 0.2 m but the one after t = 12 s (step 24): −0.15 m.
    rows = [
        line.rsplit(",", 2)[0] + (",-0.15,0.001\n" if i == 25 else ",0.2,0.001\n")
        for i, line in enumerate(lines)
    ]
    path.write_text(lines[0] + "".join(rows[1:]))
    summary = compute_summary(load_run(tiny_run))
    assert summary["team"]["min_obstacle_clearance_m"] == pytest.approx(-0.1, abs=1e-12)  # samples
    assert summary["team"]["min_obstacle_clearance_plant_m"] == pytest.approx(-0.15, abs=1e-12)
    assert summary["agents"]["auv2"]["min_obstacle_clearance_plant_m"] == pytest.approx(-0.15, abs=1e-12)
    assert summary["agents"]["auv1"]["min_obstacle_clearance_plant_m"] is None  # not measured


def test_files_without_the_plant_columns_read_back_with_them_unknown(tiny_run: Path) -> None:
    before = compute_summary(load_run(tiny_run))
    for name in ("auv1", "auv2"):
        path = tiny_run / "timeseries" / f"{name}.csv"
        lines = path.read_text().splitlines()
        path.write_text("".join(line.rsplit(",", len(LATER_COLUMNS))[0] + "\n" for line in lines))
    run = load_run(tiny_run)
    assert np.isnan(run.agents["auv2"]["chord_deviation_m"]).all()
    after = compute_summary(run)
    assert after == before
    assert after["team"]["min_obstacle_clearance_plant_m"] is None
    assert after["team"]["min_inter_agent_distance_plant_m"] is None


def test_solver_and_mode_statistics(tiny_run: Path) -> None:
    agent = compute_summary(load_run(tiny_run))["agents"]["auv1"]
    # solve_ms = step = 0 … 80.
    assert agent["solver"] == {
        "solves": 81,
        "failures": 9,
        "deadline_misses": 0,
        "fallback_fraction": pytest.approx(9 / 81, abs=1e-15),
        "longest_fallback_streak_s": pytest.approx(DT, abs=1e-15),  # every tenth step, alone
        "median_ms": 40.0,
        "p99_ms": pytest.approx(79.2, abs=1e-9),
        "max_ms": 80.0,
    }
    assert agent["input_saturation_fraction"] == pytest.approx(8 / 81, abs=1e-15)
    assert agent["filter_active_fraction"] == pytest.approx(41 / 81, abs=1e-15)
    assert agent["hold_fraction"] == pytest.approx(3 / 81, abs=1e-15)
    assert agent["min_obstacle_clearance_m"] == pytest.approx(0.3, abs=1e-12)


def test_longest_run_of_consecutive_steps() -> None:
    assert longest_run(np.zeros(0, dtype=bool)) == 0
    assert longest_run(np.array([False, False])) == 0
    assert longest_run(np.array([True, False, True, True, True, False, True, True])) == 3
    assert longest_run(np.ones(5, dtype=bool)) == 5


def test_summary_json_is_plain_and_nan_free(tiny_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = load_run(tiny_run)
    summary = compute_summary(run)
    assert set(summary) == {"mission", "team", "agents", "reconfigurations"}
    assert summary["reconfigurations"] == []
    assert summary["mission"]["chain"] == ["auv1", "auv2"]

    # A run with no timing at all: NaN statistics become null, not NaN.
    run.agents["auv1"]["solve_ms"][:] = math.nan
    summary = compute_summary(run)
    assert summary["agents"]["auv1"]["solver"]["median_ms"] is None

    summary["processes"] = {"auv1": {"exit_code": 0}}  # drivers merge in their own keys
    path = write_summary(tiny_run, summary)
    text = path.read_text()
    assert "NaN" not in text
    loaded = json.loads(text)
    assert loaded == json.loads(json.dumps(summary))
    assert list(loaded) == sorted(loaded)
    assert loaded["processes"]["auv1"]["exit_code"] == 0

    print_summary_table(loaded)
    printed = capsys.readouterr().out
    assert "auv2" in printed and "connectivity_fraction" in printed


# ---- plots -----------------------------------------------------------------------------------


def test_make_plots_writes_the_pngs(tiny_run: Path) -> None:
    paths = make_plots(load_run(tiny_run), tiny_run / "plots")
    assert [p.name for p in paths] == [
        "trajectories_3d.png",
        "poses.png",
        "controls.png",
        "leader_distances.png",
        "tracking_errors.png",
    ]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000


def test_plot_workers_draw_the_same_figures_and_stand_in_for_dead_workers(
    tiny_run: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """``swarm run`` draws in worker processes: the same files as ``make_plots``, in its order; with
    the workers gone (killed), the figures are drawn in the caller and nothing is missing."""
    assert sorted(SLOWEST_FIRST) == sorted(FIGURES)
    run = load_run(tiny_run)
    with PlotWorkers() as workers:
        drawn = workers.draw(run, tiny_run / "workers")
        assert [p.name for p in drawn] == list(FIGURES)
        assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in drawn)
        for worker in workers._workers:
            worker.kill()
            worker.join()
        again = workers.draw(run, tiny_run / "after_kill")
    assert [p.name for p in again] == list(FIGURES)
    assert all(p.stat().st_size > 10_000 for p in again)
    assert "did not draw" in capfd.readouterr().err


def test_plot_workers_started_early_draw_while_the_caller_goes_on(tiny_run: Path) -> None:
    """``start`` hands the figures over and returns at once, before they are drawn; ``draw`` with
    the same run then collects them (the files of ``make_plots``, in its order). A worker that
    is not ready yet takes them at ``draw``."""
    run = load_run(tiny_run)
    with PlotWorkers() as workers:
        cold = tiny_run / "cold"
        started = time.monotonic()
        workers.start(run, cold)  # the workers have only just begun importing matplotlib
        assert time.monotonic() - started < 0.5
        assert not workers._submitted
        assert [p.name for p in workers.draw(run, cold)] == list(FIGURES)
        early = tiny_run / "early"
        workers.start(run, early)
        assert workers._submitted
        assert not any(early.glob("*.png"))  # handed over, not drawn yet
        drawn = workers.draw(run, early)
    assert [p.name for p in drawn] == list(FIGURES)
    assert all(p.stat().st_size > 10_000 for p in drawn)


def test_a_switch_above_a_follower_is_its_transient_too(tmp_path: Path) -> None:
    """auv3 follows auv2 with a fixed A_3; at 20 s auv2's own A_2 moves 3 m sideways. auv3's
    target, auv2's true position plus A_3, moves as far: its steady window leaves out the 4 s
    transient plus the 3 s of catch-up at the 1 m/s margin (2 m/s bound, 1 m/s reference),
    t = 20.5 … 27; so does auv2's. The head's has no switch."""
    mission = mission_dict()
    mission["team"].append({"id": "auv3", "leader": "auv2", "initial_pose": [-8, 0.3, 0.8, 0, 0, 0]})
    mission["formation"] = [
        {
            "start_s": 0,
            "end_s": 20,
            "vectors": {"auv2": {"a": [-4, 0, 0, 0, 0, 0]}, "auv3": {"a": [-4, 0, 0, 0, 0, 0]}},
        },
        {
            "start_s": 20,
            "end_s": 40,
            "vectors": {"auv2": {"a": [-4, 3, 0, 0, 0, 0]}, "auv3": {"a": [-4, 0, 0, 0, 0, 0]}},
        },
    ]
    mission["metrics"]["obstacle_margin_m"] = 0.0
    mission["obstacles"][0]["position"] = [8.0, 0.3, 100.0]
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(mission, sort_keys=False))
    with TimeSeriesWriter(run_dir, ["auv1", "auv2", "auv3"], n_obstacles=1) as writer:
        for step in range(N_STEPS):
            t = step * DT
            sideways = 3.0 if t > 20 else 0.0
            for agent_id, position in (
                ("auv1", [t, 0.0, 0.0]),
                ("auv2", [t - 4.0, sideways, 0.0]),
                ("auv3", [t - 8.0, sideways, 0.0]),
            ):
                writer.add_agent_row(agent_id, agent_row(step, t, np.array(position)))
            writer.add_obstacle_row(step, t, [(np.array([8.0, 0.3, 100.0]), OBSTACLE_RADIUS)])
    series = tracking_series(load_run(run_dir))
    transient = [20.5 + 0.5 * k for k in range(14)]
    for agent_id, expected in (("auv1", []), ("auv2", transient), ("auv3", transient)):
        s = series[agent_id]
        assert s.t[s.settled & ~s.steady].tolist() == expected, agent_id
    np.testing.assert_allclose(series["auv3"].error, 0.0, atol=1e-12)
