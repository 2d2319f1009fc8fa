"""A trained cell's policy from the fixed start, deterministic and with exploration noise.

metrics.csv's final distance is the deterministic policy's (one trajectory, with a fixed start).
This loads the agent of a cell's checkpoint and runs its actor on the test envs pursuing the original target:
once deterministically, then `--episodes` episodes at each Gaussian noise level (a share of the
action range, no random actions), then with the training exploration of the cell's config
(Gaussian noise_eps plus random_eps random actions). It prints the final distance (mean, and
the share of episodes under the task threshold) of each, to tell a policy that cannot reach
the target from one whose deterministic path alone misses it. With --negate-target it pursues
-target, the same orientation with the other sign. Writes nothing.

    python benchmarks/noisy_eval.py RUN/TASK/METHOD/seed_N [--episodes 20] [--negate-target]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from pggbench import checkpoint
from pggbench.collector import Exploration, collect
from pggbench.task import load_task
from pggbench.train import Cell, Config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell_dir", type=Path, help="a cell folder with a checkpoint.pt")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--noise", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    parser.add_argument("--seed", type=int, default=0, help="of the noise")
    parser.add_argument(
        "--negate-target",
        action="store_true",
        help="pursue -target: for an orientation goal the same orientation, "
        "told with the other sign (q and -q are one rotation)",
    )
    args = parser.parse_args()
    spec = json.loads((args.cell_dir / "config.json").read_text())
    task = load_task(spec["task"])
    config = Config(**spec["config"])
    cell = Cell(task, spec["method"], spec["seed"], config)
    try:
        # the agent alone (networks and normalisers): no replay, and a checkpoint of another
        # pggbench version's task file or config still loads, its networks checked for size
        with torch.serialization.safe_globals(checkpoint.SAFE_GLOBALS):
            state = torch.load(args.cell_dir / checkpoint.CHECKPOINT, weights_only=True)
        cell.agent.load_state_dict(state["agent"])
        cell.epoch = state["counters"][0]
        threshold = task.goal.threshold
        rng = np.random.default_rng(args.seed)
        pursued = -cell.target if args.negate_target else cell.target
        envs = cell.test_envs
        settings = [("deterministic", None, 1)]
        settings += [
            (f"noise {sigma:g}", Exploration(sigma, 0.0), args.episodes) for sigma in args.noise
        ]
        settings.append(
            (
                f"training exploration (noise {config.noise_eps:g}, random {config.random_eps:g})",
                Exploration(config.noise_eps, config.random_eps),
                args.episodes,
            )
        )
        print(
            f"{args.cell_dir}: epoch {cell.epoch}, threshold {threshold:g}, pursuing "
            f"{'-' if args.negate_target else ''}target; distances to the target"
        )
        for name, exploration, episodes in settings:
            finals = []
            while len(finals) < episodes:
                batch = collect(envs, cell.agent, [pursued] * len(envs), cell.T, rng, exploration)
                finals += [task.distance(e.achieved_goals[-1], cell.target) for e in batch]
            finals = np.array(finals[:episodes])
            print(
                f"  {name}: final distance {finals.mean():.3f} (min {finals.min():.3f}), "
                f"{(finals < threshold).mean():.0%} of {episodes} below {threshold:g}"
            )
    finally:
        cell.close()


if __name__ == "__main__":
    main()
