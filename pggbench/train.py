"""One cell of a run: train one method on one task with one seed, epoch by epoch.

epoch = cycles x (PGG picks the goal, collect `rollouts` episodes, `batches` updates, target
update), then `test_rollouts` evaluation episodes on the original target. After every epoch the
cell writes its folder (see runs/README.md) and a checkpoint of its whole state, from which an
interrupted cell resumes and ends exactly as if it had never stopped.
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from pggbench import checkpoint, metrics
from pggbench.collector import Exploration, collect
from pggbench.config import Config, as_dict, resolve_config  # noqa: F401 (resolve_config: API)
from pggbench.ddpg import DDPG, SeedBatch, UpdateStats
from pggbench.env import TaskEnv, original_target
from pggbench.goals import GoalContext, Pursued
from pggbench.methods import make_strategy, resolve, settings_dict
from pggbench.replay import Batch, Episode, ReplayBuffer
from pggbench.rundir import cpu_name, gpu_name, split_settings, write_csv, write_json
from pggbench.task import Task, TaskError

# Evaluation simulates one episode where all of them are the same (Cell.evaluate); False runs
# every episode, the numbers unchanged (tests/test_train.py compares the two).
EVAL_SHORTCUT = True


# Settings added after runs were written, each with the value that is what the code did before
# the setting existed: a checkpoint without one reads as that (Cell.load_state_dict).
SINCE_DEFAULTS = {
    "goal_sign": "achieved",
    "buffer_replacement": "oldest",
    "eval_before_training": False,
    "goal_normalizer": "training",
}


def goal_sign_problem(task: Task, config: Config) -> str | None:
    """Why config's goal_sign does not fit task (one line), or None."""
    if config.goal_sign != "target":
        return None
    if task.goal.kind == "orientation" and task.single_goal:
        return None
    has = "a position goal" if task.goal.kind != "orientation" else "no fixed target"
    return (
        f"goal_sign 'target' is for a task with an orientation goal and one fixed target; "
        f"task {task.name} has {has} (valid for it: goal_sign 'achieved')"
    )


def make_agent(env: TaskEnv, config: Config, target: np.ndarray | None = None) -> DDPG:
    """A DDPG learner sized for env, with config's hyperparameters. With goal_sign = "target",
    it is given the task's target (required then), whose side of q and -q every orientation
    goal takes."""
    reference = None
    if config.goal_sign == "target":
        problem = goal_sign_problem(env.task, config)
        if problem is not None:
            raise TaskError(problem)
        if target is None:
            raise ValueError("goal_sign 'target': make_agent needs the task's target")
        reference = np.asarray(target, dtype=np.float64)
    return DDPG(
        env.observation_dim,
        env.goal_dim,
        env.action_dim,
        env.action_max,
        config.hidden,
        config.lr_actor,
        config.lr_critic,
        config.gamma,
        config.polyak,
        config.action_l2,
        config.clip_obs,
        config.norm_eps,
        config.norm_clip,
        config.device,
        config.precision,
        reference,
    )


class Cell:
    """Everything one (task, method, seed) cell trains with; run_epoch() advances it one epoch.

    Making one seeds the process (Python's, numpy's and torch's global generators, deterministic
    torch) and draws its networks from torch's generator; after that a cell draws only from its
    own generators, so several cells made one after another can share a process (train_cells).
    """

    def __init__(
        self,
        task: Task,
        method_name: str,
        seed: int,
        config: Config,
        method_settings: dict | None = None,
    ):
        self.task, self.method_name, self.seed, self.config = task, method_name, seed, config
        self.method = resolve(method_name)
        # the method's own settings, every one (a value not given is its default)
        self.method_settings = settings_dict(self.method, method_settings)
        problem = goal_sign_problem(task, config)
        if problem is not None:  # before any env is made
            raise TaskError(problem)
        if self.method.needs_target and not task.single_goal:
            raise TaskError(
                f"{self.method.label} needs a single fixed target; task {task.name} "
                "samples its goals"
            )
        seed_process(seed, config)
        self.rng = np.random.default_rng(seed)
        env_seeds = np.random.SeedSequence(seed).generate_state(2 * config.rollouts)
        self.train_envs = [TaskEnv(task, int(s)) for s in env_seeds[: config.rollouts]]
        self.test_envs = [TaskEnv(task, int(s)) for s in env_seeds[config.rollouts :]]
        spec = self.train_envs[0]
        self.start = spec.reset()  # the fixed start (a multi-goal task: the first one)
        self.target = original_target(task, self.start)
        self.strategy = make_strategy(self.method, task, config, self.method_settings)
        self.agent = make_agent(spec, config, self.target)
        self.buffer = ReplayBuffer(
            task,
            spec.observation_dim,
            spec.goal_dim,
            spec.action_dim,
            config.buffer_size,
            self.target,
            config.buffer_replacement,
        )
        self.exploration = Exploration(config.noise_eps, config.random_eps)
        self.threads = (
            ThreadPoolExecutor(config.env_threads, thread_name_prefix="env")
            if config.env_threads > 1
            else None
        )
        self.future_p = config.future_p if self.method.her else 0.0
        self.epoch = self.env_steps = self.updates = 0
        self.wall_time_s = 0.0  # training time before this process (resumed cells)
        self.metrics: list[dict] = []
        self.eval_rows: list[dict] = []
        self.eval_paths: list[dict] = []
        self.cycle_rows: list[dict] = []
        # where its epochs were computed: from_epoch, cpu, torch_cpu, device (config.json)
        self.trained_on: list[dict] = []
        # (file in replay/, first and end stored-episode index) of the checkpointed episodes
        self.replay_chunks: list[tuple[str, int, int]] = []
        self.losses: list[tuple] = []
        self.her_distance: float | None = None
        # Python's and torch's generators drew the networks above and draw nothing after, so
        # their state now is the cell's for good: kept here, it stays the cell's when other
        # cells share the process (a seed batch)
        self.process_rng = (random.getstate(), torch.get_rng_state())

    @property
    def T(self) -> int:
        return self.task.env.episode_length

    # -- one cycle, top to bottom: choose the goal, collect, store, update ----------------------

    def run_cycle(self, cycle: int) -> dict:
        pursued, episodes = self.gather()
        self.learn(cycle)
        return self.cycle_row(cycle, pursued, episodes)

    def gather(self) -> tuple[Pursued | None, list[Episode]]:
        """The cycle's data: its goals chosen, its episodes collected and stored."""
        self.losses, self.her_distance = [], None  # the cycle's updates fill them
        pursued = self.choose_goals()
        goals = list(pursued.goals) if pursued is not None else [self.target] * len(self.train_envs)
        episodes = collect(
            self.train_envs, self.agent, goals, self.T, self.rng, self.exploration, self.threads
        )
        if self.strategy is not None:
            self.strategy.observe(episodes, pursued)
        self.store(episodes)
        return pursued, episodes

    def cycle_row(self, cycle: int, pursued: Pursued | None, episodes: list[Episode]) -> dict:
        goal = pursued.goals[0] if pursued is not None else self.target
        return metrics.cycle_row(
            self.task,
            self.target,
            self.epoch + 1,
            cycle,
            self.env_steps,
            goal,
            episodes,
            self.losses,
            self.her_distance,
        )

    def choose_goals(self) -> Pursued | None:
        """The goals this cycle's episodes pursue: the method's strategy's (PGG, HGG, MEGA, a
        plug-in's), or None: the original target (for multi-goal tasks, the goal each env
        samples)."""
        if self.strategy is None:
            return None
        return self.strategy.choose(
            GoalContext(
                self.task,
                self.target,
                self.buffer,
                self.agent,
                self.start,
                len(self.train_envs),
                self.config,
                self.rng,
            )
        )

    def store(self, episodes: list[Episode]) -> None:
        """Into the replay buffer; the normalisers see the new episodes' observations and the
        goals training will see for them (relabelled ones included), as baselines does, or
        with goal_normalizer "desired" the goals the episodes pursued, T times each (the
        authors' _update_normalizer samples its transitions without relabelling)."""
        slots = np.array([self.buffer.add(episode, self.rng) for episode in episodes])
        self.env_steps += self.T * len(episodes)
        clip = self.config.clip_obs
        observations = np.concatenate([e.observations for e in episodes])
        self.agent.obs_normalizer.update(np.clip(observations, -clip, clip))
        if self.config.goal_normalizer == "desired":
            goals = np.repeat(np.stack([e.desired_goal for e in episodes]), self.T, axis=0)
        else:
            goals = self.buffer.sample(len(episodes) * self.T, self.rng, self.future_p, slots).goals
        self.agent.goal_normalizer.update(self.agent.goal_view(goals))

    def learn(self, cycle: int) -> None:
        """The cycle's updates, then the target networks'."""
        for b in range(self.config.batches):
            batch = self.sample_batch()
            self.record_update(cycle, b, batch, self.agent.update(batch))
        self.agent.update_targets()

    def sample_batch(self) -> Batch:
        return self.buffer.sample(self.config.batch_size, self.rng, self.future_p)

    def record_update(self, cycle: int, b: int, batch: Batch, stats: UpdateStats) -> None:
        """Keep update b's losses for the cycle's row, and for the first one the mean distance
        to the target of its relabelled goals (HER)."""
        for name, loss in (("critic", stats.critic_loss), ("actor", stats.actor_loss)):
            if not np.isfinite(loss):  # a NaN anywhere in the update's forward passes ends here
                raise FloatingPointError(
                    f"{name} loss is {loss} at epoch {self.epoch + 1}, "
                    f"cycle {cycle}: training stopped"
                )
        self.losses.append((stats.critic_loss, stats.actor_loss, stats.mean_q))
        if b == 0 and self.target is not None and batch.relabelled.any():
            self.her_distance = float(
                self.task.distance(batch.goals[batch.relabelled], self.target).mean()
            )
        self.updates += 1

    # -- one epoch: its cycles, then the evaluation ---------------------------------------------

    def run_epoch(self) -> dict:
        started = time.perf_counter()
        cycles = [self.run_cycle(c) for c in range(self.config.cycles)]
        episodes = self.end_cycles(cycles)
        return self.end_epoch(cycles, episodes, time.perf_counter() - started)

    def end_cycles(self, cycles: list[dict]) -> list[Episode]:
        """The epoch's cycle rows kept, then its evaluation episodes."""
        self.cycle_rows += cycles
        self.epoch += 1
        return self.evaluate()

    def end_epoch(self, cycles: list[dict], episodes: list[Episode], seconds: float) -> dict:
        """The epoch's evaluation rows and metrics row, with `seconds` of training wall time."""
        evaluation = metrics.eval_rows(self.task, self.epoch, episodes)
        self.eval_rows += evaluation
        self.eval_paths += metrics.path_rows(self.epoch, episodes[0])  # one path an epoch
        self.wall_time_s += seconds
        row = metrics.epoch_row(
            self.task,
            self.epoch,
            self.env_steps,
            self.updates,
            self.wall_time_s,
            evaluation,
            episodes,
            cycles,
            self.strategy is not None,
        )
        self.metrics.append(row)
        return row

    def evaluate_untrained(self) -> dict:
        """Epoch 0: the evaluation before the first cycle, as the authors' loop makes it
        (eval_before_training); its metrics row has no cycles, updates or env steps."""
        started = time.perf_counter()
        return self.end_epoch([], self.evaluate(), time.perf_counter() - started)

    @property
    def wants_untrained_evaluation(self) -> bool:
        return self.config.eval_before_training and self.epoch == 0 and not self.metrics

    def evaluate(self) -> list[Episode]:
        """test_rollouts deterministic episodes pursuing the original target, in batches of
        the test envs (the last batch smaller when rollouts does not divide test_rollouts).

        With one target and a fixed start (TaskEnv.fixed_start) every batch of a size is the
        same batch, and within a batch every env's episode is the first env's: so one episode
        is simulated per batch size (one, or two with a smaller last batch) and counted as many
        times as it occurs (runs/README.md, under eval_episodes.csv). The envs are still reset
        as often as before, so their random streams end where they did, and the actor still
        sees whole batches.
        """
        replicas = (
            EVAL_SHORTCUT
            and self.target is not None
            and all(env.fixed_start for env in self.test_envs)
        )
        episodes: list[Episode] = []
        simulated: dict[int, list[Episode]] = {}  # batch size -> that batch's episodes
        while len(episodes) < self.config.test_rollouts:
            envs = self.test_envs[: self.config.test_rollouts - len(episodes)]
            if len(envs) in simulated:
                batch = simulated[len(envs)]
                for env in envs:
                    if not np.array_equal(env.reset().observation, batch[0].observations[0]):
                        raise RuntimeError(
                            f"task {self.task.name}: a test env's reset left its "
                            "fixed start; TaskEnv.fixed_start is wrong for it"
                        )
            else:
                batch = collect(
                    envs,
                    self.agent,
                    [self.target] * len(envs),
                    self.T,
                    self.rng,
                    exploration=None,
                    threads=self.threads,
                    replicas=replicas,
                )
                if replicas:
                    simulated[len(envs)] = batch
            episodes += batch
        return episodes

    # -- files and state ------------------------------------------------------------------------

    def write_files(self, cell_dir: Path) -> None:
        write_csv(cell_dir / "cycles.csv", self.cycle_rows)
        write_csv(cell_dir / "eval_episodes.csv", self.eval_rows)
        write_csv(cell_dir / "eval_paths.csv", self.eval_paths)
        write_csv(cell_dir / "metrics.csv", self.metrics)

    def describe(self) -> dict:
        return {
            "task": self.task.name,
            "method": self.method_name,
            "method_label": self.method.label,
            "seed": self.seed,
            "target": None if self.target is None else self.target.tolist(),
            "config": as_dict(self.config),
            "method_settings": self.method_settings,
            "task_spec": self.task.model_dump(mode="json"),
        }

    def state_dict(self, format: int) -> dict:
        """Everything but the replay buffer's episodes (pggbench.checkpoint keeps those)."""
        return {
            "format": format,
            "describe": self.describe(),
            "counters": (self.epoch, self.env_steps, self.updates, self.wall_time_s),
            "rows": (self.metrics, self.eval_rows, self.eval_paths, self.cycle_rows),
            "agent": self.agent.state_dict(),
            "replay": {
                "n_stored": self.buffer.n_stored,
                "chunks": list(self.replay_chunks),
                # which episode each slot holds: a ring's follow from n_stored
                **(
                    {"stored_index": torch.from_numpy(self.buffer.stored_index.copy())}
                    if self.buffer.replacement == "random"
                    else {}
                ),
            },
            "rng": (self.rng.bit_generator.state, *self.process_rng),
            "envs": [env.state_dict() for env in self.train_envs + self.test_envs],
            "strategy": self.strategy.state_dict() if self.strategy is not None else {},
            "trained_on": self.trained_on,
        }

    def load_state_dict(self, state: dict, replay_chunks: list[dict]) -> None:
        def comparable(description: dict) -> dict:  # a resumed cell may train more epochs
            # a setting added since the checkpoint was written, whose default is what the
            # code did before it existed, reads as that default; PGG's settings of a checkpoint
            # from before methods had their own are its method's
            training, old = split_settings(description["config"], description["method"])
            config = {**SINCE_DEFAULTS, **training, "epochs": None}
            own = settings_dict(self.method, description.get("method_settings", old))
            spec = {"method": {}, **description["task_spec"]}  # task files' [method.NAME]
            return {**description, "config": config, "method_settings": own, "task_spec": spec}

        if comparable(state["describe"]) != comparable(self.describe()):
            raise checkpoint.CheckpointError("the checkpoint belongs to another cell or config")
        self.epoch, self.env_steps, self.updates, self.wall_time_s = state["counters"]
        self.metrics, self.eval_rows, self.eval_paths, self.cycle_rows = state["rows"]
        # rows of a run of format 1 (runs/README.md) take format 2's column name, in place
        self.metrics = [
            {
                ("pursued_goal_distance" if k == "pgg_goal_distance" else k): v
                for k, v in row.items()
            }
            for row in self.metrics
        ]
        self.agent.load_state_dict(state["agent"])
        self.replay_chunks = [tuple(c) for c in state["replay"]["chunks"]]
        stored_index = state["replay"].get("stored_index")
        self.buffer.restore(
            replay_chunks,
            state["replay"]["n_stored"],
            None if stored_index is None else stored_index.numpy(),
        )
        self.rng.bit_generator.state, python_state, torch_state = state["rng"]
        random.setstate(python_state)
        torch.set_rng_state(torch_state)
        self.process_rng = (python_state, torch_state)
        # a checkpoint from before cells recorded their machine
        self.trained_on = list(
            state.get("trained_on")
            or [{"from_epoch": 1, "cpu": None, "torch_cpu": None, "device": None}]
        )
        for env, env_state in zip(self.train_envs + self.test_envs, state["envs"]):
            env.load_state_dict(env_state)
        if self.strategy is not None:
            self.strategy.load_state_dict(state.get("strategy", {}))

    def note_machine(self) -> None:
        """Add this machine to trained_on when the next epoch is the first computed on it:
        the same cell gives other floating-point numbers on another CPU or GPU, so a cell
        resumed elsewhere says from which epoch on."""
        here = {
            "cpu": cpu_name(),
            "torch_cpu": torch.backends.cpu.get_cpu_capability(),
            "device": gpu_name(self.config.device) or "cpu",
        }
        last = self.trained_on[-1] if self.trained_on else None
        if self.epoch < self.config.epochs and (
            last is None or {k: last.get(k) for k in here} != here
        ):
            self.trained_on.append({"from_epoch": self.epoch + 1, **here})

    def close(self) -> None:
        if self.threads is not None:
            self.threads.shutdown()
        for env in self.train_envs + self.test_envs:
            env.close()


def seed_process(seed: int, config: Config) -> None:
    """The process-wide state a cell's numbers depend on: torch's threads and deterministic
    algorithms, and the seeds of Python's, numpy's and torch's global generators."""
    torch.set_num_threads(config.torch_threads)
    if config.device.startswith("cuda"):
        # deterministic cuBLAS needs a fixed workspace, set before its first handle exists;
        # without it use_deterministic_algorithms makes the first matmul raise
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True)
    random.seed(seed)
    torch.manual_seed(seed)


def _open(cell: Cell, cell_dir: Path) -> None:
    """cell_dir made, and the cell resumed from its checkpoint there if it has one."""
    cell_dir.mkdir(parents=True, exist_ok=True)
    if checkpoint.exists(cell_dir):
        checkpoint.load(cell, cell_dir)
        cell.write_files(cell_dir)  # the files may be one epoch behind the checkpoint
    cell.note_machine()
    # rewritten on a resume too: --epochs N extends the cell, and config.json says so, and
    # where each of its stretches of epochs was computed
    write_json(cell_dir / "config.json", {**cell.describe(), "trained_on": cell.trained_on})


def _close_epoch(
    cell: Cell, cell_dir: Path, row: dict, on_epoch: Callable[[dict], None] | None
) -> None:
    checkpoint.save(cell, cell_dir)
    cell.write_files(cell_dir)
    if on_epoch is not None:
        on_epoch(row)


def train_cell(
    task: Task,
    method_name: str,
    seed: int,
    config: Config,
    cell_dir: Path,
    on_epoch: Callable[[dict], None] | None = None,
    keep_checkpoint: bool = True,
    method_settings: dict | None = None,
) -> list[dict]:
    """Train one cell into cell_dir, resuming from its checkpoint if it has one.

    Returns the metrics rows. The files are rewritten after every epoch; the checkpoint is kept
    at the end when keep_checkpoint (so a later --epochs can extend the cell), else removed.
    method_settings: the method's own (methods.resolve_settings); a value not given is its
    default.
    """
    cell = Cell(task, method_name, seed, config, method_settings)
    try:
        _open(cell, cell_dir)
        if cell.wants_untrained_evaluation:
            _close_epoch(cell, cell_dir, cell.evaluate_untrained(), on_epoch)
        while cell.epoch < config.epochs:
            _close_epoch(cell, cell_dir, cell.run_epoch(), on_epoch)
        if not keep_checkpoint:
            checkpoint.remove(cell_dir)
        return cell.metrics
    finally:
        cell.close()


class Diverged(FloatingPointError):
    """Cells of a seed batch whose critic or actor loss went non-finite in one update:
    `errors`, each one's FloatingPointError by its index in the batch."""

    def __init__(self, errors: dict[int, FloatingPointError]):
        super().__init__("; ".join(str(err) for err in errors.values()))
        self.errors = errors


def run_cycle_together(cells: list[Cell], learner: SeedBatch, cycle: int) -> list[dict]:
    """Cell.run_cycle for a seed batch: each cell gathers its data, then update b of every cell
    is one learner.update over the cells' own batches. Returns each cell's cycle row; raises
    Diverged naming every cell whose update went non-finite."""
    gathered = [cell.gather() for cell in cells]
    for b in range(cells[0].config.batches):
        batches = [cell.sample_batch() for cell in cells]
        errors: dict[int, FloatingPointError] = {}
        for i, (cell, batch, stats) in enumerate(zip(cells, batches, learner.update(batches))):
            try:
                cell.record_update(cycle, b, batch, stats)
            except FloatingPointError as err:
                errors[i] = err
        if errors:
            raise Diverged(errors)
    learner.update_targets()
    return [
        cell.cycle_row(cycle, pursued, episodes)
        for cell, (pursued, episodes) in zip(cells, gathered)
    ]


def train_cells(
    task: Task,
    method_name: str,
    seeds: list[int],
    config: Config,
    cell_dirs: list[Path],
    on_epoch: Callable[[int, dict], None] | None = None,
    keep_checkpoint: bool = True,
    method_settings: dict | None = None,
) -> dict[int, FloatingPointError]:
    """Train several seeds of one (task, method) in this process, their updates batched (a
    seed batch, issue 18): in each cycle every cell collects and stores on its own, then
    update b of every cell is one SeedBatch.update over the cells' own batches.

    Each cell keeps its own envs, replay, normalisers and generators, and its folder and
    checkpoint are an unbatched cell's, with the same numbers (tests/test_seed_batch.py).
    Cells resumed at different epochs train in batches of the cells at one epoch, the ones
    furthest behind first, until each batch has caught up with the next. Each cell's
    wall_time_s counts its batch's time. on_epoch(i, row) follows cell i's every epoch.

    A cell whose critic loss goes non-finite fails alone: the others go back to their last
    checkpoints (the end of the epoch before) and train that epoch again without it, to the
    same numbers. Returns the failed cells' errors by index.
    """
    cells: dict[int, Cell] = {}
    failed: dict[int, FloatingPointError] = {}

    def open_cell(i: int) -> None:
        cells[i] = Cell(task, method_name, seeds[i], config, method_settings)
        _open(cells[i], cell_dirs[i])

    try:
        for i in range(len(seeds)):
            open_cell(i)
        while behind := {i: cell.epoch for i, cell in cells.items() if cell.epoch < config.epochs}:
            low = min(behind.values())
            group = [i for i, epoch in behind.items() if epoch == low]
            until = min((epoch for epoch in behind.values() if epoch > low), default=config.epochs)
            try:
                _train_together(
                    [cells[i] for i in group],
                    [cell_dirs[i] for i in group],
                    until,
                    lambda k, row, group=group: on_epoch and on_epoch(group[k], row),
                )
            except Diverged as err:
                for k, i in enumerate(group):
                    cells.pop(i).close()
                    if k in err.errors:
                        failed[i] = err.errors[k]
                    else:
                        open_cell(i)  # back to its checkpoint
        if not keep_checkpoint:
            for i, cell_dir in enumerate(cell_dirs):
                if i not in failed:
                    checkpoint.remove(cell_dir)
        return failed
    finally:
        for cell in cells.values():
            cell.close()


def _train_together(
    cells: list[Cell], cell_dirs: list[Path], until: int, on_epoch: Callable[[int, dict], None]
) -> None:
    """Epochs of cells at one epoch, their updates batched, until they reach `until`."""
    for i, (cell, cell_dir) in enumerate(zip(cells, cell_dirs)):
        if cell.wants_untrained_evaluation:
            _close_epoch(
                cell, cell_dir, cell.evaluate_untrained(), lambda row, i=i: on_epoch(i, row)
            )
    learner = SeedBatch([cell.agent for cell in cells])
    while cells[0].epoch < until:
        started = time.perf_counter()
        # cycles[i]: cell i's cycle rows
        cycles = list(
            zip(*(run_cycle_together(cells, learner, c) for c in range(cells[0].config.cycles)))
        )
        episodes = [cell.end_cycles(list(rows)) for cell, rows in zip(cells, cycles)]
        seconds = time.perf_counter() - started
        for i, (cell, cell_dir) in enumerate(zip(cells, cell_dirs)):
            row = cell.end_epoch(list(cycles[i]), episodes[i], seconds)
            _close_epoch(cell, cell_dir, row, lambda row, i=i: on_epoch(i, row))
