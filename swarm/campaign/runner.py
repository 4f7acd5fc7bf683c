"""Flying a campaign: every mission as ``swarm simulate`` flies it, several at once, each finished
mission a row of the table at once.

Local workers (the default): each mission is the command line ``swarm simulate MISSION --out
DIR --no-plots``, started by the project's spawner (``swarm.runtime.spawner``: forked from the
pre-imported fork server, or ``exec``), at most ``jobs`` at a time. Each is its own process, so a
mission that crashes its interpreter is a row with its error and the others go on. With Ray
(``ray_address``): each mission is a Ray task that flies it in the worker's own interpreter
(``simulate`` and the summary, the same functions) and returns its row, so the table needs no
shared file system; the run directories stay where the tasks ran.

Rows are appended to ``rows.jsonl`` and the whole ``table.csv`` is written again as each mission
finishes, so an interrupted campaign keeps every mission done.
"""

from __future__ import annotations

import json
import os
import socket
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.campaign.criteria import Criteria, mission_figures
from swarm.campaign.table import ROWS_FILE, TABLE_FILE, write_table
from swarm.runtime.spawner import COMMAND_PREFIX, DEFAULT_SPAWN, SpawnMethod, spawn

RAY_EXTRA = "ray"
"""The optional extra that brings Ray: ``pip install 'dnmpc-swarm[ray]'``."""
POLL_S = 0.2
"""How often the local runner looks for finished missions."""
LOG_TAIL_CHARS = 600
"""How much of a failed mission's log its row keeps as the error."""

Progress = Callable[[dict[str, Any], int, int], None]
"""Called as each mission finishes with (its row, missions done, missions in all)."""


class RayUnavailable(Exception):
    """``--ray`` without Ray installed; the message names the extra to install."""


@dataclass
class CampaignResult:
    out_dir: Path
    rows: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0


def _base_row(path: Path, solver: str | None) -> dict[str, Any]:
    return {"mission": path.stem, "file": str(path), "solver": solver or "", "error": ""}


def _finish_row(row: dict[str, Any], criteria: Criteria) -> dict[str, Any]:
    row.update(criteria.judge(row))
    return row


def _overrides(solver: str | None, overrides: Sequence[str]) -> list[str]:
    return [*(["controller.solver=" + solver] if solver else []), *overrides]


def _log_tail(path: Path) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    lines = [line for line in text.splitlines() if line.strip()]
    return " | ".join(lines)[-LOG_TAIL_CHARS:]


class _Sink:
    """Where finished rows go: rows.jsonl (appended) and table.csv (rewritten), in order of finishing."""

    def __init__(self, out_dir: Path, total: int, progress: Progress | None) -> None:
        self.out_dir, self.total, self.progress = out_dir, total, progress
        self.rows: list[dict[str, Any]] = []
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / ROWS_FILE).write_text("")

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        with open(self.out_dir / ROWS_FILE, "a", encoding="utf-8") as rows:
            rows.write(json.dumps(row, sort_keys=True) + "\n")
        write_table(self.rows, self.out_dir / TABLE_FILE)
        if self.progress is not None:
            self.progress(row, len(self.rows), self.total)


def run_campaign(
    missions: Sequence[Path],
    out_dir: Path,
    *,
    jobs: int = 2,
    solver: str | None = None,
    overrides: Sequence[str] = (),
    criteria: Criteria | None = None,
    ray_address: str | None = None,
    spawn_method: SpawnMethod = DEFAULT_SPAWN,
    progress: Progress | None = None,
) -> CampaignResult:
    """Fly every mission file of ``missions`` (``solver`` and ``overrides`` applied, as ``--set``
    gives them), ``jobs`` at a time, into ``out_dir/runs/<mission>/``; the table and rows in
    ``out_dir``. ``ray_address``: run on Ray instead (``local`` starts a local Ray of ``jobs``
    CPUs, ``auto`` or ``HOST:PORT`` joins one; a Ray already initialized in this process is used as
    it is)."""
    criteria = criteria or Criteria()
    if ray_address is not None:
        _import_ray()  # before anything is written: without Ray, say so and leave out_dir alone
    started = time.perf_counter()
    sink = _Sink(out_dir, len(missions), progress)
    settings = _overrides(solver, overrides)
    if ray_address is None:
        _run_local(missions, out_dir, jobs, solver, settings, criteria, spawn_method, sink)
    else:
        _run_ray(missions, out_dir, jobs, solver, settings, criteria, ray_address, sink)
    return CampaignResult(out_dir, sink.rows, time.perf_counter() - started)


# ---- local worker processes ------------------------------------------------------------------


def _run_local(
    missions: Sequence[Path],
    out_dir: Path,
    jobs: int,
    solver: str | None,
    settings: list[str],
    criteria: Criteria,
    spawn_method: SpawnMethod,
    sink: _Sink,
) -> None:
    pending = list(missions)
    running: dict[Path, tuple[Any, float, Path]] = {}
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)
    try:
        while pending or running:
            while pending and len(running) < max(1, jobs):
                path = pending.pop(0)
                run_dir = out_dir / "runs" / path.stem
                log = out_dir / "logs" / f"{path.stem}.log"
                argv = [*COMMAND_PREFIX, "simulate", str(path), "--out", str(run_dir), "--no-plots"]
                for item in settings:
                    argv += ["--set", item]
                running[path] = (spawn(argv, log, spawn_method), time.perf_counter(), log)
            time.sleep(POLL_S)
            for path in [p for p, (child, _, _) in running.items() if child.poll() is not None]:
                child, start, log = running.pop(path)
                row = _base_row(path, solver)
                row["wall_s"] = time.perf_counter() - start
                row["host"] = socket.gethostname()
                run_dir = out_dir / "runs" / path.stem
                if child.returncode == 0:
                    try:
                        row.update(mission_figures(run_dir))
                    except Exception as exc:  # a run that left unreadable results is a row too
                        row["error"] = f"results: {type(exc).__name__}: {exc}"
                else:
                    row["error"] = f"exit code {child.returncode}: {_log_tail(log)}"
                sink.add(_finish_row(row, criteria))
    finally:
        for child, _, _ in running.values():  # interrupted: the missions under way are not rows
            child.kill()
            child.wait()


# ---- Ray ---------------------------------------------------------------------------------------


def fly_mission(text: str, name: str, run_dir: str, settings: list[str]) -> dict[str, Any]:
    """One mission flown in this interpreter (a Ray task's body): the mission file's ``text``,
    ``settings`` as ``--set``, into ``run_dir``; its figures, or its error, as a row."""
    from swarm.mission import load_mission
    from swarm.runtime.commands import finish_results
    from swarm.sim.simulate import simulate

    start = time.perf_counter()
    row: dict[str, Any] = {"host": socket.gethostname(), "error": "", "run_dir": run_dir}
    try:
        directory = Path(run_dir)
        directory.mkdir(parents=True, exist_ok=True)
        source = directory / f"{name}.source.yaml"
        source.write_text(text)
        mission = load_mission(source, settings)
        result = simulate(mission, directory, mission_path=source)
        finish_results(directory, {"wall_s": result.wall_s, "links": result.links}, plots=False)
        row.update(mission_figures(directory))
    except Exception as exc:
        row["error"] = f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)[-LOG_TAIL_CHARS:]}"
    row["wall_s"] = time.perf_counter() - start
    return row


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayUnavailable(
            f"--ray needs Ray, an optional extra: pip install 'dnmpc-swarm[{RAY_EXTRA}]' "
            "(or pip install 'ray>=2.60'); without --ray the campaign runs on local worker processes"
        ) from None
    return ray


def _run_ray(
    missions: Sequence[Path],
    out_dir: Path,
    jobs: int,
    solver: str | None,
    settings: list[str],
    criteria: Criteria,
    address: str,
    sink: _Sink,
) -> None:
    ray = _import_ray()
    connected = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, jobs), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        connected = True
    # The tasks run this module's function; a Ray worker imports the project as the driver does
    # (the same PYTHONPATH on a local Ray; the project installed on every node of a cluster).
    remote = ray.remote(num_cpus=1, max_retries=0)(fly_mission)
    waiting: list[Any] = []
    try:
        futures = {}
        for path in missions:
            run_dir = str((out_dir / "runs" / path.stem).resolve())
            futures[remote.remote(path.read_text(), path.stem, run_dir, settings)] = path
        waiting = list(futures)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            path = futures[done[0]]
            row = _base_row(path, solver)
            try:
                row.update(ray.get(done[0]))
            except Exception as exc:  # the task's worker died: the mission is a row with why
                row["error"] = f"ray: {type(exc).__name__}: {str(exc)[-LOG_TAIL_CHARS:]}"
            sink.add(_finish_row(row, criteria))
    finally:
        for future in waiting:  # interrupted: the tasks not finished are not left running
            ray.cancel(future, force=True)
        if connected:
            ray.shutdown()


def cpu_count() -> int:
    """The CPUs this process may use (the default ``--jobs``)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
