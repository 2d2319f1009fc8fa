"""A run: every (task, method, seed) cell of a grid, into one run directory.

Cells run in worker processes, K at a time (the local backend), or as Ray tasks (the ray
backend). Only this driver writes run.json; each cell writes its own folder and checkpoints at
every epoch end, so a run that was killed, interrupted or had failing cells can be resumed:
finished cells are left alone and the others continue from their last checkpoint.

With the Ray backend a cell trains in its node's scratch and streams each epoch's files to
this driver, which writes them into the run directory (pggbench/ray_backend.py: no shared file
system needed), or, with files="shared", writes its folder itself at the driver's path.
"""

from __future__ import annotations

import csv
import dataclasses
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context, resource_tracker
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from pggbench.methods import MethodOption, resolve_settings
from pggbench.methods import methods as known_methods
from pggbench.rundir import (
    RUN_FORMAT,
    CellStatus,
    RunFileError,
    cell_folder,
    claim_run_dir,
    git_state,
    host,
    method_settings,
    new_run_record,
    now,
    read_run,
    split_settings,
    upgraded_config,
    write_json,
)
from pggbench.task import Task
from pggbench.train import Config, goal_sign_problem
from pggbench.worker import run_job

FINISHED = CellStatus.DONE


class RunError(ValueError):
    """A run directory that cannot be resumed: missing, corrupt, or asked to change its config."""


@dataclass
class GridPlan:
    tasks: list[Task]
    methods: list[str]
    seeds: list[int]
    configs: dict[str, Config]  # per task name, resolved
    preset: str
    # per task name, per method: the method's own settings, resolved ({} for one without)
    method_settings: dict[str, dict[str, dict]] = field(default_factory=dict)

    def cells(self) -> list[dict]:
        return [
            {
                "task": task.name,
                "method": method,
                "seed": seed,
                "status": CellStatus.PENDING,
                "folder": cell_folder(task.name, method, seed),
            }
            for task in self.tasks
            for method in self.methods
            for seed in self.seeds
        ]

    def record_config(self) -> dict:
        return {
            "preset": self.preset,
            "methods": self.methods,
            "seeds": self.seeds,
            "tasks": {name: dataclasses.asdict(c) for name, c in self.configs.items()},
            "method_settings": self.method_settings,
            "task_specs": {t.name: t.model_dump(mode="json") for t in self.tasks},
            "method_labels": {m: known_methods()[m].label for m in self.methods},
        }


@dataclass
class Backend:
    """Where cells run: `local` (worker processes) or `ray` (Ray tasks)."""

    name: str = "local"
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    address: str | None = None  # ray: None starts a local Ray instance
    cpus_per_cell: float = 1.0
    gpus_per_cell: float = 0.0
    ray_files: str = "copy"  # ray: "copy" (through Ray, node scratch) or "shared" (docs/ray.md)
    ray_scratch: str | None = None  # ray copy: the nodes' scratch root (None: Ray's temp dir)
    seed_batch: int = 1  # up to this many seeds of a (task, method) in one process or Ray task
    keep_replay: bool = True  # a done cell keeps its checkpoint and replay/ (for --epochs)


# -- the driver ---------------------------------------------------------------------------------


def new_run(plan: GridPlan, runs_dir: Path, run_id: str | None = None) -> Path:
    """Claim a new run directory and write its run.json with every cell pending. If run.json
    cannot be written (a full disk), the claimed directory is removed again: no half run."""
    run_dir = claim_run_dir(runs_dir, run_id)
    try:
        write_json(
            run_dir / "run.json", new_run_record(run_dir.name, plan.record_config(), plan.cells())
        )
    except BaseException:
        for leftover in run_dir.iterdir():  # only what this call made: temporary files
            leftover.unlink()
        run_dir.rmdir()
        raise
    return run_dir


def load_for_resume(
    run_dir: Path,
    seeds: int | None = None,
    epochs: int | None = None,
    grow: Mapping[tuple[str, str], int] | None = None,
) -> dict:
    """run.json of a run to resume, with cells for new seeds added when seeds grows, and every
    task's budget raised to `epochs` when given (finished cells then train on from their last
    checkpoint). `grow` gives single (task, method) pairs more seeds than the others: the seed
    count each should have (an adaptive suite's next stage)."""
    try:
        record = read_run(run_dir, complete=True)
        config = record["config"]
        tasks = [Task.model_validate(spec) for spec in config["task_specs"].values()]
    except RunFileError as err:
        raise RunError(str(err)) from None
    except ValidationError as err:  # a task spec that no longer validates (or was edited)
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        raise RunError(
            f"run {run_dir} has a corrupt run.json: config.task_specs: {where}: {first['msg']}"
        ) from None
    except ValueError as err:
        raise RunError(
            f"run {run_dir} has a corrupt run.json ({type(err).__name__}: {err})"
        ) from None
    record["format"] = RUN_FORMAT  # the cells rewrite their files in this format when resumed
    record["config"] = config = upgraded_config(config)  # PGG's settings of an older run
    if seeds is not None:
        first = min(config["seeds"])
        have = max(config["seeds"]) + 1 - first
        if seeds < have:
            raise RunError(
                f"run {run_dir.name} has {have} seeds ({first}..{first + have - 1}); --seeds "
                f"can add seeds (give more than {have - 1}), not remove them"
            )
        grow = {
            (t.name, m): max(seeds, grow.get((t.name, m), 0) if grow else 0)
            for t in tasks
            for m in config["methods"]
        }
    if grow:
        _grow_pairs(run_dir, record, tasks, grow)
    if epochs is not None:
        for name, task_config in config["tasks"].items():
            if epochs < task_config["epochs"]:
                raise RunError(
                    f"run {run_dir.name} trains {name} for {task_config['epochs']} "
                    f"epochs; --epochs can extend a run, not shorten it"
                )
        for cell in record["cells"]:
            # a cell trains on from its checkpoint; one that kept none (a result committed
            # without them) trains again from the start, to the same numbers: cells are
            # deterministic
            if cell["status"] == FINISHED and epochs > config["tasks"][cell["task"]]["epochs"]:
                cell["status"] = CellStatus.PENDING
        for task_config in config["tasks"].values():
            task_config["epochs"] = epochs
    return record


def _grow_pairs(
    run_dir: Path, record: dict, tasks: list[Task], grow: Mapping[tuple[str, str], int]
) -> None:
    """Add cells so that each (task, method) of `grow` has N seeds from the run's first (seeds
    S..S+N-1, S its least seed: 0 unless made with --first-seed); the run's seed list becomes
    the union of its cells' seeds (a pair may then have fewer seeds than another)."""
    config = record["config"]
    first = min(config["seeds"])
    by_name = {task.name: task for task in tasks}
    for (task, method), count in grow.items():
        if task not in by_name or method not in config["methods"]:
            raise RunError(
                f"run {run_dir.name} has no cells of task {task} and method {method}; it has "
                f"tasks {', '.join(by_name)} and methods {', '.join(config['methods'])}"
            )
        have = {c["seed"] for c in record["cells"] if (c["task"], c["method"]) == (task, method)}
        new_seeds = [s for s in range(first, first + count) if s not in have]
        plan = GridPlan([by_name[task]], [method], new_seeds, {}, config["preset"])
        record["cells"] += plan.cells()
    config["seeds"] = sorted({c["seed"] for c in record["cells"]})


def job_for(run_dir: Path, record: dict, cell: dict) -> dict:
    config = record["config"]
    return {
        "task_spec": config["task_specs"][cell["task"]],
        "method": cell["method"],
        "seed": cell["seed"],
        "config": split_settings(config["tasks"][cell["task"]], cell["method"])[0],
        "method_settings": method_settings(config, cell["task"], cell["method"]),
        # absolute: a Ray worker's working folder is its node's, not the driver's
        "cell_dir": str((run_dir / cell["folder"]).absolute()),
        "driver_pid": os.getpid(),
        "run_id": run_dir.absolute().name,
        "folder": cell["folder"],
        # this run, whatever its folder is called, and this driver's session of it
        "run_key": f"{record.get('id')}@{record.get('created')}@{run_dir.absolute()}",
        "session": f"{os.getpid()}@{record['segments'][-1]['started']}"
        if record.get("segments")
        else str(os.getpid()),
        "attempt": f"{os.getpid()}-{time.time_ns()}",
    }


def run_cells(
    run_dir: Path,
    backend: Backend,
    on_event: Callable[[str, dict], None] | None = None,
    poll_s: float = 0.5,
) -> dict:
    """Run every unfinished cell of run_dir; returns the final run record.

    on_event(kind, cell) is called with kind "start", "epoch" (cell["latest"] holds the newest
    metrics row) and "end". KeyboardInterrupt marks the running cells interrupted and re-raises.
    """
    record = read_run(run_dir, complete=True)
    todo = [c for c in record["cells"] if c["status"] != FINISHED]

    def save() -> None:
        write_json(run_dir / "run.json", record)

    def emit(kind: str, cell: dict) -> None:
        if on_event is not None:
            on_event(kind, cell)

    for cell in todo:
        cell["status"] = CellStatus.PENDING
        for key in ("error", "traceback", "started", "finished"):
            cell.pop(key, None)
    # every training session of the run, with the code it ran (a resumed run may mix commits)
    record.setdefault("segments", []).append(
        {
            "started": now(),
            "git": git_state(),
            "host": host(),
            "command": sys.argv[:],
            "cells": [c["folder"] for c in todo],
        }
    )
    save()
    submit, cancel = _start_backend(backend)
    running: dict[Future, list[dict]] = {}  # each job's cells: one, or a seed batch's
    attempts: dict[int, str] = {}
    try:
        for group in seed_batches(todo, backend.seed_batch):
            jobs = [
                {**job_for(run_dir, record, cell), "keep_checkpoint": backend.keep_replay}
                for cell in group
            ]
            for cell, job in zip(group, jobs):
                attempts[id(cell)] = job["attempt"]
            running[submit(jobs)] = group
        seen_epochs: dict[int, int] = {}
        while running:
            done, _ = wait(list(running), timeout=poll_s, return_when=FIRST_COMPLETED)
            for cell in (cell for group in running.values() for cell in group):
                folder = run_dir / cell["folder"]
                if cell["status"] == CellStatus.PENDING and _started(folder, attempts[id(cell)]):
                    cell.update(status=CellStatus.RUNNING, started=now())
                    save()
                    emit("start", cell)
                if cell["status"] == CellStatus.RUNNING:
                    latest = latest_metrics(folder / "metrics.csv")
                    if latest is not None and latest["epoch"] != seen_epochs.get(id(cell)):
                        seen_epochs[id(cell)] = latest["epoch"]
                        cell["latest"] = latest
                        emit("epoch", cell)
            for future in done:
                group = running.pop(future)
                try:
                    result = future.result()
                except Exception as err:  # noqa: BLE001 - e.g. a worker process killed by the OS
                    result = {
                        "status": CellStatus.FAILED,
                        "error": f"{type(err).__name__}: {err}",
                        "traceback": traceback.format_exc(),
                    }
                for k, cell in enumerate(group):
                    if cell["status"] == CellStatus.PENDING:
                        emit("start", cell)
                    own = result["cells"][k] if "cells" in result else result
                    cell.update(status=own["status"], finished=now())
                    if own["status"] != FINISHED:
                        cell.update(error=own["error"], traceback=own["traceback"])
                    cell["latest"] = latest_metrics(run_dir / cell["folder"] / "metrics.csv")
                    ended = dict(cell)
                    cell.pop("latest", None)  # progress only: not part of run.json
                    save()
                    emit("end", ended)
    except BaseException:
        for child in multiprocessing.active_children():  # the workers: they ignore SIGINT
            child.terminate()
        cancel(list(running))
        for cell in (cell for group in running.values() for cell in group):
            if cell["status"] == CellStatus.RUNNING:
                cell["status"] = CellStatus.INTERRUPTED
            cell.pop("latest", None)
        save()
        raise
    finally:
        cancel([])
    return record


def seed_batches(cells: list[dict], size: int) -> list[list[dict]]:
    """The cells as jobs: one each, in the cells' order, or with size > 1 up to `size` seeds of
    one (task, method) together (a seed batch), the pairs in the order they first appear."""
    if size <= 1:
        return [[cell] for cell in cells]
    by_pair: dict[tuple[str, str], list[dict]] = {}
    for cell in cells:
        by_pair.setdefault((cell["task"], cell["method"]), []).append(cell)
    return [group[i : i + size] for group in by_pair.values() for i in range(0, len(group), size)]


def _started(folder: Path, attempt: str) -> bool:
    """Whether the worker of this attempt has begun the cell (queued cells have not)."""
    try:
        return f"started {attempt}" in (folder / "log.txt").read_text()
    except FileNotFoundError:
        return False


def latest_metrics(path: Path) -> dict | None:
    """The newest metrics row of a cell (None before its first epoch), read without pandas
    (cheap: the driver polls it twice a second). A damaged file is a RunFileError naming it."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as err:
        raise RunFileError(f"{path}: cannot be read ({err})") from None
    if len(lines) < 2:
        return None
    header, last = next(csv.reader([lines[0]])), next(csv.reader([lines[-1]]))
    if len(last) != len(header):
        raise RunFileError(
            f"{path}: its last row has {len(last)} fields, the header "
            f"{len(header)} (a truncated or edited file)"
        )
    row: dict = dict(zip(header, last))
    try:
        for key in ("epoch", "env_steps", "updates"):
            row[key] = int(row[key])
        for key in ("final_distance", "success_rate", "wall_time_s"):
            row[key] = float(row[key])
    except KeyError as err:
        raise RunFileError(f"{path}: column {err} is missing") from None
    except ValueError as err:
        raise RunFileError(f"{path}: its last row is not numbers ({err})") from None
    return row


def _start_backend(backend: Backend):
    """(submit(jobs) -> Future, cancel(futures)) for the chosen backend; a job is one cell's,
    or a seed batch's cells'."""
    if backend.name == "local":
        # Workers never see SIGINT: Ctrl-C reaches the driver, which stops them, and no worker
        # prints a KeyboardInterrupt trace. The pool starts its processes in submit, so SIGINT
        # is blocked there (a blocked signal stays blocked across the exec that spawns a
        # worker), and each worker ignores it once it runs Python (the initializer). The mask
        # is the calling thread's alone: a Ctrl-C of that moment goes to another thread of the
        # driver (rich's refresh thread), so the driver's handler must not be SIG_IGN then,
        # which would drop it. It is one that notes it, and the Ctrl-C is raised again once
        # submit is done.
        pool = ProcessPoolExecutor(
            backend.workers,
            mp_context=get_context("spawn"),
            initializer=signal.signal,
            initargs=(signal.SIGINT, signal.SIG_IGN),
        )

        def submit(jobs: list[dict]) -> Future:
            if not hasattr(signal, "pthread_sigmask"):  # not a POSIX system
                return pool.submit(run_job, jobs)
            # multiprocessing's resource tracker unblocks SIGINT after starting itself: started
            # (again, if it died) before the block, not inside it
            resource_tracker.ensure_running()
            before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            main = threading.current_thread() is threading.main_thread()
            caught: list[int] = []
            handler = signal.signal(signal.SIGINT, lambda n, _: caught.append(n)) if main else None
            try:
                return pool.submit(run_job, jobs)
            finally:
                if main:
                    signal.signal(signal.SIGINT, handler)
                signal.pthread_sigmask(signal.SIG_SETMASK, before)
                if caught:  # the Ctrl-C of that moment, to the handler the driver has
                    signal.raise_signal(signal.SIGINT)

        def cancel(futures: list[Future]) -> None:
            for f in futures:
                f.cancel()
            pool.shutdown(wait=True, cancel_futures=True)

        return submit, cancel
    if backend.name == "ray":
        from pggbench import ray_backend

        return ray_backend.start(
            backend.cpus_per_cell, backend.gpus_per_cell, backend.ray_files, backend.ray_scratch
        )
    raise ValueError(f"unknown backend '{backend.name}'; valid backends: local, ray")


def connect_ray(address: str | None, timeout_s: float = 5.0) -> None:
    """Connect to a Ray cluster (or start a local one); ConnectionError if it does not answer
    or will not take this machine's auth token (Ray 2.61 clusters require one: docs/ray.md)."""
    import ray

    if address is not None:
        host, _, port = address.rpartition(":")
        if not port.isdigit():
            raise ValueError(f"'{address}' is not host:port")
        _check_reachable(host or "127.0.0.1", int(port), timeout_s)
    if ray.is_initialized():  # connected before (a test, a notebook): connect to this one
        ray.shutdown()
    try:
        ray.init(
            address=address, include_dashboard=False, log_to_driver=False, configure_logging=False
        )
    except getattr(ray.exceptions, "AuthenticationError", ()) as err:  # a ConnectionError
        # Where Ray looks for the token, first hit wins (its AuthenticationTokenLoader).
        path = os.environ.get("RAY_AUTH_TOKEN_PATH")
        source = (
            "RAY_AUTH_TOKEN"
            if os.environ.get("RAY_AUTH_TOKEN")
            else f"RAY_AUTH_TOKEN_PATH={path}"
            if path
            else "~/.ray/auth_token"
            if os.path.exists(os.path.expanduser("~/.ray/auth_token"))
            else None
        )
        found = (
            "(RAY_AUTH_MODE=disabled here: no token sent)"
            if os.environ.get("RAY_AUTH_MODE") == "disabled"
            else f"with the token from {source}"
            if source
            else "(no token found here)"
        )
        raise ConnectionError(
            f"Ray token authentication failed {found}: give pggbench the cluster's token "
            "(`ray get-auth-token` on its head node) in RAY_AUTH_TOKEN, in the file "
            "RAY_AUTH_TOKEN_PATH names, or in ~/.ray/auth_token (docs/ray.md). "
            f"Ray says: {' '.join(str(err).split())}"
        ) from err


def _check_reachable(host: str, port: int, timeout_s: float) -> None:
    """Fail fast: ray.init on a dead address can hang for minutes before it gives up."""
    import socket

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=2.0):
                return
        except OSError as err:
            if time.monotonic() > deadline:
                raise ConnectionError(f"no Ray cluster answers at {host}:{port} ({err})") from None
            time.sleep(0.5)


def estimate_cell_seconds(task: Task, config: Config) -> float:
    """Seconds one cell of this task and config should take, from its parts timed here,
    without training a cell: one env's steps (an episode of random actions), the actor on a
    batch of `rollouts` observations, and learner updates on a batch of made-up transitions.
    An epoch is cycles x (rollouts x T env steps + T actor calls + batches updates), then the
    evaluation: one episode where every test episode is the same (TaskEnv.fixed_start and one
    target), else test_rollouts of them. Replay sampling and checkpoints are not counted.
    The parts run on the cell's torch threads (config.torch_threads), as a cell does: torch's
    default, a thread a core, made an update on a busy 2-core machine 100x slower than a
    cell's, and the plan's estimate with it."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    try:
        return _estimate_cell_seconds(task, config)
    finally:
        torch.set_num_threads(threads)


def _estimate_cell_seconds(task: Task, config: Config) -> float:
    from pggbench.env import TaskEnv, original_target
    from pggbench.replay import Batch
    from pggbench.train import make_agent

    T = task.env.episode_length
    rng = np.random.default_rng(0)
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        target = original_target(task, first)
        actions = rng.uniform(-env.action_max, env.action_max, (T, env.action_dim))
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        step_s = (time.perf_counter() - start) / T
        fixed = env.fixed_start and target is not None
        agent = make_agent(env, config, target)
    finally:
        env.close()
    goal = target if target is not None else first.env_goal
    act = agent.policy(np.repeat(goal[None], config.rollouts, axis=0))
    observations = np.repeat(first.observation[None], config.rollouts, axis=0)
    act(observations)  # warm up
    start = time.perf_counter()
    for _ in range(10):
        act(observations)
    act_s = (time.perf_counter() - start) / 10
    n = config.batch_size
    batch = Batch(
        rng.normal(size=(n, env.observation_dim)).astype(np.float32),
        rng.uniform(-1, 1, (n, env.action_dim)).astype(np.float32),
        -np.ones(n, np.float32),
        rng.normal(size=(n, env.observation_dim)).astype(np.float32),
        np.repeat(goal[None], n, axis=0),
        np.zeros(n, bool),
    )
    updates = 3 if config.batches else 0
    if updates:
        agent.update(batch)  # warm up
    start = time.perf_counter()
    for _ in range(updates):
        agent.update(batch)
    update_s = (time.perf_counter() - start) / max(updates, 1)
    cycle_s = config.rollouts * T * step_s + T * act_s + config.batches * update_s
    evaluation_s = (1 if fixed else config.test_rollouts) * T * (step_s + act_s)
    evaluations = config.epochs + (1 if config.eval_before_training else 0)
    return config.epochs * config.cycles * cycle_s + evaluations * evaluation_s


def makespan(cell_seconds: list[float], workers: int) -> float:
    """Wall time of cells on `workers` slots, longest first onto the least loaded slot (the
    order the pool takes them in is the plan's; this is the usual estimate of it)."""
    slots = [0.0] * max(1, workers)
    for seconds in sorted(cell_seconds, reverse=True):
        slots[slots.index(min(slots))] += seconds
    return max(slots)


# -- planning a new run -------------------------------------------------------------------------


class PlanError(ValueError):
    """A run's flags that do not make a plan: unknown method, a task twice, PGG on a multi-goal
    task."""


DEFAULT_TASK = "hand-egg-rotate-fixed-easy"  # the paper's Easy, as the authors' code has it


def default_preset(tasks: list) -> str:
    """The preset a run takes when none is named: the authors' budget where every task has
    one (their tasks), else the reference epoch ('paper') every task file has."""
    return "authors" if all("authors" in t.presets for t in tasks) else "paper"


def plan_run(
    task_names: list[str],
    methods: list[str],
    seeds: int,
    preset: str | None,
    overrides: dict,
    options: Iterable[MethodOption] = (),
    first_seed: int = 0,
) -> tuple[GridPlan, dict[str, float | None]]:
    """Validate everything a new run needs before anything is written: the methods, the task
    files, every cell's config (config.Config's ranges), the methods' own settings (the task
    files' [method.NAME] tables and options, methods.method_options) and each task's env, built
    and reset once. Returns the plan and each task's initial distance to its target. Raises
    PlanError, TaskError or MethodError (each one line)."""
    from pggbench.config import resolve_config
    from pggbench.env import probe
    from pggbench.task import load_task

    registry = known_methods()  # MethodError (one line) for a broken plug-in
    unknown = [m for m in methods if m not in registry]
    if not methods or unknown:
        raise PlanError(
            f"unknown method '{(unknown or [''])[0]}'; valid methods: {', '.join(registry)}"
        )
    if len(set(methods)) != len(methods):
        raise PlanError(f"--methods lists a method twice: {','.join(methods)}")
    if seeds < 1:
        raise PlanError(f"--seeds must be at least 1 (got {seeds})")
    if first_seed < 0:
        raise PlanError(f"--first-seed must be at least 0 (got {first_seed})")
    if not task_names:
        raise PlanError("--task is empty")
    tasks = [load_task(name) for name in task_names]
    if len({t.name for t in tasks}) != len(tasks):
        raise PlanError(f"--task lists a task twice: {','.join(task_names)}")
    preset = preset or default_preset(tasks)
    configs = {t.name: resolve_config(t, preset, overrides) for t in tasks}
    options = list(options)
    own_settings = {t.name: resolve_settings(t, methods, options) for t in tasks}
    for t in tasks:
        problem = goal_sign_problem(t, configs[t.name])
        if problem is not None:
            raise PlanError(f"task file {t.source}: {problem}")
        needing = [m for m in methods if registry[m].needs_target]
        if not t.single_goal and needing:
            raise PlanError(
                f"task {t.name} samples a goal per episode, so {', '.join(needing)} "
                "(which need one fixed target) do not apply; use --methods ddpg,her"
            )
    initial = {t.name: probe(t) for t in tasks}
    seed_list = list(range(first_seed, first_seed + seeds))
    plan = GridPlan(tasks, methods, seed_list, configs, preset, own_settings)
    return plan, initial
