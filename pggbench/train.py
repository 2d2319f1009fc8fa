"""One cell of a run: train one method on one task with one seed, epoch by epoch.

epoch = cycles x (PGG picks the goal, collect `rollouts` episodes, `batches` updates, target
update), then `test_rollouts` evaluation episodes on the original target. The cell writes its
folder (metrics.csv, eval_episodes.csv, cycles.csv, config.json) after every epoch.
"""

from __future__ import annotations

import dataclasses
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from pggbench import pgg
from pggbench.collector import Exploration, collect
from pggbench.ddpg import DDPG
from pggbench.env import TaskEnv, original_target
from pggbench.replay import ReplayBuffer
from pggbench.rundir import write_csv, write_json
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


@dataclass
class Config:
    """Everything a cell's training depends on. Defaults are baselines' HER (see FACTS)."""

    epochs: int = field(default=10, metadata={"help": "epochs to train"})
    cycles: int = field(default=50, metadata={"help": "cycles per epoch"})
    rollouts: int = field(default=2, metadata={"help": "episodes collected per cycle"})
    batches: int = field(default=40, metadata={"help": "learner updates per cycle"})
    test_rollouts: int = field(default=10, metadata={"help": "evaluation episodes per epoch"})
    hidden: list[int] = field(default_factory=lambda: [256, 256, 256],
                              metadata={"help": "hidden layer widths of actor and critic"})
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    batch_size: int = 256
    buffer_size: int = field(default=1_000_000, metadata={"help": "transitions kept"})
    polyak: float = field(default=0.95, metadata={"help": "target <- polyak*target + (1-polyak)*net"})
    # 0.98 as in HGG (the method PGG is built from) and the PyTorch HER reproductions; baselines
    # uses 1 - 1/T = 0.99 for T = 100. 0.98 looks about 50 steps ahead, half an episode.
    gamma: float = field(default=0.98, metadata={"help": "discount"})
    action_l2: float = 1.0
    clip_obs: float = 200.0
    norm_eps: float = 0.01
    norm_clip: float = 5.0
    random_eps: float = field(default=0.3, metadata={"help": "probability of a random action"})
    noise_eps: float = field(default=0.2, metadata={"help": "Gaussian action noise std"})
    replay_k: int = field(default=4, metadata={"help": "HER future: k relabelled per real goal"})
    pgg_distance: str = field(default="task", metadata={"help": "task | normalized"})
    pgg_exclude_drops: bool = field(
        default=True, metadata={"help": "PGG never picks goals achieved off the palm"})
    torch_threads: int = 1
    device: str = "cpu"

    @property
    def future_p(self) -> float:
        return 1.0 - 1.0 / (1.0 + self.replay_k)


CONFIG_FIELDS = {f.name for f in dataclasses.fields(Config)}


def resolve_config(task: Task, preset: str, overrides: dict | None = None) -> Config:
    """Defaults <- the task's [learner] table <- the preset <- explicit overrides."""
    if preset not in task.presets:
        raise TaskError(f"task {task.name} has no preset '{preset}'; "
                        f"valid presets: {', '.join(sorted(task.presets))}")
    for key in task.learner:
        if key not in CONFIG_FIELDS:
            raise TaskError(f"task file {task.source}: field 'learner.{key}': unknown setting; "
                            f"valid: {', '.join(sorted(CONFIG_FIELDS))}")
    values = {**task.learner, **task.presets[preset].model_dump(),
              **{k: v for k, v in (overrides or {}).items() if v is not None}}
    config = Config(**values)
    if config.pgg_distance not in pgg.PGG_DISTANCES:
        raise TaskError(f"unknown PGG distance '{config.pgg_distance}'; "
                        f"valid: {', '.join(pgg.PGG_DISTANCES)}")
    return config


def seed_everything(seed: int) -> np.random.Generator:
    random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def train_cell(task: Task, method_name: str, seed: int, config: Config, cell_dir: Path,
               on_epoch: Callable[[dict], None] | None = None) -> list[dict]:
    """Train one cell; returns the metrics rows (also written to cell_dir after each epoch)."""
    method = METHODS[method_name]
    if method.pgg and not task.single_goal:
        raise TaskError(f"PGG needs a single fixed target; task {task.name} samples its goals")
    torch.set_num_threads(config.torch_threads)
    torch.use_deterministic_algorithms(True)
    rng = seed_everything(seed)
    env_seeds = np.random.SeedSequence(seed).generate_state(2 * config.rollouts)
    train_envs = [TaskEnv(task, int(s)) for s in env_seeds[: config.rollouts]]
    test_envs = [TaskEnv(task, int(s)) for s in env_seeds[config.rollouts:]]
    spec = train_envs[0]
    target = original_target(task, spec.reset())
    T = task.env.episode_length
    agent = DDPG(spec.observation_dim, spec.goal_dim, spec.action_dim, spec.action_max,
                 config.hidden, config.lr_actor, config.lr_critic, config.gamma, config.polyak,
                 config.action_l2, config.clip_obs, config.norm_eps, config.norm_clip,
                 config.device)
    buffer = ReplayBuffer(task, spec.observation_dim, spec.goal_dim, spec.action_dim,
                          config.buffer_size, target)
    exploration = Exploration(config.noise_eps, config.random_eps)
    future_p = config.future_p if method.her else 0.0

    cell_dir.mkdir(parents=True, exist_ok=True)
    write_json(cell_dir / "config.json", {
        "task": task.name, "method": method_name, "method_label": method.label, "seed": seed,
        "target": None if target is None else target.tolist(),
        "config": dataclasses.asdict(config), "task_spec": task.model_dump(mode="json"),
    })
    metrics: list[dict] = []
    eval_rows: list[dict] = []
    cycle_rows: list[dict] = []
    env_steps = updates = 0
    start = time.perf_counter()
    for epoch in range(1, config.epochs + 1):
        losses = []
        her_distances = []
        for cycle in range(config.cycles):
            choice = None
            if method.pgg:
                choice = pgg.choose_goal(buffer, target, config.pgg_distance,
                                         agent.goal_normalizer, config.pgg_exclude_drops)
            pursued = choice.goal if choice is not None else target
            episodes = collect(train_envs, agent, [pursued] * len(train_envs), T, rng, exploration)
            slots = np.array([buffer.add(episode) for episode in episodes])
            env_steps += T * len(episodes)
            _update_normalizers(agent, buffer, episodes, slots, rng, future_p, config)

            for b in range(config.batches):
                batch = buffer.sample(config.batch_size, rng, future_p)
                stats = agent.update(batch)
                if not np.isfinite(stats.critic_loss):
                    raise FloatingPointError(
                        f"critic loss is {stats.critic_loss} at epoch {epoch}, cycle {cycle}")
                losses.append((stats.critic_loss, stats.actor_loss, stats.mean_q))
                if b == 0 and target is not None and batch.relabelled.any():
                    her_distances.append(
                        float(task.distance(batch.goals[batch.relabelled], target).mean()))
                updates += 1
            agent.update_targets()

            finals = np.stack([e.achieved_goals[-1] for e in episodes])
            pursued_all = np.stack([e.desired_goal for e in episodes])
            # multi-goal tasks have no single target: measure against each episode's own goal
            reference = target if target is not None else pursued_all
            row = {
                "epoch": epoch, "cycle": cycle, "env_steps": env_steps,
                "pursued_goal_distance": (float(task.distance(pursued, target))
                                          if target is not None else ""),
                "pursued_success_rate": float(np.mean(
                    task.distance(finals, pursued_all) < task.goal.threshold)),
                "train_final_distance": float(np.mean(task.distance(finals, reference))),
                "train_drop_rate": float(np.mean([not e.on_palm[-1] for e in episodes])),
            }
            row.update({f"pursued_goal_{i}": float(v) for i, v in enumerate(pursued_all[0])})
            cycle_rows.append(row)

        evaluation = _evaluate(test_envs, agent, target, task, config.test_rollouts, T, rng)
        for i, (d, dropped) in enumerate(evaluation):
            eval_rows.append({"epoch": epoch, "episode": i, "final_distance": d,
                              "success": int(d < task.goal.threshold), "dropped": int(dropped)})
        distances = np.array([d for d, _ in evaluation])
        loss_means = np.mean(losses, axis=0) if losses else (np.nan,) * 3
        epoch_cycles = cycle_rows[-config.cycles:]
        row = {
            "epoch": epoch, "env_steps": env_steps, "updates": updates,
            "wall_time_s": round(time.perf_counter() - start, 3),
            "final_distance": float(distances.mean()),
            "final_distance_std": float(distances.std()),
            "success_rate": float(np.mean(distances < task.goal.threshold)),
            "drop_rate": float(np.mean([dropped for _, dropped in evaluation])),
            "train_final_distance": float(np.mean([r["train_final_distance"] for r in epoch_cycles])),
            "train_drop_rate": float(np.mean([r["train_drop_rate"] for r in epoch_cycles])),
            "pgg_goal_distance": epoch_cycles[-1]["pursued_goal_distance"] if method.pgg else "",
            "her_goal_distance": float(np.mean(her_distances)) if her_distances else "",
            "critic_loss": float(loss_means[0]), "actor_loss": float(loss_means[1]),
            "mean_q": float(loss_means[2]),
        }
        metrics.append(row)
        write_csv(cell_dir / "cycles.csv", cycle_rows)
        write_csv(cell_dir / "eval_episodes.csv", eval_rows)
        write_csv(cell_dir / "metrics.csv", metrics)
        if on_epoch is not None:
            on_epoch(row)
    for env in train_envs + test_envs:
        env.close()
    return metrics


def _update_normalizers(agent: DDPG, buffer: ReplayBuffer, episodes, slots: np.ndarray,
                        rng: np.random.Generator, future_p: float, config: Config) -> None:
    """Update the normalisers with the new episodes' observations and the goals that training
    will see for them (relabelled ones included), as baselines does."""
    observations = np.concatenate([e.observations for e in episodes])
    agent.obs_normalizer.update(np.clip(observations, -config.clip_obs, config.clip_obs))
    sample = buffer.sample(len(episodes) * buffer.T, rng, future_p, episodes=slots)
    agent.goal_normalizer.update(sample.goals)


def _evaluate(envs: list[TaskEnv], agent: DDPG, target: np.ndarray | None, task: Task,
              n: int, T: int, rng: np.random.Generator) -> list[tuple[float, bool]]:
    """(final distance to the original target, dropped) of n deterministic episodes."""
    results: list[tuple[float, bool]] = []
    while len(results) < n:
        batch = envs[: n - len(results)]
        for e in collect(batch, agent, [target] * len(batch), T, rng, exploration=None):
            reference = e.desired_goal  # the original target, or the env's goal (multi-goal)
            results.append((float(task.distance(e.achieved_goals[-1], reference)),
                            bool(not e.on_palm[-1])))
    return results
