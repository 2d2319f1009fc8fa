"""Should PGG pick goals achieved with the egg off the palm? Measure what it would pick.

Collects exploratory episodes on a hand task with an untrained agent (the data PGG chooses from
early in training), then prints how often the egg is off the palm, and the goal PGG would pick
with drops allowed and with drops excluded: its distance to the target and whether it was
achieved off the palm.

    python benchmarks/pgg_drops.py --task hand-egg-spin-z-easy --episodes 200
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from pggbench.collector import Exploration, collect
from pggbench.env import TaskEnv, original_target
from pggbench.normalizer import Normalizer
from pggbench.pgg import choose_goal
from pggbench.replay import ReplayBuffer
from pggbench.task import load_task
from pggbench.train import Config, make_agent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="hand-egg-spin-z-easy")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--random-eps",
        type=float,
        default=Config.random_eps,
        help="share of uniformly random actions (1.0: a random policy)",
    )
    args = parser.parse_args()

    task = load_task(args.task)
    config = Config()
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    envs = [TaskEnv(task, seed=args.seed * 100 + i) for i in range(2)]
    target = original_target(task, envs[0].reset())
    spec = envs[0]
    agent = make_agent(spec, config, target)
    buffer = ReplayBuffer(
        task,
        spec.observation_dim,
        spec.goal_dim,
        spec.action_dim,
        args.episodes * task.env.episode_length,
        target,
    )
    exploration = Exploration(config.noise_eps, args.random_eps)
    for _ in range(args.episodes // len(envs)):
        for episode in collect(
            envs, agent, [target] * len(envs), task.env.episode_length, rng, exploration
        ):
            buffer.add(episode)

    on_palm = buffer.on_palm[buffer.filled()]
    print(
        f"task {task.name}: {buffer.n_episodes} exploratory episodes, seed {args.seed}, "
        f"random_eps {args.random_eps}"
    )
    print(f"  steps with the egg off the palm: {1 - on_palm.mean():.3f}")
    print(f"  episodes ending off the palm:    {1 - on_palm[:, -1].mean():.3f}")
    for exclude in (False, True):
        choice = choose_goal(buffer, target, "task", Normalizer(spec.goal_dim), exclude)
        off = not buffer.on_palm[choice.episode, choice.step]
        print(
            f"  PGG with drops {'excluded' if exclude else 'allowed '}: goal at distance "
            f"{choice.distance_to_target:.3f} from the target, achieved off the palm: {off}"
        )
    dropped = np.where(on_palm, np.inf, buffer.target_distances[buffer.filled()])
    kept = np.where(on_palm, buffer.target_distances[buffer.filled()], np.inf)
    for name, values in (("on the palm", kept), ("off the palm", dropped)):
        finite = values[np.isfinite(values)]
        if finite.size:
            print(
                f"  distance to target of goals {name}: min {finite.min():.3f}, "
                f"5th percentile {np.percentile(finite, 5):.3f}, median {np.median(finite):.3f}"
            )


if __name__ == "__main__":
    main()
