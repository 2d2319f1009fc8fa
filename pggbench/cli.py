"""pggbench's command line: parse, validate, call plain functions."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    help="Benchmark DDPG, DDPG+HER and DDPG+HER+PGG (Progressive Goal Generation) on "
    "single-goal goal-conditioned tasks.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
# wide enough for a table when the output is a file or a pipe
console = Console(soft_wrap=True, width=None if sys.stdout.isatty() else 160)


def fail(message: str, code: int = 2) -> NoReturn:
    """One clear line on stderr and a non-zero exit: the way every bad input ends."""
    err = Console(stderr=True, soft_wrap=True, highlight=False)
    err.print("[bold red]error:[/] ", end="")
    err.print(message, markup=False)
    raise typer.Exit(code)


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


@app.command()
def run(
    task: Annotated[str | None, typer.Option(
        help="Task name(s) from tasks/ or path(s) to task files, comma-separated. "
        "[default: hand-egg-rotate-easy]")] = None,
    methods: Annotated[str | None, typer.Option(
        help="Comma-separated methods: ddpg, her (DDPG+HER), pgg (DDPG+HER+PGG), "
        "pgg-noher (DDPG+PGG). [default: ddpg,her,pgg]")] = None,
    seeds: Annotated[int | None, typer.Option(
        help="Number of seeds per method: seeds 0..N-1. With --resume: grow the run to N seeds. "
        "[default: 5]")] = None,
    preset: Annotated[str | None, typer.Option(
        help="Budget preset from the task file (quick, paper, ...). [default: paper]")] = None,
    epochs: Annotated[int | None, typer.Option(help="Override the preset's epochs.")] = None,
    gamma: Annotated[float | None, typer.Option(help="Override the discount (default 0.98).")]
        = None,
    pgg_distance: Annotated[str | None, typer.Option(
        help="Distance PGG minimises: task (the task's metric) or normalized (Euclidean after "
        "the goal normaliser).")] = None,
    pgg_allow_drops: Annotated[bool, typer.Option(
        "--pgg-allow-drops", help="Let PGG pick goals achieved with the object off the palm.")]
        = False,
    device: Annotated[str, typer.Option(help="Torch device for the learner: cpu or cuda.")]
        = "cpu",
    precision: Annotated[str | None, typer.Option(
        help="Learner arithmetic: fp32, or bf16 (hidden-to-hidden layers in bf16; weights, Adam, "
        "first and last layers fp32; faster on CPUs with AMX and on GPUs). [default: fp32]")] = None,
    env_threads: Annotated[int | None, typer.Option(
        help="Threads stepping each cell's envs; 2 puts the physics of one cell on two cores. "
        "[default: 1]")] = None,
    workers: Annotated[int | None, typer.Option(
        help="Cells at once, each in its own process with one torch thread (local backend). "
        "[default: the number of cores]")] = None,
    backend: Annotated[str, typer.Option(
        help="local (worker processes on this machine) or ray (Ray tasks; pip install "
        "'pggbench[ray]').")] = "local",
    address: Annotated[str | None, typer.Option(
        help="Ray cluster address host:port (--backend ray); default: start Ray here.")] = None,
    ray_cpus: Annotated[float, typer.Option(help="CPUs each Ray task reserves.")] = 1.0,
    ray_gpus: Annotated[float | None, typer.Option(
        help="GPUs each Ray task reserves. [default: 1 with --device cuda, else 0]")] = None,
    runs_dir: Annotated[Path, typer.Option(help="Where run directories go.")] = Path("runs"),
    run_id: Annotated[str | None, typer.Option(
        help="Name of the new run directory (default: time stamp and random suffix).")] = None,
    resume: Annotated[str | None, typer.Option(
        help="Finish the unfinished cells of this run (an id in --runs-dir, or a path); "
        "finished cells are not touched.")] = None,
    quiet: Annotated[bool, typer.Option(help="Plain log lines instead of progress bars (CI).")]
        = False,
) -> None:
    """Train every (task, method, seed) cell into a new run directory, or resume one."""
    from pggbench import grid
    from pggbench.task import TaskError, load_task
    from pggbench.train import METHODS, resolve_config

    if workers is not None and workers < 1:
        fail(f"--workers must be at least 1 (got {workers})")
    if backend not in ("local", "ray"):
        fail(f"unknown backend '{backend}'; valid backends: local, ray")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        fail(f"unknown device '{device}'; valid devices: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {device} asked for, but torch sees no CUDA device; use --device cpu")
    if seeds is not None and seeds < 1:
        fail(f"--seeds must be at least 1 (got {seeds})")

    if resume is not None:
        changed = [name for name, value in (
            ("--task", task), ("--methods", methods), ("--preset", preset), ("--epochs", epochs),
            ("--gamma", gamma), ("--pgg-distance", pgg_distance), ("--run-id", run_id),
            ("--precision", precision), ("--env-threads", env_threads))
            if value is not None] + (["--pgg-allow-drops"] if pgg_allow_drops else []) + (
            ["--device"] if device != "cpu" else [])
        if changed:
            fail(f"--resume continues a run with its own config; {', '.join(changed)} cannot "
                 "change it (only --seeds can grow it)")
        run_dir = Path(resume) if ("/" in resume or Path(resume).is_dir()) else runs_dir / resume
        try:
            record = grid.load_for_resume(run_dir, seeds)
        except grid.RunError as err:
            fail(str(err))
        unfinished = [c for c in record["cells"] if c["status"] != grid.FINISHED]
        if not unfinished:
            console.print(f"run {run_dir}: every cell is done; nothing to resume", highlight=False)
            return
    else:
        method_list = _split(methods or "ddpg,her,pgg")
        unknown = [m for m in method_list if m not in METHODS]
        if not method_list or unknown:
            fail(f"unknown method '{(unknown or [methods])[0]}'; "
                 f"valid methods: {', '.join(METHODS)}")
        if len(set(method_list)) != len(method_list):
            fail(f"--methods lists a method twice: {methods}")
        if epochs is not None and epochs < 1:
            fail(f"--epochs must be at least 1 (got {epochs})")
        if run_id is not None:
            if not run_id or "/" in run_id or run_id.startswith("."):
                fail(f"--run-id '{run_id}' is not a plain folder name")
            if (runs_dir / run_id).exists():
                fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")
        try:
            tasks = [load_task(name) for name in _split(task or "hand-egg-rotate-easy")]
            if not tasks:
                raise TaskError("--task is empty")
            if len({t.name for t in tasks}) != len(tasks):
                raise TaskError(f"--task lists a task twice: {task}")
            if precision not in (None, "fp32", "bf16"):
                raise TaskError(f"unknown precision '{precision}'; valid: fp32, bf16")
            if env_threads is not None and env_threads < 1:
                raise TaskError(f"--env-threads must be at least 1 (got {env_threads})")
            overrides = {"epochs": epochs, "gamma": gamma, "pgg_distance": pgg_distance,
                         "pgg_exclude_drops": not pgg_allow_drops, "device": device,
                         "precision": precision, "env_threads": env_threads}
            configs = {t.name: resolve_config(t, preset or "paper", overrides) for t in tasks}
            for t in tasks:
                if not t.single_goal and any(METHODS[m].pgg for m in method_list):
                    raise TaskError(f"task {t.name} samples a goal per episode, so PGG does not "
                                    "apply; use --methods ddpg,her")
        except TaskError as err:
            fail(str(err))
        except (TypeError, ValueError) as err:
            fail(f"invalid setting: {err}")
        plan = grid.GridPlan(tasks, method_list, list(range(seeds or 5)), configs,
                             preset or "paper")

    if backend == "ray":
        try:
            grid.connect_ray(address)
        except ImportError:
            fail("--backend ray needs Ray: pip install 'pggbench[ray]'")
        except (ConnectionError, ValueError, RuntimeError) as err:
            fail(f"cannot reach the Ray cluster at {address}: {err}")
    if resume is None:
        try:
            run_dir = grid.new_run(plan, runs_dir, run_id)
        except FileExistsError:
            fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")
        record = grid.read_run(run_dir)
    else:
        from pggbench.rundir import write_json

        write_json(run_dir / "run.json", record)  # new seeds' cells, if any, as pending
    chosen = grid.Backend(
        backend, workers or os.cpu_count() or 1, address, ray_cpus,
        ray_gpus if ray_gpus is not None else (1.0 if device.startswith("cuda") else 0.0))
    _print_plan(record, chosen, quiet)
    resume_command = f"pggbench run --resume {run_dir} --runs-dir {runs_dir}"
    try:
        with _Reporter(record, quiet) as reporter:
            final = grid.run_cells(run_dir, chosen, reporter.on_event)
    except KeyboardInterrupt:
        console.print(f"interrupted: finished cells and checkpoints are kept; resume with\n"
                      f"  {resume_command}", highlight=False)
        raise typer.Exit(130) from None
    statuses = [c["status"] for c in final["cells"]]
    failed = [c for c in final["cells"] if c["status"] == "failed"]
    console.print(f"run {run_dir}: {statuses.count('done')}/{len(statuses)} cells done"
                  + (f", [red]{len(failed)} failed[/]" if failed else ""), highlight=False)
    for cell in failed:
        console.print(f"  [red]failed[/] {cell['folder']}: {cell['error']} "
                      f"(log: {run_dir / cell['folder'] / 'log.txt'})", highlight=False)
    if failed:
        console.print(f"after fixing the cause, rerun them with\n  {resume_command}",
                      highlight=False)
        raise typer.Exit(1)


def _print_plan(record: dict, backend, quiet: bool) -> None:
    """The plan and an estimate of its duration from a short calibration of each task."""
    from pggbench.grid import estimate_cell_seconds, makespan
    from pggbench.task import Task
    from pggbench.train import Config

    config = record["config"]
    todo = [c for c in record["cells"] if c["status"] != "done"]
    cell_seconds: list[float] = []
    for name, spec in config["task_specs"].items():
        task, c = Task.model_validate(spec), Config(**config["tasks"][name])
        n = sum(1 for cell in todo if cell["task"] == name)
        if not n:
            continue
        try:
            seconds = estimate_cell_seconds(task, c)
            cost = f"about {_duration(seconds)} a cell"
        except Exception as err:  # noqa: BLE001 - the cells will meet it again and report it
            seconds, cost = 0.0, f"no estimate (the calibration failed: {type(err).__name__})"
        cell_seconds += [seconds] * n
        console.print(
            f"[bold]{name}[/]: {n} cells ({', '.join(config['methods'])} x seeds "
            f"{_seed_text(sorted({cell['seed'] for cell in todo if cell['task'] == name}))}), "
            f"preset {config['preset']}: {c.epochs} epochs x {c.cycles} cycles x {c.rollouts} "
            f"episodes of {task.env.episode_length} steps, {c.batches} updates a cycle; {cost}",
            highlight=False)
    if backend.name == "local":
        where = f"{backend.workers} worker process{'es' if backend.workers != 1 else ''}"
        slots = backend.workers
    else:
        where, slots = f"Ray ({backend.address or 'local'})", len(todo)
    console.print(f"{len(todo)} cells on {where}: about "
                  f"{_duration(makespan(cell_seconds, slots))} in all (from a short calibration "
                  "here; cells sharing the machine's cores run slower)", highlight=False)


def _seed_text(seeds: list[int]) -> str:
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class _Reporter:
    """Progress of a run: rich bars (overall and per active cell), or plain lines with --quiet."""

    def __init__(self, record: dict, quiet: bool):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.quiet = quiet
        self.epochs = {name: c["epochs"] for name, c in record["config"]["tasks"].items()}
        todo = [c for c in record["cells"] if c["status"] != "done"]
        self.progress = None if quiet else Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"), TimeRemainingColumn(), console=console)
        self.bars: dict[str, int] = {}
        self.done_epochs: dict[str, int] = {}
        if self.progress is not None:
            self.overall = self.progress.add_task(
                "all cells", total=sum(self.epochs[c["task"]] for c in todo), info="")

    def __enter__(self) -> "_Reporter":
        if self.progress is not None:
            self.progress.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.stop()

    def on_event(self, kind: str, cell: dict) -> None:
        label = f"{cell['task']} {cell['method']} seed {cell['seed']}"
        total = self.epochs[cell["task"]]
        latest = cell.get("latest")
        if self.quiet:
            if kind == "epoch":
                console.print(f"{label}: epoch {latest['epoch']}/{total} final_distance "
                              f"{latest['final_distance']:.4f} success_rate "
                              f"{latest['success_rate']:.2f}", highlight=False)
            elif kind == "end":
                console.print(f"{label}: {cell['status']}"
                              + (f" ({cell['error']})" if cell.get("error") else ""),
                              highlight=False)
            return
        progress = self.progress
        if kind == "start" and cell["folder"] not in self.bars:
            self.bars[cell["folder"]] = progress.add_task(label, total=total, info="")
            self.done_epochs[cell["folder"]] = 0
        bar = self.bars.get(cell["folder"])
        if bar is None:
            return
        if latest is not None:
            new = latest["epoch"] - self.done_epochs[cell["folder"]]
            self.done_epochs[cell["folder"]] = latest["epoch"]
            progress.update(bar, completed=latest["epoch"],
                            info=f"final distance {latest['final_distance']:.3f}")
            progress.advance(self.overall, new)
        if kind == "end":
            progress.remove_task(bar)
            console.print(f"{label}: {cell['status']}"
                          + (f", final distance {latest['final_distance']:.3f}" if latest else "")
                          + (f" ({cell['error']})" if cell.get("error") else ""),
                          highlight=False)


@app.command(name="ls")
def list_runs(
    runs_dir: Annotated[Path, typer.Option(help="Where run directories are.")] = Path("runs"),
) -> None:
    """List the runs: id, created, tasks, methods, seeds, cell status counts, git commit."""
    from collections import Counter

    from pggbench.rundir import read_run

    table = Table("run", "created", "tasks", "methods", "seeds", "cells", "commit")
    table.columns[0].no_wrap = True
    found = sorted(p.parent for p in runs_dir.glob("*/run.json")) if runs_dir.is_dir() else []
    for run_dir in found:
        try:
            record = read_run(run_dir)
            config = record["config"]
            counts = Counter(c["status"] for c in record["cells"])
            git = record.get("git") or {}
            commit = (git.get("commit") or "?")[:8] + ("+dirty" if git.get("dirty") else "")
            table.add_row(record["id"], record["created"], ", ".join(config["tasks"]),
                          ", ".join(config["methods"]), str(len(config["seeds"])),
                          ", ".join(f"{n} {s}" for s, n in sorted(counts.items())), commit)
        except (ValueError, KeyError, TypeError):
            table.add_row(run_dir.name, "[red]corrupt run.json[/]", "", "", "", "", "")
    if not found:
        console.print(f"no runs in {runs_dir}", highlight=False)
        return
    console.print(table)


@app.command()
def show(
    run_name: Annotated[str, typer.Argument(metavar="RUN", help="Run id in --runs-dir, or a path.")],
    runs_dir: Annotated[Path, typer.Option(help="Where run directories are.")] = Path("runs"),
) -> None:
    """Show one run's cells: status, epochs done, latest final distance and success rate."""
    from pggbench.grid import latest_metrics
    from pggbench.rundir import read_run

    run_dir = Path(run_name) if ("/" in run_name or Path(run_name).is_dir()) else runs_dir / run_name
    if not (run_dir / "run.json").is_file():
        fail(f"no run at {run_dir} (no run.json); `pggbench ls --runs-dir {runs_dir}` lists runs")
    try:
        record = read_run(run_dir)
        cells = record["cells"]
        epochs = {name: c["epochs"] for name, c in record["config"]["tasks"].items()}
    except (ValueError, KeyError, TypeError) as err:
        fail(f"run {run_dir} has a corrupt run.json ({type(err).__name__}: {err})")
    console.print(f"run {record['id']}, created {record['created']}, command: "
                  f"{' '.join(record['command'])}", highlight=False)
    table = Table("task", "method", "seed", "status", "epoch", "env steps", "final distance",
                  "success rate", "wall time")
    for cell in cells:
        latest = latest_metrics(run_dir / cell["folder"] / "metrics.csv")
        table.add_row(cell["task"], cell["method"], str(cell["seed"]), cell["status"],
                      f"{latest['epoch']}/{epochs[cell['task']]}" if latest else
                      f"0/{epochs[cell['task']]}",
                      str(latest["env_steps"]) if latest else "",
                      f"{latest['final_distance']:.4f}" if latest else "",
                      f"{latest['success_rate']:.2f}" if latest else "",
                      _duration(latest["wall_time_s"]) if latest else "")
    console.print(table)
    for cell in cells:
        if cell.get("error"):
            console.print(f"[red]{cell['folder']}[/]: {cell['error']}", highlight=False)


@app.command()
def bench(
    task: Annotated[str, typer.Option(help="Task name or task file.")] = "hand-egg-rotate-easy",
    preset: Annotated[str, typer.Option(
        help="Preset whose update ratio and networks are measured.")] = "paper",
    precision: Annotated[str, typer.Option(help="Learner arithmetic: fp32 or bf16.")] = "fp32",
    env_threads: Annotated[int, typer.Option(help="Threads stepping the cell's envs.")] = 1,
    repeats: Annotated[int, typer.Option(help="Timed runs per figure; medians are shown.")] = 5,
    parallel: Annotated[bool, typer.Option(
        help="Also measure two cells in two processes against one.")] = True,
    memory: Annotated[bool, typer.Option(
        help="Also measure resident memory with a full replay buffer.")] = True,
    out: Annotated[Path | None, typer.Option(
        help="JSON file for the figures. [default: reports/bench-<task>.json]")] = None,
) -> None:
    """Measure throughput against the machine's limits and write the figures as JSON."""
    from pggbench.bench import describe, run_bench, write_bench
    from pggbench.task import TaskError, load_task

    if repeats < 1:
        fail(f"--repeats must be at least 1 (got {repeats})")
    if precision not in ("fp32", "bf16"):
        fail(f"unknown precision '{precision}'; valid: fp32, bf16")
    if env_threads < 1:
        fail(f"--env-threads must be at least 1 (got {env_threads})")
    try:
        name = load_task(task).name
        result = run_bench(task, preset, {"precision": precision, "env_threads": env_threads},
                           repeats, parallel, memory)
    except TaskError as err:
        fail(str(err))
    table = Table("figure", "measured", "against")
    for row in describe(result):
        table.add_row(*row)
    console.print(table)
    out = out or Path("reports") / f"bench-{name}.json"
    write_bench(result, out)
    console.print(f"figures written to {out}", highlight=False)


@app.command()
def tasks(
    measure: Annotated[bool, typer.Option(
        help="Build each env and measure the initial distance to the target.")] = True,
) -> None:
    """List the tasks in tasks/ with their target and measured initial distance."""
    from pggbench.task import TaskError, load_task, task_names

    table = Table("task", "env", "distance", "target", "threshold", "T", "initial distance")
    table.columns[0].no_wrap = True
    for name in task_names():
        try:
            t = load_task(name)
        except TaskError as err:
            table.add_row(name, f"[red]{err}[/]", "", "", "", "", "")
            continue
        if t.target.from_env:
            target = "sampled by the env"
        elif t.target.goal is not None:
            target = str(list(t.target.goal))
        else:
            target = f"initial turned {t.target.angle:.4f} rad about {list(t.target.axis)}"
        initial = initial_distance(t) if measure and t.single_goal else None
        table.add_row(t.name, t.env.id, t.goal.distance, target, f"{t.goal.threshold:g}",
                      str(t.env.episode_length), "" if initial is None else f"{initial:.3f}")
    console.print(table)


@app.command()
def view(
    run_name: Annotated[str | None, typer.Argument(
        metavar="RUN", help="Run id in --runs-dir, or a path (default: the latest run).")]
        = None,
    task: Annotated[str | None, typer.Option(help="Only this task's cells.")] = None,
    method: Annotated[str | None, typer.Option(
        help="Only this method's cells: ddpg, her, pgg or pgg-noher.")] = None,
    seed: Annotated[int | None, typer.Option(help="Only this seed's cells.")] = None,
    save: Annotated[Path | None, typer.Option(
        help="Write the chosen cells' recordings to this one .rrd file instead of opening a "
        "viewer (without a display the default is <run>/view.rrd).")] = None,
    runs_dir: Annotated[Path, typer.Option(help="Where run directories are.")] = Path("runs"),
) -> None:
    """Open the cells' goal recordings (goals.rrd) in the Rerun viewer, or write one .rrd."""
    from pggbench import recording
    from pggbench.train import METHODS

    if method is not None and method not in METHODS:
        fail(f"unknown method '{method}'; valid methods: {', '.join(METHODS)}")
    if save is not None and save.suffix != ".rrd":
        fail(f"--save must name a .rrd file (got {save})")
    try:
        run_dir = recording.find_run(runs_dir, run_name)
        record, cells = recording.select_cells(run_dir, task, method, seed)
    except (recording.RecordingError, ValueError, KeyError) as err:
        fail(str(err))
    files = [recording.ensure_recording(cell, record) for cell in cells]
    names = ", ".join(str(cell.relative_to(run_dir)) for cell in cells)
    if save is None and recording.has_display():
        try:
            recording.spawn_viewer(files)
        except OSError as err:
            console.print(f"could not start the viewer ({err}); writing a file instead",
                          highlight=False)
        else:
            console.print(f"opened {len(files)} recording(s) of run {run_dir.name} in the Rerun "
                          f"viewer: {names}", highlight=False)
            return
    out = save if save is not None else run_dir / "view.rrd"
    recording.merge_recordings(files, out)
    console.print(f"wrote {out}: {len(files)} recording(s) of run {run_dir.name}: {names}",
                  highlight=False)
    console.print(f"open it with: {recording.open_command(out)}", highlight=False)


@app.command()
def report(
    runs: Annotated[list[str] | None, typer.Argument(
        metavar="RUN",
        help="Run ids in --runs-dir or paths to run directories; two or more are put side by "
        "side (before and after a change). None: the latest run in --runs-dir.",
        show_default=False)] = None,
    runs_dir: Annotated[Path, typer.Option(help="Where run ids are looked up.")] = Path("runs"),
    out: Annotated[Path | None, typer.Option(
        help="Folder for the report (default: reports/<run-id>, or reports/<runA>+<runB> for "
        "several runs); an earlier report there is replaced whole.", show_default=False)]
        = None,
    reps: Annotated[int, typer.Option(
        help="Bootstrap resamples for the 95% confidence intervals.")] = 10_000,
) -> None:
    """Tables, statistics and figures (report.md, report.html, CSVs) of runs, from their files."""
    from pggbench import (
        report as reporting,  # reads run files only, never the training code
    )

    if reps < 100:
        fail(f"--reps must be at least 100 (got {reps})")
    try:
        paths = ([reporting.resolve_run(name, runs_dir) for name in runs] if runs
                 else [reporting.latest_run(runs_dir)])
        data = reporting.load_runs(paths)
        written = reporting.write_report(
            data, out if out is not None else Path("reports") / reporting.report_name(data), reps)
    except reporting.ReportError as err:
        fail(str(err))
    console.print(reporting.summary_table(written.summary))
    console.print(f"report: {written.out / 'report.md'} and {written.out / 'report.html'} "
                  f"({len(written.files)} files)", highlight=False)


@app.command()
def check(
    run_name: Annotated[str | None, typer.Argument(
        metavar="RUN", help="Run id in --runs-dir, or a path to a run directory (default: the "
        "latest run in --runs-dir; name it in CI).", show_default=False)] = None,
    rules: Annotated[Path | None, typer.Option(
        help="The thresholds file (TOML) of absolute, relative and baseline rules, see "
        "docs/ci.md. Required.", show_default=False)] = None,
    baseline: Annotated[str | None, typer.Option(
        help="A run to compare with (an id in --runs-dir, or a path): the reference of the "
        "rules file's baseline rules.", show_default=False)] = None,
    runs_dir: Annotated[Path, typer.Option(help="Where run ids are looked up.")] = Path("runs"),
    junit: Annotated[Path | None, typer.Option(
        help="Also write the results as JUnit XML to this file: one testcase per rule, a "
        "failure for each broken one.", show_default=False)] = None,
    json_output: Annotated[bool, typer.Option(
        "--json", help="Print the results as JSON on stdout instead of the table.")] = False,
    reps: Annotated[int, typer.Option(
        help="Bootstrap resamples for the 95% confidence intervals.")] = 10_000,
) -> None:
    """Check a run against regression thresholds: exit 0 when every rule passes, 1 when one
    fails, 2 on bad input (rules file, run, a rule the run cannot answer)."""
    from pggbench import check as checking
    from pggbench.report import ReportError

    if rules is None:
        fail("--rules FILE is required: the thresholds file (see docs/ci.md)")
    if reps < 100:
        fail(f"--reps must be at least 100 (got {reps})")
    if junit is not None and junit.is_dir():
        fail(f"--junit {junit} is a directory; give a file name")
    try:
        checked = checking.run_check(rules, run_name, runs_dir, baseline, reps)
    except (checking.CheckError, ReportError) as err:
        fail(str(err))
    if junit is not None:
        from pggbench.rundir import write_atomic

        try:
            write_atomic(junit, checking.junit_xml(checked))
        except OSError as err:
            fail(f"cannot write --junit {junit}: {err}")
    if json_output:
        typer.echo(checking.results_json(checked))
    else:
        console.print(checking.results_table(checked))
        console.print(checking.verdict(checked), highlight=False, markup=False)
    if checked.failed:
        raise typer.Exit(1)


def initial_distance(task) -> float:
    """Distance from the achieved goal at reset to the original target (seed 0)."""
    from pggbench.env import TaskEnv, original_target

    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        return float(task.distance(first.achieved_goal, original_target(task, first)))
    finally:
        env.close()


if __name__ == "__main__":  # python -m pggbench.cli
    app()
