"""Worker processes that draw a run's figures (``swarm.results.plots``) side by side at the end of a run.

``swarm run`` starts them with the mission clock (``launch``): each imports matplotlib (about
0.6 s, with ``swarm.results.plots``) while the run goes, at a low CPU priority so as not to take time from
the vehicles (started any earlier, with the launcher, they would take CPU from the vehicles'
converged first solves). The figures
are handed over (``start``) as soon as the time series are complete, and drawn, back at the
normal priority (``swarm.runtime.priority.restore_cpu``), while the processes exit, the summary
is written and the recording ends; the end of the run then waits for
the slowest worker's share of the figures (``draw``) instead of the import and every figure in
turn. This module does not import
matplotlib itself: the launcher needs it only if the workers fail. Workers are forked from the
run's fork server when it runs, else fresh interpreters (``swarm.runtime.spawner.helper_context``; never
forked from the launcher, which holds a Zenoh session). A figure a worker fails to draw, or does
not draw within ``PLOT_TIMEOUT_S``, is drawn in the caller instead, so nothing is lost, and a
figure that cannot be drawn at all fails as it would there.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import queue
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from swarm.results import TeamGeometry, team_geometry
from swarm.runtime.priority import restore_cpu, yield_cpu
from swarm.runtime.spawner import helper_context, start_helper

if TYPE_CHECKING:
    from swarm.results import Run

PLOT_WORKERS = 2
WORKER_NICENESS = 10
PLOT_TIMEOUT_S = 300.0
"""How long ``PlotWorkers.draw`` waits for the workers before it draws what is missing itself."""
READY = "ready"
PARENT_CHECK_S = 1.0
"""How often an idle worker checks that the process that started it is still there."""


def _serve(
    tasks: multiprocessing.Queue,
    results: multiprocessing.Queue,
    launcher_alive: multiprocessing.connection.Connection,
) -> None:
    """A plot worker: import the figures, say which there are, then draw them as asked
    (``(name, run, out_dir, geometry)``) until told ``None`` or until the process that started
    it is gone: ``launcher_alive``, the read end of a pipe that only that process holds open for
    writing and never writes to, then reads as ended (the kernel closes the write end however
    the process dies, and whether the worker is its child or the fork server's)."""
    # A session of its own, at a low priority: under autogroups a nice value counts only within
    # the session, which is the launcher's, router included (swarm.runtime.priority).
    yield_cpu(WORKER_NICENESS, own_session=True)
    from swarm.results import plots  # the import the worker is started early for

    results.put((READY, list(plots.FIGURES), list(plots.SLOWEST_FIRST)))
    restored = False
    while True:
        try:
            task = tasks.get(timeout=PARENT_CHECK_S)
        except queue.Empty:
            # In a session of its own, a worker gets no hangup from the launcher's terminal: if
            # the launcher is gone without stopping it (SIGKILL), it stops itself.
            if launcher_alive.poll():
                return
            continue
        if task is None:
            return
        if not restored:  # the run's end now waits for the figures: no longer behind other load
            restored = True
            restore_cpu()
        name, run, out_dir, geometry = task
        try:
            results.put((name, plots.draw_figure(name, run, out_dir, geometry), None))
        except Exception as exc:  # reported to the caller, which draws it again itself
            results.put((name, None, f"{type(exc).__name__}: {exc}"))


class PlotWorkers:
    """``PLOT_WORKERS`` processes that draw a run's figures when asked (``draw``)."""

    def __init__(self, workers: int = PLOT_WORKERS, launch: bool = True) -> None:
        """``launch=False``: the processes start at ``launch`` (or ``start``), not now."""
        self._context = helper_context()
        self._tasks: multiprocessing.Queue = self._context.Queue()
        self._results: multiprocessing.Queue = self._context.Queue()
        self._launcher_alive_read, self._launcher_alive = self._context.Pipe(duplex=False)
        self._figures: list[str] | None = None
        """Every figure's file name in ``swarm.results.plots.FIGURES`` order, once a worker is ready."""
        self._slowest_first: list[str] = []
        self._job: tuple[Run, Path, TeamGeometry] | None = None
        """The run, output folder and geometry of the figures handed over (``start``) and not
        yet collected (``draw``)."""
        self._submitted = False
        self._n_workers = workers
        self._workers: list[multiprocessing.process.BaseProcess] = []
        if launch:
            self.launch()

    def launch(self) -> None:
        """Start the worker processes, unless they are started already."""
        if self._workers:
            return
        args = (self._tasks, self._results, self._launcher_alive_read)
        self._workers = [
            self._context.Process(target=_serve, args=args, daemon=True) for _ in range(self._n_workers)
        ]
        for worker in self._workers:
            start_helper(worker)
            try:  # at once, before the worker has imported much
                os.setpriority(os.PRIO_PROCESS, worker.pid, WORKER_NICENESS)
            except (AttributeError, OSError):  # no priorities here, or not allowed: run as is
                pass

    @property
    def pids(self) -> list[int]:
        """The workers' OS pids."""
        return [worker.pid for worker in self._workers if worker.pid is not None]

    def __enter__(self) -> PlotWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _next_result(self, deadline: float) -> tuple | None:
        """The next message from a worker; None once the deadline (monotonic) has passed, having
        looked at least once, or once every worker is gone."""
        while True:
            try:
                return self._results.get(timeout=min(0.5, max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                if time.monotonic() >= deadline or not any(worker.is_alive() for worker in self._workers):
                    return None

    def _take_ready(self, deadline: float) -> bool:
        """Whether a worker has said it is ready (and which figures there are), waiting for that
        until ``deadline`` at most."""
        while self._figures is None:
            message = self._next_result(deadline)
            if message is None:
                return False
            if message[0] == READY:
                _, self._figures, self._slowest_first = message
        return True

    def start(self, run: Run, out_dir: Path) -> None:
        """Hand ``run``'s figures to the workers now, if one is ready, without waiting for them:
        the caller goes on (``swarm run``: with its processes' exit, the summary and the
        recording's end) while they draw. ``draw`` with the same ``run`` collects them."""
        self.launch()
        geometry = team_geometry(run)  # once, for every figure and both workers
        self._job = (run, Path(out_dir), geometry)
        self._submitted = self._take_ready(time.monotonic())
        if self._submitted:
            self._submit()

    def _submit(self) -> None:
        run, out_dir, geometry = self._job
        for name in self._slowest_first:
            self._tasks.put((name, run, out_dir, geometry))

    def draw(self, run: Run, out_dir: Path) -> list[Path]:
        """Every figure of ``run`` into ``out_dir``; the PNG paths in ``swarm.results.plots.FIGURES``
        order."""
        out_dir = Path(out_dir)
        if self._job is None or self._job[0] is not run or self._job[1] != out_dir:
            self.start(run, out_dir)
        _, _, geometry = self._job
        deadline = time.monotonic() + PLOT_TIMEOUT_S
        if not self._take_ready(deadline):
            print("plots: no plot worker started; drawing here", file=sys.stderr)
            from swarm.results.plots import make_plots

            self._job = None
            return make_plots(run, out_dir)
        if not self._submitted:
            self._submit()
        self._job = None
        drawn: dict[str, Path] = {}
        while len(drawn) < len(self._figures):
            message = self._next_result(deadline)
            if message is None:
                break
            name, path, error = message
            if name == READY:
                continue
            if error is not None:
                print(f"plots: a worker could not draw {name} ({error}); drawing it here", file=sys.stderr)
                path = _draw_here(name, run, out_dir, geometry)
            drawn[name] = path
        missing = [name for name in self._figures if name not in drawn]
        if missing:
            print(f"plots: the workers did not draw {missing}; drawing them here", file=sys.stderr)
            drawn.update({name: _draw_here(name, run, out_dir, geometry) for name in missing})
        return [drawn[name] for name in self._figures]

    def close(self) -> None:
        """Stop the workers by their pids (SIGTERM: they are idle, or their work is no longer
        wanted), and wait for them."""
        for worker in self._workers:
            if worker.is_alive():
                worker.terminate()
        for worker in self._workers:
            worker.join(timeout=5.0)
            if worker.is_alive():
                worker.kill()
                worker.join()
        # Tasks that no worker took (the workers died) must not hold this process at its exit.
        self._tasks.cancel_join_thread()
        self._tasks.close()
        self._results.close()
        self._launcher_alive.close()
        self._launcher_alive_read.close()


def _draw_here(name: str, run: Run, out_dir: Path, geometry: TeamGeometry) -> Path:
    from swarm.results.plots import draw_figure

    return draw_figure(name, run, out_dir, geometry)
