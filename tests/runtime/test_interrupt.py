"""Ctrl-C loses nothing: a real ``swarm run`` (and ``swarm simulate``) interrupted part-way.

SIGINT to the launcher alone, and to its whole process group as a terminal sends it: the command
exits 130 with summary.json marked incomplete, the time series hold exactly the steps flown
(every row that was published, none beyond where the clock stopped, no burst of missed steps),
run.mcap is finished (its summary section readable by the ``mcap`` reader, summary.json
attached) and every process of the run is gone. ``swarm.runtime.interrupt`` itself: a request
is counted, not raised, until the third.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agents.control.outcome import StepOutcome
from swarm import wire
from swarm.mission import load_mission
from swarm.results import load_run
from swarm.results.plots import FIGURES
from swarm.runtime.interrupt import Interrupt
from tests.support.missions import MissionFile, paper_data
from tests.support.repo import REPO_ROOT, SWARM_CLI

ROWS_BEFORE_INTERRUPT = 50
"""The time series are flushed every 50 rows: the first flush says the clock is running."""
START_TIMEOUT_S = 180.0


def _terminal_sigint() -> None:
    # What a terminal's foreground job has: SIGINT at its default (a test runner started in the
    # background may have it ignored, which the child would inherit).
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str], log: Path) -> subprocess.Popen:
    """``swarm ARGS`` in a process group of its own, as a terminal's foreground job."""
    with open(log, "wb") as out:
        return subprocess.Popen(
            [*SWARM_CLI, *args],
            cwd=REPO_ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=_terminal_sigint,
            start_new_session=True,
        )


def _interrupt_when_flying(process: subprocess.Popen, series: Path, group: bool) -> None:
    """SIGINT once ``series`` holds its first flushed rows (to the group, or the pid alone)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and process.poll() is None:
        if series.exists() and len(series.read_text().splitlines()) > ROWS_BEFORE_INTERRUPT:
            break
        time.sleep(0.02)
    assert process.poll() is None, "the command ended before it could be interrupted"
    if group:
        os.killpg(process.pid, signal.SIGINT)
    else:
        os.kill(process.pid, signal.SIGINT)


def _leftovers(text: str, session: int) -> list[str]:
    """Command lines of the live processes that name ``text`` (a run's output folder: the
    processes of the run) or belong to the session ``session`` (the launcher's: its fork
    server, multiprocessing's helpers)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state, _ppid, _group, sid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:4]
        except (OSError, ValueError):
            continue
        if state != "Z" and (text in command or int(sid) == session):
            found.append(f"{entry.name}: {command}")
    return found


def _recorded_telemetry(recording: Path) -> tuple[dict[str, list[wire.Telemetry]], list[int], bytes]:
    """The telemetry in run.mcap by agent, the stop ticks' steps, and the attached summary.json;
    read through the file's summary section, which only a finished file has."""
    telemetry: dict[str, list[wire.Telemetry]] = {}
    stops: list[int] = []
    attached = b""
    with open(recording, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None, "run.mcap was not finished"
        for _schema, channel, message in reader.iter_messages():
            if channel.topic.startswith("telemetry/"):
                decoded = wire.decode(message.data)
                telemetry.setdefault(decoded.sender, []).append(decoded)
            elif channel.topic == "clock/tick":
                tick = wire.decode(message.data)
                if tick.stop:
                    stops.append(tick.step)
        for attachment in reader.iter_attachments():
            if attachment.name == "summary.json":
                attached = bytes(attachment.data)
    return telemetry, stops, attached


@pytest.fixture()
def interruptible_mission(mission_file: MissionFile) -> Path:
    """The paper mission, 30 s of it: long enough to be interrupted after its first 50 steps."""
    data = paper_data()
    data.update(name="paper_interrupted", duration_s=30.0)
    return mission_file(data, "paper_interrupted.yaml")


@pytest.mark.parametrize("group", [False, True], ids=["launcher", "process-group"])
def test_ctrl_c_stops_swarm_run_and_keeps_every_step_flown(
    interruptible_mission: Path, tmp_path: Path, group: bool
) -> None:
    mission = load_mission(interruptible_mission)
    dt = mission.timing.control_dt_s
    out = tmp_path / "run"
    plots = ["--plots"] if group else ["--no-plots"]
    process = _start(["run", str(interruptible_mission), "--out", str(out), *plots], tmp_path / "run.log")
    try:
        _interrupt_when_flying(process, out / "timeseries" / "auv1.csv", group)
        code = process.wait(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    log = (tmp_path / "run.log").read_text(errors="replace")
    assert code == 130, log

    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["interrupted"] == "SIGINT"
    assert all(exit_code == 0 for exit_code in summary["exit_codes"].values()), summary["exit_codes"]
    run = load_run(out)
    flown = {agent_id: len(columns["step"]) for agent_id, columns in run.agents.items()}
    assert ROWS_BEFORE_INTERRUPT <= min(flown.values()) and max(flown.values()) < mission.n_steps, flown
    assert summary["mission_time_reached_s"] == pytest.approx(min(flown.values()) * dt)
    assert summary["team"]["steps"] == max(flown.values())

    telemetry, stops, attached = _recorded_telemetry(out / "run.mcap")
    assert attached == (out / "summary.json").read_bytes()
    # The clock stopped where it was, not at the mission's end, and each vehicle flew to within
    # the lockstep's lead of it.
    assert len(stops) == 1 and stops[0] < mission.n_steps
    missed = StepOutcome.DEADLINE_MISS.status()
    for agent_id, columns in run.agents.items():
        np.testing.assert_array_equal(columns["step"], np.arange(flown[agent_id]))
        assert stops[0] - 1 <= flown[agent_id] <= stops[0] + 1, (agent_id, flown, stops)
        assert not np.any(columns["status"] == missed), agent_id
        # Every row published is in the time series, and the recording holds no other.
        published = telemetry[agent_id]
        assert [m.step for m in published] == list(range(flown[agent_id])), agent_id
        np.testing.assert_array_equal([m.row["x"] for m in published], columns["x"])
    if group:
        assert {p.name for p in out.glob("*.png")} == set(FIGURES)

    deadline = time.monotonic() + 5.0
    while _leftovers(str(out), process.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _leftovers(str(out), process.pid)
    for role, pid in summary["processes"].items():
        state = Path(f"/proc/{pid}/stat")
        assert not state.exists() or state.read_text().rsplit(")", 1)[1].split()[0] == "Z", role


def test_ctrl_c_stops_swarm_simulate_after_a_whole_step(interruptible_mission: Path, tmp_path: Path) -> None:
    mission = load_mission(interruptible_mission)
    out = tmp_path / "simulate"
    process = _start(
        ["simulate", str(interruptible_mission), "--out", str(out), "--no-plots"], tmp_path / "simulate.log"
    )
    try:
        _interrupt_when_flying(process, out / "timeseries" / "auv1.csv", group=True)
        code = process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert code == 130, (tmp_path / "simulate.log").read_text(errors="replace")
    summary = json.loads((out / "summary.json").read_text())
    run = load_run(out)
    flown = {agent_id: len(columns["step"]) for agent_id, columns in run.agents.items()}
    # One process, one loop: every vehicle flew the same whole steps.
    assert len(set(flown.values())) == 1
    steps = flown["auv1"]
    assert ROWS_BEFORE_INTERRUPT <= steps < mission.n_steps
    assert summary["complete"] is False and summary["interrupted"] == "SIGINT"
    assert summary["mission_time_reached_s"] == pytest.approx(steps * mission.timing.control_dt_s)
    assert summary["team"]["steps"] == steps


def test_a_request_is_counted_and_only_the_third_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    # Python's own handler, whatever the test runner was started with (an ignored SIGINT stays
    # ignored: that is the shell's rule for background jobs).
    monkeypatch.setattr(signal, "getsignal", lambda signum: signal.default_int_handler)
    with Interrupt() as interrupt:
        assert not interrupt.requested and interrupt.exit_code == 0
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs between bytecodes of the main thread
        assert interrupt.requested and not interrupt.urgent
        assert interrupt.name == "SIGINT" and interrupt.exit_code == 130
        interrupt.request(signal.SIGTERM)
        assert interrupt.urgent and interrupt.name == "SIGINT"  # the first signal names it
        with pytest.raises(KeyboardInterrupt):
            interrupt.request()
    monkeypatch.undo()
    assert signal.getsignal(signal.SIGINT) is not interrupt._on_signal
