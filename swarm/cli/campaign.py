"""The commands of campaigns: ``generate`` (mission files from a spec), ``campaign`` (many missions
flown and judged, a table and a report) and ``campaign-report`` (the report again, of one or
more campaigns side by side)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from swarm.cli._app import SetOption, _error, app, console
from swarm.runtime.spawner import DEFAULT_SPAWN, SPAWN_METHODS

SOLVERS = ("baseline", "rti", "acados")


def _seeds(text: str) -> list[int]:
    """``A:B`` → A … B−1; ``N`` → [N]."""
    try:
        if ":" in text:
            low, high = (int(part) for part in text.split(":", 1))
        else:
            low = int(text)
            high = low + 1
    except ValueError:
        _error(f"--seeds {text!r}: expected A:B (seeds A to B−1) or one seed N")
        raise typer.Exit(code=2) from None
    if high <= low or low < 0:
        _error(f"--seeds {text!r}: expected 0 ≤ A < B")
        raise typer.Exit(code=2)
    return list(range(low, high))


def _spec(path: Path):
    from swarm.campaign.spec import SpecError, load_spec

    try:
        return load_spec(path)
    except SpecError as exc:
        _error(str(exc), highlight=False)
        raise typer.Exit(code=2) from None


def _generate(spec_path: Path, seeds: list[int], out: Path) -> list[Path]:
    from swarm.campaign.generate import GenerationError, write_missions

    spec = _spec(spec_path)
    try:
        written = write_missions(spec, seeds, out, str(spec_path))
    except GenerationError as exc:
        _error(str(exc))
        raise typer.Exit(code=1) from None
    return [path for _, path in written]


@app.command()
def generate(
    spec_file: Path = typer.Argument(
        ..., help="Generator spec (YAML), e.g. mission_files/campaign/spec.yaml."
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="First mission seed."),
    count: int = typer.Option(1, "--count", min=1, help="Missions: seeds SEED … SEED+COUNT−1."),
    out: Path = typer.Option(Path("runs/generated"), "--out", "-o", help="Folder for the mission files."),
    table: bool = typer.Option(False, "--table", help="Print the spec's ranges as a markdown table instead."),
) -> None:
    """Write mission files drawn from a spec's ranges (docs/campaign.md), one per seed; each is
    an ordinary mission, checked by the mission loader."""
    if table:
        from swarm.campaign.spec import spec_table

        sys.stdout.write(spec_table(_spec(spec_file)))
        return
    paths = _generate(spec_file, list(range(seed, seed + count)), out)
    console.print(f"wrote {len(paths)} mission(s) to {out}/ ({paths[0].name} … {paths[-1].name})")


def _label(rows: list[dict], fallback: str) -> str:
    solvers = sorted({str(row.get("controller.solver") or row.get("solver") or "") for row in rows} - {""})
    return ", ".join(solvers) if solvers else fallback


@app.command()
def campaign(
    source: Path = typer.Argument(
        ..., help="A folder of mission files, or a generator spec (YAML) with --seeds."
    ),
    out: Path = typer.Option(Path("runs/campaign"), "--out", "-o", help="Output folder."),
    seeds: str | None = typer.Option(None, "--seeds", help="With a spec: seeds A:B (A … B−1)."),
    jobs: int | None = typer.Option(
        None, "--jobs", "-j", min=1, help="Missions at once (default: the CPUs this process may use)."
    ),
    ray: str | None = typer.Option(
        None,
        "--ray",
        help="Run the missions as Ray tasks: 'local' starts a Ray of --jobs CPUs here, 'auto' or "
        "HOST:PORT joins a cluster (the optional extra: pip install 'dnmpc-swarm[ray]').",
    ),
    solver: str | None = typer.Option(None, "--solver", help="Fly every mission on this solver path."),
    overrides: list[str] | None = SetOption,
    criteria_file: Path | None = typer.Option(
        None, "--criteria", help="Criteria (YAML) other than the declared defaults."
    ),
    report: Path | None = typer.Option(
        None, "--report", help="Folder for the report, its figures and a copy of the table (default: --out)."
    ),
    compare: list[Path] | None = typer.Option(
        None,
        "--compare",
        help="Another campaign's folder, drawn side by side in the report on this campaign's "
        "missions (repeatable).",
    ),
    spawn: str = typer.Option(DEFAULT_SPAWN, "--spawn", help="How local workers start: fork-server or exec."),
) -> None:
    """Fly many missions in parallel and judge each against the declared criteria: OUT/table.csv
    (one row per mission: every summary figure, pass/fail per criterion, wall time) and
    OUT/report.md with the distributions' plots (docs/campaign.md)."""
    from swarm.campaign.criteria import CriteriaError, load_criteria
    from swarm.campaign.runner import RayUnavailable, cpu_count, run_campaign

    if solver is not None and solver not in SOLVERS:
        _error(f"--solver {solver!r}: choose one of {', '.join(SOLVERS)}")
        raise typer.Exit(code=2)
    if spawn not in SPAWN_METHODS:
        _error(f"--spawn {spawn!r}: choose one of {', '.join(SPAWN_METHODS)}")
        raise typer.Exit(code=2)
    try:
        criteria = load_criteria(criteria_file)
    except CriteriaError as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    if source.is_dir():
        if seeds is not None:
            _error(f"--seeds goes with a generator spec; {source} is a folder of missions")
            raise typer.Exit(code=2)
        missions = sorted(source.glob("*.yaml"))
        if not missions:
            _error(f"{source}: no mission files (*.yaml)")
            raise typer.Exit(code=2)
    elif source.is_file():
        if seeds is None:
            _error(f"{source}: a generator spec needs --seeds A:B")
            raise typer.Exit(code=2)
        missions = _generate(source, _seeds(seeds), out / "missions")
        console.print(f"generated {len(missions)} mission(s) into {out / 'missions'}/")
    else:
        _error(f"{source}: no such folder or file")
        raise typer.Exit(code=2)
    if ray is not None:
        try:
            from swarm.campaign.runner import _import_ray

            _import_ray()
        except RayUnavailable as exc:
            _error(str(exc))
            raise typer.Exit(code=2) from None
    jobs = jobs or cpu_count()
    if spawn == "fork-server" and ray is None:
        from swarm.runtime.spawner import start_fork_server

        start_fork_server()
    width = max(len(path.stem) for path in missions)

    def progress(row: dict, done: int, total: int) -> None:
        if row.get("error"):
            verdict = f"[bold red]error[/] {row['error'][:120]}"
        elif row.get("pass") == "pass":
            verdict = "[green]pass[/]"
        else:
            failed = [
                k.removeprefix("pass.") for k, v in row.items() if k.startswith("pass.") and v == "fail"
            ]
            verdict = f"[yellow]fail[/] ({', '.join(failed)})"
        console.print(
            f"[{done:>{len(str(total))}}/{total}] {row['mission']:<{width}} "
            f"{row.get('wall_s', 0.0):6.1f} s  {verdict}",
            highlight=False,
        )

    where = f"Ray ({ray})" if ray else f"{jobs} local worker(s)"
    console.print(f"flying {len(missions)} mission(s) on {where}; rows in {out / 'table.csv'} as they finish")
    try:
        result = run_campaign(
            missions,
            out,
            jobs=jobs,
            solver=solver,
            overrides=overrides or [],
            criteria=criteria,
            ray_address=ray,
            spawn_method=spawn,  # type: ignore[arg-type]
            progress=progress,
        )
    except KeyboardInterrupt:
        console.print(f"interrupted: the missions finished are in {out / 'table.csv'}")
        _write_report(out, report or out, compare or [], criteria, None)
        raise typer.Exit(code=130) from None
    rows = result.rows
    passed = sum(1 for row in rows if row.get("pass") == "pass")
    errored = sum(1 for row in rows if row.get("error"))
    console.print(
        f"{len(rows)} mission(s) in {result.wall_s:.0f} s: {passed} passed every criterion, "
        f"{len(rows) - passed - errored} failed one or more, {errored} errored"
    )
    command = "swarm " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["campaign"] else None
    _write_report(out, report or out, compare or [], criteria, command)


def _write_report(out: Path, report_dir: Path, compare: list[Path], criteria, command: str | None) -> None:
    """The report of the campaign in ``out`` into ``report_dir``, with each of ``compare`` side by
    side on the same missions (those of ``out``), all judged by ``criteria``."""
    from swarm.campaign.report import write_report
    from swarm.campaign.table import TABLE_FILE, read_rows, write_table

    series: dict[str, list[dict]] = {}
    names: set[str] | None = None
    for folder in [out, *compare]:
        try:
            rows = read_rows(folder)
        except OSError as exc:
            _error(f"{folder}: not a campaign folder (no rows.jsonl): {exc.strerror or exc}")
            raise typer.Exit(code=2) from None
        if names is None:
            names = {str(row.get("mission")) for row in rows}
        rows = [row for row in rows if str(row.get("mission")) in names]
        for row in rows:  # judged again: the criteria given now are the ones the report states
            row.update(criteria.judge(row))
        label = _label(rows, folder.name)
        label = label if label not in series else f"{label} ({folder.name})"
        series[label] = rows
    report_dir.mkdir(parents=True, exist_ok=True)
    for index, (label, rows) in enumerate(series.items()):
        name = TABLE_FILE if index == 0 else f"table-{label.replace(' ', '_')}.csv"
        if index or (out / TABLE_FILE).resolve() != (report_dir / name).resolve():
            write_table(rows, report_dir / name)
    path = write_report(series, report_dir, criteria, title="Campaign", command=command)
    console.print(f"report: {path}")


@app.command("campaign-report")
def campaign_report(
    folders: list[Path] = typer.Argument(..., help="Campaign folders (each with rows.jsonl), side by side."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Report folder (default: the first campaign's)."
    ),
    criteria_file: Path | None = typer.Option(
        None, "--criteria", help="Criteria (YAML) for the bounds drawn."
    ),
) -> None:
    """Write the report of one or more finished campaigns again (report.md and its figures); the
    others side by side with the first, on the first one's missions."""
    from swarm.campaign.criteria import CriteriaError, load_criteria

    try:
        criteria = load_criteria(criteria_file)
    except CriteriaError as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    command = "swarm " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["campaign-report"] else None
    _write_report(folders[0], out or folders[0], folders[1:], criteria, command)
