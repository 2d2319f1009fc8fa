"""pggbench's command line: parse, validate, call plain functions."""

from __future__ import annotations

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
    Console(stderr=True).print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


@app.command()
def run(
    task: Annotated[str, typer.Option(
        help="Task name(s) from tasks/ or path(s) to task files, comma-separated.")]
        = "hand-egg-rotate-easy",
    methods: Annotated[str, typer.Option(
        help="Comma-separated methods: ddpg, her (DDPG+HER), pgg (DDPG+HER+PGG), "
        "pgg-noher (DDPG+PGG).")] = "ddpg,her,pgg",
    seeds: Annotated[int, typer.Option(help="Number of seeds per method: seeds 0..N-1.")] = 5,
    preset: Annotated[str, typer.Option(
        help="Budget preset from the task file (quick, paper, ...).")] = "paper",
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
    runs_dir: Annotated[Path, typer.Option(help="Where run directories go.")] = Path("runs"),
    run_id: Annotated[str | None, typer.Option(
        help="Name of the new run directory (default: time stamp and random suffix).")] = None,
    quiet: Annotated[bool, typer.Option(help="Only the final summary.")] = False,
) -> None:
    """Train every (task, method, seed) cell, one after another, into a new run directory."""
    from pggbench.grid import GridPlan, run_grid
    from pggbench.task import TaskError, load_task
    from pggbench.train import METHODS, resolve_config

    method_list = _split(methods)
    unknown = [m for m in method_list if m not in METHODS]
    if not method_list or unknown:
        fail(f"unknown method '{(unknown or [methods])[0]}'; valid methods: {', '.join(METHODS)}")
    if len(set(method_list)) != len(method_list):
        fail(f"--methods lists a method twice: {methods}")
    if seeds < 1:
        fail(f"--seeds must be at least 1 (got {seeds})")
    if epochs is not None and epochs < 1:
        fail(f"--epochs must be at least 1 (got {epochs})")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        fail(f"unknown device '{device}'; valid devices: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {device} asked for, but torch sees no CUDA device; use --device cpu")
    if run_id is not None:
        if not run_id or "/" in run_id or run_id.startswith("."):
            fail(f"--run-id '{run_id}' is not a plain folder name")
        if (runs_dir / run_id).exists():
            fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")
    try:
        tasks = [load_task(name) for name in _split(task)]
        if not tasks:
            raise TaskError("--task is empty")
        if len({t.name for t in tasks}) != len(tasks):
            raise TaskError(f"--task lists a task twice: {task}")
        overrides = {"epochs": epochs, "gamma": gamma, "pgg_distance": pgg_distance,
                     "pgg_exclude_drops": not pgg_allow_drops, "device": device}
        configs = {t.name: resolve_config(t, preset, overrides) for t in tasks}
        for t in tasks:
            if not t.single_goal and any(METHODS[m].pgg for m in method_list):
                raise TaskError(f"task {t.name} samples a goal per episode, so PGG does not "
                                "apply; use --methods ddpg,her")
    except TaskError as err:
        fail(str(err))
    except (TypeError, ValueError) as err:
        fail(f"invalid setting: {err}")

    plan = GridPlan(tasks, method_list, list(range(seeds)), configs, preset)
    n_cells = len(tasks) * len(method_list) * seeds
    if not quiet:
        for t in tasks:
            c = configs[t.name]
            console.print(
                f"[bold]{t.name}[/]: {len(method_list)} methods x {seeds} seeds, preset {preset}: "
                f"{c.epochs} epochs x {c.cycles} cycles x {c.rollouts} episodes of "
                f"{t.env.episode_length} steps, {c.batches} updates a cycle", highlight=False)

    def on_event(kind: str, cell: dict, row: dict | None) -> None:
        label = f"{cell['task']} {cell['method']} seed {cell['seed']}"
        if kind == "epoch" and not quiet:
            console.print(
                f"  {label}  epoch {row['epoch']:>3}  final_distance {row['final_distance']:.3f}  "
                f"success {row['success_rate']:.2f}  steps {row['env_steps']}  "
                f"{row['wall_time_s']:.0f}s", highlight=False)
        elif kind == "end" and cell["status"] == "failed":
            console.print(f"  [red]{label} failed:[/] {cell['error']}", highlight=False)

    try:
        run_dir = run_grid(plan, runs_dir, run_id, on_event)
    except KeyboardInterrupt:
        console.print("interrupted; finished cells are kept in the run directory")
        raise typer.Exit(130) from None
    except FileExistsError:
        fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")
    from pggbench.rundir import read_run

    statuses = [c["status"] for c in read_run(run_dir)["cells"]]
    failed = statuses.count("failed")
    console.print(f"run {run_dir}: {statuses.count('done')}/{n_cells} cells done"
                  + (f", [red]{failed} failed[/]" if failed else ""), highlight=False)
    if failed:
        raise typer.Exit(1)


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


def initial_distance(task) -> float:
    """Distance from the achieved goal at reset to the original target (seed 0)."""
    from pggbench.env import TaskEnv, original_target

    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        return float(task.distance(first.achieved_goal, original_target(task, first)))
    finally:
        env.close()


def main() -> None:  # pragma: no cover - console entry point alias
    app(sys.argv[1:])
