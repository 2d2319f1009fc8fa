"""Cost of each goal strategy's choice per cycle, on the hand task with a full replay buffer.

    .venv/bin/python benchmarks/strategy_cost.py [--repeats 5]

A paper-preset cell of hand-egg-spin-z-easy (3x256 networks, 1e6 transitions) gets its buffer
filled with 10,000 synthetic episodes (random unit quaternions as achieved goals, so PGG's,
HGG's and MEGA's arithmetic runs on a full buffer; what they choose is meaningless), then each
strategy chooses the cycle's goals `repeats` times. Prints the median ms per cycle.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from pggbench.methods import resolve
from pggbench.replay import Episode
from pggbench.task import load_task
from pggbench.train import Cell, resolve_config


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    task = load_task("hand-egg-spin-z-easy")
    config = resolve_config(task, "paper")
    cell = Cell(task, "her", 0, config)
    rng = np.random.default_rng(0)
    T = task.env.episode_length
    obs_dim, action_dim = cell.train_envs[0].observation_dim, cell.train_envs[0].action_dim
    for _ in range(cell.buffer.capacity):
        quats = rng.normal(size=(T + 1, 4))
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        cell.buffer.add(
            Episode(
                rng.normal(size=(T + 1, obs_dim)).astype(np.float32),
                quats,
                np.zeros((T, action_dim), np.float32),
                cell.target,
                np.ones(T + 1, bool),
            )
        )
    cell.agent.goal_normalizer.update(cell.buffer.achieved_goals[:100].reshape(-1, 4))
    cell.agent.obs_normalizer.update(cell.buffer.observations[:100].reshape(-1, obs_dim))
    print(f"buffer: {cell.buffer.n_episodes} episodes, {cell.buffer.n_episodes * T:,} transitions")
    for name in ("pgg", "hgg", "mega"):
        cell.method = resolve(name)
        cell.strategy = cell.method.strategy(task, config)
        cell.choose_goals()  # warm
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            cell.choose_goals()
            times.append((time.perf_counter() - start) * 1e3)
        print(
            f"{name}: {statistics.median(times):.1f} ms a cycle (min {min(times):.1f}, "
            f"max {max(times):.1f}, {args.repeats} repeats)"
        )
    cell.close()


if __name__ == "__main__":
    main()
