"""What `run` (and `suite`) show and check before training: the plan with its estimate, the
replay buffers' memory, bf16 emulated on this CPU."""

from __future__ import annotations

from rich.console import Console

from pggbench import config as settings
from pggbench.cli.common import console, duration, fail


def check_memory(config: dict, todo: list[dict], backend) -> None:
    """Refuse (one line, both figures) a plan whose replay buffers, of the cells that run at
    once, need more memory than this machine has available: before the calibration, which
    builds a cell, and before anything is written."""
    from pggbench import memory
    from pggbench.env import dimensions
    from pggbench.grid import seed_batches
    from pggbench.replay import buffer_bytes
    from pggbench.task import Task, TaskError

    per_cell: dict[str, int] = {}
    for name, spec in config["task_specs"].items():
        if not any(cell["task"] == name for cell in todo):
            continue
        task = Task.model_validate(spec)
        try:
            sizes = dimensions(task)
        except TaskError:
            continue  # the plan says the env fails
        per_cell[name] = buffer_bytes(
            task.env.episode_length, *sizes, config["tasks"][name]["buffer_size"]
        )
    if not per_cell:
        return
    jobs = [
        [per_cell.get(cell["task"], 0) for cell in job]
        for job in seed_batches(todo, backend.seed_batch)
    ]
    needed, cells = memory.buffers_at_once(jobs, backend.workers)
    biggest = max(per_cell, key=per_cell.get)
    problem = memory.shortfall(
        needed, memory.available_bytes(), cells, (biggest, config["tasks"][biggest]["buffer_size"])
    )
    if problem:
        fail(problem)


def warn_emulated_bf16(config: dict, todo: list[dict]) -> None:
    """One line on stderr, before training, when a CPU cell trains in bf16 on a CPU without
    bf16 instructions (not refused: it trains, slowly)."""
    from pggbench.cpu import bf16_warning

    cells = [config["tasks"][cell["task"]] for cell in todo]
    for device in {c.get("device", "cpu") for c in cells}:
        line = bf16_warning(
            {c.get("precision") for c in cells if c.get("device", "cpu") == device}, device
        )
        if line:
            err = Console(stderr=True, soft_wrap=True, highlight=False)
            err.print("[bold yellow]warning:[/] ", end="")
            err.print(line, markup=False)


def print_plan(config: dict, todo: list[dict], backend, initial: dict) -> float:
    """The plan and an estimate of its duration from a short calibration of each task; returns
    the estimate in seconds."""
    from pggbench.env import probe
    from pggbench.grid import estimate_cell_seconds, makespan, seed_batches
    from pggbench.task import Task, TaskError

    task_seconds: dict[str, float] = {}
    for name, spec in config["task_specs"].items():
        task, c = Task.model_validate(spec), settings.Config(**config["tasks"][name])
        n = sum(1 for cell in todo if cell["task"] == name)
        if not n:
            continue
        try:
            start = initial[name] if name in initial else probe(task)
            unit = f" {task.goal.unit}" if task.goal.unit else ""
            start_text = "" if start is None else f"; initial distance {start:.3f}{unit}"
        except TaskError as err:
            start_text = f"; the env fails: {err}"
        try:
            seconds = estimate_cell_seconds(task, c)
            cost = f"about {duration(seconds)} a cell"
        except Exception as err:  # noqa: BLE001 - the cells will meet it again and report it
            seconds, cost = 0.0, f"no estimate (the calibration failed: {type(err).__name__})"
        task_seconds[name] = seconds
        methods = [
            m
            for m in config["methods"]
            if any(c["task"] == name and c["method"] == m for c in todo)
        ]
        console.print(
            f"[bold]{name}[/]: {n} cells ({', '.join(methods)} x seeds "
            f"{_seed_text(sorted({cell['seed'] for cell in todo if cell['task'] == name}))}), "
            f"preset {config['preset']}: {c.epochs} epochs x {c.cycles} cycles x {c.rollouts} "
            f"episodes of {task.env.episode_length} steps, {c.batches} updates a cycle"
            f"{start_text}; {cost}",
            highlight=False,
            soft_wrap=False,
        )
    # a job's time: its cells one after another (a seed batch's gain is not counted)
    jobs = seed_batches(todo, backend.seed_batch)
    job_seconds = [sum(task_seconds.get(cell["task"], 0.0) for cell in job) for job in jobs]
    if backend.name == "local":
        where = f"{backend.workers} worker process{'es' if backend.workers != 1 else ''}"
        if backend.seed_batch > 1:
            where += (
                f", {len(jobs)} seed batch{'es' if len(jobs) != 1 else ''} of up to "
                f"{backend.seed_batch} (estimated as their cells one after another)"
            )
        slots = backend.workers
    else:
        files = "files through Ray" if backend.ray_files == "copy" else "a shared run directory"
        where, slots = f"Ray ({backend.address or 'local'}, {files})", len(todo)
    total = makespan(job_seconds, slots)
    console.print(
        f"{len(todo)} cells on {where}: about {duration(total)} in all (from a short "
        "calibration here; cells sharing the machine's cores run slower)",
        highlight=False,
        soft_wrap=False,
    )
    return total


def _seed_text(seeds: list[int]) -> str:
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))
