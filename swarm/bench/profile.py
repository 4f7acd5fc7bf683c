"""Where the fast path's step time goes: its compiled calls against the Python around them, and
which steps make the tail.

``profile_rti(mission, run_dir)`` flies ``mission`` once more on the rti path, in this process
(``swarm.sim.simulate``), with the calls below timed (``time.perf_counter``) by wrappers put on
their classes for that run only, and every step recorded:

- **the step**: the controller's ``RtiController.make_step`` (what ``solve_ms`` times: parameter
  packing, linearization, QP, checks, extraction, shift) plus the safety filter's
  ``SafetyFilter.filter`` of that step's input, where the mission enables the filter;
- **its compiled calls**, counted only inside a step: the two calls of the compiled iteration
  (``agents.control.rti_compiled``: ``linearized``, the stage derivatives, gaps and Cholesky
  test; ``solved``, the assembly, HPIPM's setters, solve and getters, and the extraction), or
  where that path is not in use the CasADi map call of the stage derivatives and HPIPM's solve
  (``InPlaceCall.__call__``, ``OcpQpSolver.solve``); the filter's barrier function
  (``InPlaceCall.__call__``, the generated C on numpy buffers) and its QP (its qpOASES ``conic``
  call, argument conversion included). numpy's eigenvalue floor of indefinite blocks counts as
  Python, as every numpy call does.

``python_share`` = 1 − (time in those compiled calls) / (time in the steps), summed over every
step of every vehicle: the share of a step spent in the interpreter (numpy calls included, since
each is driven from Python) rather than in compiled solver code. The wrappers add two
``perf_counter`` calls and a Python call per timed call (a few per step, about a microsecond
each), which the Python share includes.

The tail: the steps above the run's p99 of the step time, each put in the first class it
fits, in this order: ``first steps`` (the first ``FIRST_STEPS`` of a vehicle: caches and branch
predictors still cold), ``reset`` (a QP failed and was solved again from a fresh rollout),
``on change`` (more QPs than the usual step: the target jumped or a CBF sphere came on), ``GC``
(the cyclic garbage collector ran during the step, ``gc.callbacks``), ``more QP iterations``
(HPIPM took more iterations than the median step), else ``other`` (none of these: the host's
scheduling, other processes).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.mission import Mission, mission_from_dict

FIRST_STEPS = 3
"""A vehicle's first steps, a class of the tail on their own."""
TAIL_CLASSES = ("first steps", "reset", "on change", "GC", "more QP iterations", "other")


@dataclass
class _StepRecord:
    """One step of one vehicle: times [s]."""

    vehicle: int
    index: int
    total_s: float = 0.0
    compiled_s: float = 0.0
    gc_s: float = 0.0
    qps: int = 0
    qp_iterations: int = 0
    reset: bool = False


@dataclass
class _Recorder:
    """The timed calls' accumulators: the open step (at most one: the simulation is one thread)."""

    steps: list[_StepRecord] = field(default_factory=list)
    current: _StepRecord | None = None
    depth: int = 0
    """How deep in timed compiled calls the open step is (a call inside another is not counted twice)."""
    last: _StepRecord | None = None
    """The last step closed: the safety filter that follows it belongs to it."""
    gc_started: float | None = None
    vehicles: dict[int, int] = field(default_factory=dict)
    """A controller's id → its vehicle's index, in the order they first stepped."""
    counts: dict[int, int] = field(default_factory=dict)
    """Steps so far, by vehicle index."""

    def compiled(self, call: Callable[[], Any]) -> Any:
        record = self.current
        if record is None or self.depth:
            return call()
        self.depth += 1
        started = time.perf_counter()
        try:
            return call()
        finally:
            record.compiled_s += time.perf_counter() - started
            self.depth -= 1

    def on_gc(self, phase: str, _info: dict) -> None:
        if self.current is None:
            return
        if phase == "start":
            self.gc_started = time.perf_counter()
        elif self.gc_started is not None:
            self.current.gc_s += time.perf_counter() - self.gc_started
            self.gc_started = None


@contextmanager
def _timed_calls(recorder: _Recorder) -> Iterator[None]:
    """The wrappers of the module docstring on their classes, removed again on exit."""
    from agents.compiled.inplace import InPlaceCall
    from agents.control.hpipm import OcpQpSolver
    from agents.control.rti import RtiController
    from agents.control.rti_compiled import CompiledIteration
    from agents.control.safety_filter import SafetyFilter

    originals = {
        (InPlaceCall, "__call__"): InPlaceCall.__call__,
        (OcpQpSolver, "solve"): OcpQpSolver.solve,
        (CompiledIteration, "linearized"): CompiledIteration.linearized,
        (CompiledIteration, "solved"): CompiledIteration.solved,
        (RtiController, "make_step"): RtiController.make_step,
        (SafetyFilter, "filter"): SafetyFilter.filter,
    }
    inplace_call, hpipm_solve = InPlaceCall.__call__, OcpQpSolver.solve
    linearized, solved = CompiledIteration.linearized, CompiledIteration.solved
    make_step, filter_input = RtiController.make_step, SafetyFilter.filter

    def timed_inplace(self: Any) -> None:
        recorder.compiled(lambda: inplace_call(self))

    def count_qp(iterations: int) -> None:
        if recorder.current is not None:
            recorder.current.qps += 1
            recorder.current.qp_iterations += int(iterations)

    def timed_solve(self: Any) -> bool:
        ok = recorder.compiled(lambda: hpipm_solve(self))
        count_qp(self.iterations)
        return ok

    def timed_linearized(self: Any, workspace: Any) -> int:
        return recorder.compiled(lambda: linearized(self, workspace))

    def timed_solved(self: Any, workspace: Any) -> int:
        status = recorder.compiled(lambda: solved(self, workspace))
        count_qp(workspace.iterations)
        return status

    def timed_step(self: Any, *args: Any, **kwargs: Any) -> Any:
        vehicle = recorder.vehicles.setdefault(id(self), len(recorder.vehicles))
        index = recorder.counts.get(vehicle, 0)
        recorder.counts[vehicle] = index + 1
        record = _StepRecord(vehicle, index)
        resets = self.resets
        recorder.current = record
        started = time.perf_counter()
        try:
            return make_step(self, *args, **kwargs)
        finally:
            record.total_s += time.perf_counter() - started
            record.reset = self.resets > resets
            recorder.steps.append(record)
            recorder.current = None
            recorder.last = record

    class _TimedQp:
        """The filter's ``conic`` call, timed."""

        def __init__(self, qp: Any) -> None:
            self.qp = qp

        def __call__(self, **arguments: Any) -> Any:
            return recorder.compiled(lambda: self.qp(**arguments))

    def timed_filter(self: Any, *args: Any, **kwargs: Any) -> Any:
        record = recorder.last
        if record is None:
            return filter_input(self, *args, **kwargs)
        if not isinstance(self._qp, _TimedQp):
            self._qp = _TimedQp(self._qp)
        recorder.current = record
        started = time.perf_counter()
        try:
            return filter_input(self, *args, **kwargs)
        finally:
            record.total_s += time.perf_counter() - started
            recorder.current = None

    InPlaceCall.__call__ = timed_inplace  # type: ignore[method-assign]
    OcpQpSolver.solve = timed_solve  # type: ignore[method-assign]
    CompiledIteration.linearized = timed_linearized  # type: ignore[method-assign]
    CompiledIteration.solved = timed_solved  # type: ignore[method-assign]
    RtiController.make_step = timed_step  # type: ignore[method-assign]
    SafetyFilter.filter = timed_filter  # type: ignore[method-assign]
    gc.callbacks.append(recorder.on_gc)
    try:
        yield
    finally:
        gc.callbacks.remove(recorder.on_gc)
        for (owner, name), original in originals.items():
            setattr(owner, name, original)


def tail_breakdown(steps: list[_StepRecord], median_iterations: float, usual_qps: int) -> dict[str, Any]:
    """The steps above the p99 of the step time, by class (the module docstring)."""
    totals = np.array([step.total_s for step in steps])
    threshold = float(np.percentile(totals, 99))
    counts = dict.fromkeys(TAIL_CLASSES, 0)
    tail_ms: dict[str, list[float]] = {name: [] for name in TAIL_CLASSES}
    for step in steps:
        if step.total_s <= threshold:
            continue
        if step.index < FIRST_STEPS:
            kind = "first steps"
        elif step.reset:
            kind = "reset"
        elif step.qps > usual_qps:
            kind = "on change"
        elif step.gc_s > 0:
            kind = "GC"
        elif step.qp_iterations > median_iterations:
            kind = "more QP iterations"
        else:
            kind = "other"
        counts[kind] += 1
        tail_ms[kind].append(step.total_s * 1e3)
    return {
        "threshold_ms": threshold * 1e3,
        "steps": sum(counts.values()),
        "by_class": counts,
        "median_ms_by_class": {k: float(np.median(v)) if v else None for k, v in tail_ms.items()},
    }


def profile_figures(steps: list[_StepRecord]) -> dict[str, Any]:
    """The profiled steps' figures: the Python share, the step's percentiles, the tail."""
    if not steps:
        return {"steps": 0, "python_share": None}
    totals = np.array([step.total_s for step in steps]) * 1e3
    compiled = np.array([step.compiled_s for step in steps]) * 1e3
    qps = np.array([step.qps for step in steps])
    iterations = np.array([step.qp_iterations for step in steps])
    usual_qps = int(np.median(qps))
    median = float(np.median(totals))
    p99 = float(np.percentile(totals, 99))
    return {
        "steps": len(steps),
        "python_share": 1.0 - float(compiled.sum() / totals.sum()),
        "step_ms": {"median": median, "p99": p99, "max": float(totals.max())},
        "p99_over_median": p99 / median if median > 0 else None,
        "compiled_ms_median": float(np.median(compiled)),
        "python_ms_median": float(np.median(totals - compiled)),
        "qps_per_step": {"usual": usual_qps, "max": int(qps.max())},
        "qp_iterations_median": float(np.median(iterations)),
        "steps_with_gc": int(sum(step.gc_s > 0 for step in steps)),
        "resets": int(sum(step.reset for step in steps)),
        "tail": tail_breakdown(steps, float(np.median(iterations)), usual_qps),
    }


def profile_rti(mission: Mission, run_dir: Path) -> dict[str, Any]:
    """``mission`` on the rti path with its steps timed and classified (the module docstring)."""
    from swarm.sim.simulate import simulate

    data = mission.model_dump(mode="json")
    data["controller"]["solver"] = "rti"
    variant = mission_from_dict(data)
    recorder = _Recorder()
    with _timed_calls(recorder):
        simulate(variant, run_dir)
    return {"mission": mission.name, "duration_s": mission.duration_s, **profile_figures(recorder.steps)}
