"""A bench result as tables: in the terminal (``print_bench``) and as the generated page
``docs/benchmarks.md`` (``bench_markdown``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.bench.host import host_line


def _fixed(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def _cell(cell: Callable[[dict], str], figures: dict[str, Any]) -> str:
    return "n/a" if "error" in figures else cell(figures)


@dataclass
class FigureTable:
    """One table of a bench result, as text, for the console (``print_bench``) and the page
    (``bench_markdown``) alike."""

    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)
    labelled: bool = False
    """The first column names the rows (left-aligned); every other column is right-aligned."""
    notes: list[tuple[str, bool]] = field(default_factory=list)
    """Lines that follow the table, each with whether the console may highlight it."""


def bench_tables(result: dict[str, Any]) -> list[FigureTable]:
    """The tables of a bench result: the solver paths, the paper runs, the scale runs (each
    where the result has it)."""
    paths = result["paths"]
    solvers = FigureTable(
        f"solver paths: {result['mission']}, {result['duration_s']:g} s, leader + follower",
        ["figure", *paths],
        labelled=True,
    )
    rows: list[tuple[str, Callable[[dict], str]]] = [
        ("step median [ms]", lambda f: _fixed(f["step_ms"]["median"])),
        ("step p95 [ms]", lambda f: _fixed(f["step_ms"]["p95"])),
        ("step p99 [ms]", lambda f: _fixed(f["step_ms"]["p99"])),
        ("step p99 / median", lambda f: _fixed(f.get("p99_over_median"))),
        ("step max [ms]", lambda f: _fixed(f["step_ms"]["max"])),
        ("solve at t = 0 [ms]", lambda f: _fixed(f["initial_solve_ms"])),
        ("steps", lambda f: str(f["steps"])),
        ("fallbacks", lambda f: str(f["failures"])),
        ("steps without a command", lambda f: str(f["steps_without_command"])),
        ("RMS tracking error [m]", lambda f: _fixed(f["rms_tracking_error_m"])),
        ("min obstacle clearance [m]", lambda f: f"{f['min_obstacle_clearance_m']:+.3f}"),
        ("min inter-agent distance [m]", lambda f: f"{f['min_inter_agent_distance_m']:.3f}"),
        ("wall time [s]", lambda f: f"{f['wall_s']:.1f}"),
    ]
    if any(figures.get("internal_solve_ms") for figures in paths.values()):
        # acados' own time, apart from its Python interface's set/get calls in the step.
        rows.insert(
            4,
            (
                "of which the solver's own [ms]",
                lambda f: _fixed(f["internal_solve_ms"]["median"]) if f.get("internal_solve_ms") else "",
            ),
        )
    if any(figures.get("step_ms_median_by_run") for figures in paths.values()):
        rows.insert(
            1,
            (
                "its closed loops' own medians [ms]",
                lambda f: " / ".join(_fixed(m) for m in f["step_ms_median_by_run"])
                if f.get("step_ms_median_by_run")
                else "one closed loop",
            ),
        )
    solvers.rows = [[label, *(_cell(cell, paths[solver]) for solver in paths)] for label, cell in rows]
    if any(figures.get("runs", 1) > 1 for figures in paths.values()):
        solvers.notes.append(
            (
                "the fast paths flew the closed loop several times, once before the baseline and the rest "
                "after it; their step figures are those of all their loops' steps together, the other "
                "figures the first loop's (the loops are the same)",
                False,
            )
        )
    for solver, figures in paths.items():
        if "error" in figures:
            solvers.notes.append((f"{solver}: not measured: {figures['error']}", False))
    if result.get("ratio_median") is not None:
        solvers.notes.append(
            (f"ratio_median (baseline median / fast median) = {result['ratio_median']:.1f}", True)
        )
    if result.get("blasfeo"):
        solvers.notes.append((f"HPIPM's BLASFEO: {result['blasfeo']}", True))
    if result.get("blasfeo_overrides"):
        replaced = ", ".join(result["blasfeo_overrides"])
        solvers.notes.append((f"BLASFEO functions run from the project's own C: {replaced}", False))
    tables = [solvers]
    parts = ["solvers"]  # which part of the bench each table shows (``part_hosts``' keys)
    profile = result.get("rti_profile")
    if profile and profile.get("steps"):
        tables += _profile_tables(profile)
        parts += ["rti_profile", "rti_profile"]
    runs_and_simulations = [*result.get("paper_runs", []), *result.get("paper_simulate_runs", [])]
    if runs_and_simulations:
        runs = FigureTable(
            f"paper mission, whole commands: {runs_and_simulations[0]['command']}",
            [
                "command",
                "solver cache",
                "first solves cached",
                "whole run [s]",
                "start-up [s]",
                "mission loop [s]",
                "end [s]",
                "exit",
            ],
            labelled=True,
        )
        for row in runs_and_simulations:
            runs.rows.append(
                [
                    f"swarm {row.get('subcommand', 'run')}",
                    row["cache"],
                    row.get("first_solves_cached") or "—",
                    f"{row['wall_s']:.1f}",
                    *(_fixed(row[phase]) for phase in ("start_s", "loop_s", "end_s")),
                    str(row["exit_code"]),
                ]
            )
        versus = result.get("paper_run_vs_simulate")
        if versus and versus.get("ratio") is not None:
            runs.notes.append(
                (
                    f"swarm run / swarm simulate, whole commands (medians of {versus['pairs']} interleaved "
                    f"pairs): {versus['run_wall_s']:.1f} s / {versus['simulate_wall_s']:.1f} s = "
                    f"{versus['ratio']:.2f}",
                    True,
                )
            )
        if versus and versus.get("loop_ratio") is not None:
            runs.notes.append(
                (
                    f"their mission loops alone: {versus['run_loop_s']:.1f} s / "
                    f"{versus['simulate_loop_s']:.1f} s = {versus['loop_ratio']:.2f} (swarm simulate's "
                    "loop is its summary's wall_s; start-up, first solves and plots are left out of both)",
                    True,
                )
            )
        if versus and versus.get("cpu_ratio") is not None:
            switches = [versus.get(f"{c}_voluntary_switches") for c in ("run", "simulate")]
            runs.notes.append(
                (
                    f"CPU time of all their processes: {versus['run_cpu_s']:.1f} s / "
                    f"{versus['simulate_cpu_s']:.1f} s = {versus['cpu_ratio']:.2f} (the same flights: "
                    "what swarm run adds is its processes' own work and their messages, on the same "
                    "cores)"
                    + (
                        f"; voluntary context switches {switches[0]:,} / {switches[1]:,}"
                        if None not in switches
                        else ""
                    ),
                    True,
                )
            )
        tables.append(runs)
        parts.append("paper")
    if result.get("scale"):
        scale = FigureTable(
            "scale: swarm run, lockstep, chain of n AUVs",
            ["n", "simulated [s]", "mission loop [s]", "real-time factor", "whole run [s]", "fallbacks"],
        )
        for row in result["scale"]:
            rtf = row["real_time_factor"]
            loop = row["loop_wall_s"]
            scale.rows.append(
                [
                    str(row["n"]),
                    f"{row['simulated_s']:.1f}",
                    "—" if loop is None or loop != loop else f"{loop:.1f}",  # NaN: no last step
                    "incomplete" if rtf is None else f"{rtf:.2f}",
                    f"{row['run_wall_s']:.1f}",
                    "—" if row["failures"] is None else str(row["failures"]),
                ]
            )
            if row.get("incomplete_vehicles"):
                steps = ", ".join(f"{k} {v}" for k, v in row["incomplete_vehicles"].items())
                scale.notes.append(
                    (f"n = {row['n']}: vehicles short of their steps (steps flown): {steps}", False)
                )
        tables.append(scale)
        parts.append("scale")
    hosts = result.get("part_hosts") or {}
    for table, part in zip(tables, parts, strict=True):
        host = hosts.get(part) or result.get("host")
        if host:  # every absolute figure beside the machine it comes from, as the part found it
            table.notes.append((host_line(host), False))
    return tables


def _profile_tables(profile: dict[str, Any]) -> list[FigureTable]:
    """The rti path's profiled steps (``swarm.bench.profile``): the Python share, and the tail."""
    share = FigureTable(
        f"rti step profiled: {profile['mission']}, {profile['duration_s']:g} s, leader + follower "
        "(step = controller step + safety filter)",
        ["figure", "rti"],
        labelled=True,
    )
    share.rows = [
        ["steps", str(profile["steps"])],
        ["Python share of the step time", f"{100 * profile['python_share']:.1f} %"],
        ["step median [ms]", _fixed(profile["step_ms"]["median"])],
        ["step p99 [ms]", _fixed(profile["step_ms"]["p99"])],
        ["step p99 / median", _fixed(profile["p99_over_median"])],
        ["in compiled calls, median step [ms]", _fixed(profile["compiled_ms_median"])],
        ["in Python, median step [ms]", _fixed(profile["python_ms_median"])],
        [
            "QPs in a step: usual / most",
            f"{profile['qps_per_step']['usual']} / {profile['qps_per_step']['max']}",
        ],
        ["HPIPM iterations, median step", f"{profile['qp_iterations_median']:g}"],
        ["steps with a GC pass", str(profile["steps_with_gc"])],
        ["resets", str(profile["resets"])],
    ]
    share.notes.append(
        (
            "compiled calls: each QP's two calls of the compiled iteration (the stage derivatives, "
            "gaps and Cholesky test; the assembly, HPIPM's solve and the read-back), or without it "
            "the CasADi map call and HPIPM's solve; the safety filter's barrier function and QP "
            "(swarm/bench/profile.py)",
            False,
        )
    )
    tail = profile["tail"]
    causes = FigureTable(
        f"rti tail: the {tail['steps']} profiled steps above the p99 ({tail['threshold_ms']:.2f} ms), "
        "by first matching cause",
        ["cause", "steps", "median [ms]"],
        labelled=True,
    )
    causes.rows = [
        [name, str(count), _fixed(tail["median_ms_by_class"][name])]
        for name, count in tail["by_class"].items()
    ]
    return [share, causes]


def print_bench(result: dict[str, Any], console: Any) -> None:
    """The bench's tables on a rich console; the units' brackets ("[ms]") are shown as written,
    not taken for markup."""
    from rich.markup import escape
    from rich.table import Table

    if result.get("host"):
        console.print(escape(host_line(result["host"])), highlight=False)
    for figures in bench_tables(result):
        table = Table(title=figures.title)
        for index, column in enumerate(figures.columns):
            table.add_column(escape(column), justify="left" if figures.labelled and index == 0 else "right")
        for row in figures.rows:
            table.add_row(*(escape(cell) for cell in row))
        console.print(table)
        for note, highlight in figures.notes:
            console.print(escape(note), highlight=highlight)


BENCHMARKS_PAGE = "docs/benchmarks.md"
"""Where the generated page is kept, relative to the repository's root."""
BENCH_REPORT_COMMAND = f"swarm bench-report BENCH_JSON --out {BENCHMARKS_PAGE}"


PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""The folder the ``swarm`` package is in: the repository, for a source checkout."""


def _markdown_cell(text: str) -> str:
    """``text`` on one line for a Markdown table, with the machine's own paths left out: a path
    inside the environment is shown from the environment's root (``.venv/...``), one inside the
    repository from the repository's (``mission_files/...``)."""
    text = text.replace(f"{sys.prefix}{os.sep}", f"{Path(sys.prefix).name}{os.sep}")
    text = text.replace(f"{PROJECT_ROOT}{os.sep}", "")
    return " ".join(text.split()).replace("|", "\\|")


def bench_markdown(result: dict[str, Any]) -> str:
    """A bench result (``swarm bench --json``) as the page ``docs/benchmarks.md``: the host, then
    every table ``print_bench`` prints, with the lines that follow them."""
    lines = [
        f"<!-- Generated by `{BENCH_REPORT_COMMAND}`; do not edit by hand. -->",
        "",
        "# Benchmarks",
        "",
        f"Generated by `{BENCH_REPORT_COMMAND}`, BENCH_JSON being what `swarm bench --json` "
        "printed (`swarm bench --markdown FILE` writes the page at once); do not edit it by hand. "
        "What each figure measures: the docstring of `swarm/bench/__init__.py`.",
    ]
    if result.get("host"):
        lines += ["", f"**{host_line(result['host'])}**"]
    for figures in bench_tables(result):
        align = ["---:"] * len(figures.columns)
        if figures.labelled:
            align[0] = "---"
        lines += [
            "",
            f"## {_markdown_cell(figures.title)}",
            "",
            "| " + " | ".join(_markdown_cell(column) for column in figures.columns) + " |",
            "|" + "|".join(align) + "|",
            *("| " + " | ".join(_markdown_cell(cell) for cell in row) + " |" for row in figures.rows),
        ]
        if figures.notes:
            lines += ["", *(f"- {_markdown_cell(note)}" for note, _ in figures.notes)]
    return "\n".join(lines) + "\n"
