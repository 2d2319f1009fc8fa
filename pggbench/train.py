"""One cell of a run: train one method on one task with one seed, epoch by epoch.

epoch = cycles x (PGG picks the goal, collect `rollouts` episodes, `batches` updates, target
update), then `test_rollouts` evaluation episodes on the original target. After every epoch the
cell writes its folder (see runs/README.md) and a checkpoint of its whole state, from which an
interrupted cell resumes and ends exactly as if it had never stopped.
"""

from __future__ import annotations

import io
import os
import pickle
import re
import random
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from pggbench import pgg
from pggbench.config import Config, as_dict, resolve_config  # noqa: F401 (resolve_config: API)
from pggbench.collector import Exploration, collect
from pggbench.ddpg import DDPG
from pggbench.env import TaskEnv, original_target
from pggbench.replay import Episode, ReplayBuffer
from pggbench.rundir import replacing, write_csv, write_json
from pggbench.task import Task, TaskError


@dataclass(frozen=True)
class Method:
    her: bool
    pgg: bool
    label: str


METHODS: dict[str, Method] = {
    "ddpg": Method(her=False, pgg=False, label="DDPG"),
    "her": Method(her=True, pgg=False, label="DDPG+HER"),
    "pgg": Method(her=True, pgg=True, label="DDPG+HER+PGG"),
    "pgg-noher": Method(her=False, pgg=True, label="DDPG+PGG"),
}


def make_agent(env: TaskEnv, config: Config) -> DDPG:
    """A DDPG learner sized for env, with config's hyperparameters."""
    return DDPG(env.observation_dim, env.goal_dim, env.action_dim, env.action_max, config.hidden,
                config.lr_actor, config.lr_critic, config.gamma, config.polyak, config.action_l2,
                config.clip_obs, config.norm_eps, config.norm_clip, config.device,
                config.precision)


CHECKPOINT = "checkpoint.pt"
# what a weights-only load may build besides tensors and builtins: the numpy arrays in the
# normalisers of checkpoints written before they were stored as tensors (same format)
CHECKPOINT_GLOBALS = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,
                      np.dtypes.Float64DType]
CHECKPOINT_FORMAT = 2  # 2: networks as flat tensors, replay episodes in replay/ chunk files
REPLAY_DIR = "replay"


class CheckpointError(ValueError):
    """A checkpoint that is not plain data, or belongs to another cell or config."""


class Cell:
    """Everything one (task, method, seed) cell trains with; run_epoch() advances it one epoch."""

    def __init__(self, task: Task, method_name: str, seed: int, config: Config):
        self.task, self.method_name, self.seed, self.config = task, method_name, seed, config
        self.method = METHODS[method_name]
        if self.method.pgg and not task.single_goal:
            raise TaskError(f"PGG needs a single fixed target; task {task.name} samples its goals")
        torch.set_num_threads(config.torch_threads)
        if config.device.startswith("cuda"):
            # deterministic cuBLAS needs a fixed workspace, set before its first handle exists;
            # without it use_deterministic_algorithms makes the first matmul raise
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)
        random.seed(seed)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        env_seeds = np.random.SeedSequence(seed).generate_state(2 * config.rollouts)
        self.train_envs = [TaskEnv(task, int(s)) for s in env_seeds[: config.rollouts]]
        self.test_envs = [TaskEnv(task, int(s)) for s in env_seeds[config.rollouts:]]
        spec = self.train_envs[0]
        self.target = original_target(task, spec.reset())
        self.agent = make_agent(spec, config)
        self.buffer = ReplayBuffer(task, spec.observation_dim, spec.goal_dim, spec.action_dim,
                                   config.buffer_size, self.target)
        self.exploration = Exploration(config.noise_eps, config.random_eps)
        self.threads = (ThreadPoolExecutor(config.env_threads, thread_name_prefix="env")
                        if config.env_threads > 1 else None)
        self.future_p = config.future_p if self.method.her else 0.0
        self.epoch = self.env_steps = self.updates = 0
        self.wall_time_s = 0.0  # training time before this process (resumed cells)
        self.metrics: list[dict] = []
        self.eval_rows: list[dict] = []
        self.eval_paths: list[dict] = []
        self.cycle_rows: list[dict] = []
        # (file in replay/, first and end stored-episode index) of the checkpointed episodes
        self.replay_chunks: list[tuple[str, int, int]] = []

    @property
    def T(self) -> int:
        return self.task.env.episode_length

    def run_cycle(self, cycle: int) -> dict:
        task, target, config = self.task, self.target, self.config
        choice = None
        if self.method.pgg:
            choice = pgg.choose_goal(self.buffer, target, config.pgg_distance,
                                     self.agent.goal_normalizer, config.pgg_exclude_drops)
        pursued = choice.goal if choice is not None else target
        episodes = collect(self.train_envs, self.agent, [pursued] * len(self.train_envs), self.T,
                           self.rng, self.exploration, self.threads)
        slots = np.array([self.buffer.add(episode) for episode in episodes])
        self.env_steps += self.T * len(episodes)
        self._update_normalizers(episodes, slots)

        losses, her_distance = [], None
        for b in range(config.batches):
            batch = self.buffer.sample(config.batch_size, self.rng, self.future_p)
            stats = self.agent.update(batch)
            if not np.isfinite(stats.critic_loss):
                raise FloatingPointError(f"critic loss is {stats.critic_loss} at epoch "
                                         f"{self.epoch + 1}, cycle {cycle}: training stopped")
            losses.append((stats.critic_loss, stats.actor_loss, stats.mean_q))
            if b == 0 and target is not None and batch.relabelled.any():
                her_distance = float(task.distance(batch.goals[batch.relabelled], target).mean())
            self.updates += 1
        self.agent.update_targets()

        finals = np.stack([e.achieved_goals[-1] for e in episodes])
        pursued_all = np.stack([e.desired_goal for e in episodes])
        # multi-goal tasks have no single target: measure against each episode's own goal
        reference = target if target is not None else pursued_all
        loss = np.mean(losses, axis=0) if losses else (np.nan,) * 3
        row = {
            "epoch": self.epoch + 1, "cycle": cycle, "env_steps": self.env_steps,
            "pursued_goal_distance": (float(task.distance(pursued, target))
                                      if target is not None else ""),
            "pursued_success_rate": float(np.mean(
                task.distance(finals, pursued_all) < task.goal.threshold)),
            "train_final_distance": float(np.mean(task.distance(finals, reference))),
            "train_drop_rate": float(np.mean([not e.on_palm[-1] for e in episodes])),
            "her_goal_distance": "" if her_distance is None else her_distance,
            "critic_loss": float(loss[0]), "actor_loss": float(loss[1]), "mean_q": float(loss[2]),
        }
        row.update({f"pursued_goal_{i}": float(v) for i, v in enumerate(pursued_all[0])})
        return row

    def run_epoch(self) -> dict:
        started = time.perf_counter()
        cycles = [self.run_cycle(c) for c in range(self.config.cycles)]
        self.cycle_rows += cycles
        self.epoch += 1
        episodes = self.evaluate()
        threshold = self.task.goal.threshold
        distances = []
        for i, e in enumerate(episodes):
            # the original target, or the env's own goal for multi-goal tasks
            d = float(self.task.distance(e.achieved_goals[-1], e.desired_goal))
            distances.append(d)
            row = {"epoch": self.epoch, "episode": i, "final_distance": d,
                   "success": int(d < threshold), "dropped": int(not e.on_palm[-1])}
            row.update({f"final_goal_{j}": float(v) for j, v in enumerate(e.achieved_goals[-1])})
            self.eval_rows.append(row)
        for t, goal in enumerate(episodes[0].achieved_goals):  # one path an epoch, for viewing
            self.eval_paths.append({"epoch": self.epoch, "t": t,
                                    **{f"goal_{j}": float(v) for j, v in enumerate(goal)}})
        distances = np.array(distances)

        def mean_of(key: str):
            values = [r[key] for r in cycles if r[key] != ""]
            return float(np.mean(values)) if values else ""

        self.wall_time_s += time.perf_counter() - started
        row = {
            "epoch": self.epoch, "env_steps": self.env_steps, "updates": self.updates,
            "wall_time_s": round(self.wall_time_s, 3),
            "final_distance": float(distances.mean()),
            "final_distance_std": float(distances.std()),
            "success_rate": float(np.mean(distances < threshold)),
            "drop_rate": float(np.mean([not e.on_palm[-1] for e in episodes])),
            "train_final_distance": mean_of("train_final_distance"),
            "train_drop_rate": mean_of("train_drop_rate"),
            "pgg_goal_distance": cycles[-1]["pursued_goal_distance"] if self.method.pgg else "",
            "her_goal_distance": mean_of("her_goal_distance"),
            "critic_loss": mean_of("critic_loss"), "actor_loss": mean_of("actor_loss"),
            "mean_q": mean_of("mean_q"),
        }
        self.metrics.append(row)
        return row

    def _update_normalizers(self, episodes: list[Episode], slots: np.ndarray) -> None:
        """The new episodes' observations, and the goals training will see for them (relabelled
        ones included), as baselines does."""
        clip = self.config.clip_obs
        observations = np.concatenate([e.observations for e in episodes])
        self.agent.obs_normalizer.update(np.clip(observations, -clip, clip))
        sample = self.buffer.sample(len(episodes) * self.T, self.rng, self.future_p, slots)
        self.agent.goal_normalizer.update(sample.goals)

    def evaluate(self) -> list[Episode]:
        """test_rollouts deterministic episodes pursuing the original target."""
        episodes: list[Episode] = []
        while len(episodes) < self.config.test_rollouts:
            envs = self.test_envs[: self.config.test_rollouts - len(episodes)]
            episodes += collect(envs, self.agent, [self.target] * len(envs), self.T, self.rng,
                                exploration=None, threads=self.threads)
        return episodes

    # -- files ------------------------------------------------------------------------------

    def write_files(self, cell_dir: Path) -> None:
        write_csv(cell_dir / "cycles.csv", self.cycle_rows)
        write_csv(cell_dir / "eval_episodes.csv", self.eval_rows)
        write_csv(cell_dir / "eval_paths.csv", self.eval_paths)
        write_csv(cell_dir / "metrics.csv", self.metrics)

    def describe(self) -> dict:
        return {
            "task": self.task.name, "method": self.method_name,
            "method_label": self.method.label, "seed": self.seed,
            "target": None if self.target is None else self.target.tolist(),
            "config": as_dict(self.config),
            "task_spec": self.task.model_dump(mode="json"),
        }

    def state_dict(self) -> dict:
        """Everything but the replay buffer's episodes, which live in replay/ chunk files."""
        return {
            "format": CHECKPOINT_FORMAT,
            "describe": self.describe(),
            "counters": (self.epoch, self.env_steps, self.updates, self.wall_time_s),
            "rows": (self.metrics, self.eval_rows, self.eval_paths, self.cycle_rows),
            "agent": self.agent.state_dict(),
            "replay": {"n_stored": self.buffer.n_stored, "chunks": list(self.replay_chunks)},
            "rng": (self.rng.bit_generator.state, random.getstate(), torch.get_rng_state()),
            "envs": [env.state_dict() for env in self.train_envs + self.test_envs],
        }

    def load_state_dict(self, state: dict, replay_dir: Path) -> None:
        def comparable(description: dict) -> dict:  # a resumed cell may train more epochs
            return {**description, "config": {**description["config"], "epochs": None}}

        if state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"the checkpoint has format {state.get('format', 1)}, this pggbench "
                             f"reads format {CHECKPOINT_FORMAT}: start a new run")
        if comparable(state["describe"]) != comparable(self.describe()):
            raise CheckpointError("the checkpoint belongs to another cell or config")
        self.epoch, self.env_steps, self.updates, self.wall_time_s = state["counters"]
        self.metrics, self.eval_rows, self.eval_paths, self.cycle_rows = state["rows"]
        self.agent.load_state_dict(state["agent"])
        self.replay_chunks = [tuple(c) for c in state["replay"]["chunks"]]
        chunks = []
        for name, _, _ in self.replay_chunks:
            with np.load(replay_dir / name) as chunk:
                chunks.append(dict(chunk))
        self.buffer.restore(chunks, state["replay"]["n_stored"])
        self.rng.bit_generator.state, python_state, torch_state = state["rng"]
        random.setstate(python_state)
        torch.set_rng_state(torch_state)
        for env, env_state in zip(self.train_envs + self.test_envs, state["envs"]):
            env.load_state_dict(env_state)

    def save_checkpoint(self, cell_dir: Path) -> None:
        """The episodes stored since the last checkpoint go to replay/epoch_<k>.npz, the rest of
        the state to checkpoint.pt; both are renamed into place, and chunk files whose episodes
        have all left the buffer are removed once the checkpoint that no longer needs them is in
        place. A full hand buffer is 370 MB; an epoch's new episodes are 1% of that."""
        replay = cell_dir / REPLAY_DIR
        replay.mkdir(exist_ok=True)
        saved = self.replay_chunks[-1][2] if self.replay_chunks else 0
        oldest = self.buffer.n_stored - self.buffer.capacity
        saved = max(saved, oldest)  # an epoch may store more episodes than the buffer holds
        if self.buffer.n_stored > saved:
            name = f"epoch_{self.epoch:05d}.npz"
            with replacing(replay / name) as tmp, open(tmp, "wb") as file:
                np.savez(file, **self.buffer.chunk(saved))
            self.replay_chunks.append((name, saved, self.buffer.n_stored))
        self.replay_chunks = [c for c in self.replay_chunks if c[2] > oldest]
        data = io.BytesIO()  # serialised in memory, so a full disk is an OSError ("No space
        torch.save(self.state_dict(), data)  # left on device"), not torch's zip writer's error
        with replacing(cell_dir / CHECKPOINT) as tmp, open(tmp, "wb") as file:
            file.write(data.getbuffer())
            file.flush()
            os.fsync(file.fileno())
        needed = {name for name, _, _ in self.replay_chunks}
        for path in replay.glob("*.npz"):
            if path.name not in needed:
                path.unlink()

    def load_checkpoint(self, cell_dir: Path) -> None:
        """Run folders are shared and downloaded, so a checkpoint is read as data only: torch's
        weights-only unpickler, which builds tensors, numbers, strings and containers (and the
        numpy arrays of format-2 checkpoints) and refuses any other object, so nothing in the
        file can run code."""
        path = cell_dir / CHECKPOINT
        try:
            with torch.serialization.safe_globals(CHECKPOINT_GLOBALS):
                state = torch.load(path, weights_only=True)
        except pickle.UnpicklingError as err:
            found = re.search(r"GLOBAL ([\w.]+)", str(err))
            reason = f"it asks for {found.group(1)}" if found else "it holds other objects"
            raise CheckpointError(f"{path} is not a pggbench checkpoint of plain data ({reason}); "
                                  "refusing to load it. Delete it (and replay/) to retrain the "
                                  "cell from the start.") from None
        self.load_state_dict(state, cell_dir / REPLAY_DIR)

    @staticmethod
    def remove_checkpoint(cell_dir: Path) -> None:
        (cell_dir / CHECKPOINT).unlink(missing_ok=True)
        shutil.rmtree(cell_dir / REPLAY_DIR, ignore_errors=True)

    def close(self) -> None:
        if self.threads is not None:
            self.threads.shutdown()
        for env in self.train_envs + self.test_envs:
            env.close()


def train_cell(task: Task, method_name: str, seed: int, config: Config, cell_dir: Path,
               on_epoch: Callable[[dict], None] | None = None, keep_checkpoint: bool = True
               ) -> list[dict]:
    """Train one cell into cell_dir, resuming from its checkpoint if it has one.

    Returns the metrics rows. The files are rewritten after every epoch; the checkpoint is kept
    at the end when keep_checkpoint (so a later --epochs can extend the cell), else removed.
    """
    cell = Cell(task, method_name, seed, config)
    try:
        cell_dir.mkdir(parents=True, exist_ok=True)
        checkpoint = cell_dir / CHECKPOINT
        if checkpoint.exists():
            cell.load_checkpoint(cell_dir)
            cell.write_files(cell_dir)  # the files may be one epoch behind the checkpoint
        else:
            write_json(cell_dir / "config.json", cell.describe())
        while cell.epoch < config.epochs:
            row = cell.run_epoch()
            cell.save_checkpoint(cell_dir)
            cell.write_files(cell_dir)
            if on_epoch is not None:
                on_epoch(row)
        if not keep_checkpoint:
            cell.remove_checkpoint(cell_dir)
        return cell.metrics
    finally:
        cell.close()
