"""End-to-end training speed: pggbench against Stable-Baselines3's DDPG + HerReplayBuffer.

Same task (the egg rotate env with a fixed start), same hyperparameters (3x256 networks, batch
256, gamma 0.98, polyak 0.95 = tau 0.05, Adam 1e-3, 1e6 buffer, HER future k = 4) and the same
update ratio (40 updates per 2 episodes of 100 steps), one torch thread each, all in this
process. Each figure is the median of --repeats timed runs taken round-robin (one run of each
in turn, as `pggbench bench` takes its figures), so a slow spell of a shared machine touches
SB3's figure and pggbench's alike. Prints env steps/s of each and the ratio.

    pip install -e '.[bench]' && python benchmarks/sb3_compare.py [--steps 2000] [--repeats 5] \\
        [--precisions fp32,bf16] [--seed-batch 5] [--out benchmarks/measurements/sb3-compare.json]

--seed-batch N also times N pggbench cells trained in one process with their updates batched
(`pggbench run --seed-batch N`), as env steps/s of the process: what one core makes.

Whole processes, imports and set-up included: `python benchmarks/sb3_compare.py --sb3-train
10000` trains SB3 for one paper epoch's 10,000 env steps from scratch; time it against
`pggbench run --task hand-egg-spin-z-easy --methods her --seeds 1 --epochs 1 --quiet -y
--runs-dir DIR` (the same steps and updates, plus its evaluation and checkpoint) with any
whole-command timer, e.g. hyperfine.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import gymnasium as gym
import torch

from pggbench.bench import interleaved, machine_words, training_meter
from pggbench.rundir import cpu_generation, cpu_name, write_json
from pggbench.task import load_task
from pggbench.train import resolve_config


def sb3_model():
    """SB3's DDPG + HerReplayBuffer with pggbench's paper hyperparameters on the same task."""
    from stable_baselines3 import DDPG, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    import pggbench.env  # noqa: F401 - registers gymnasium-robotics' envs quietly

    task = load_task("hand-egg-spin-z-easy")
    env = gym.make(task.env.id, **task.env.kwargs)
    T = task.env.episode_length
    model = DDPG(
        "MultiInputPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=2 * T,
        batch_size=256,
        tau=0.05,
        gamma=0.98,
        train_freq=(2 * T, "step"),
        gradient_steps=40,
        action_noise=NormalActionNoise(mean=[0.0] * 20, sigma=[0.2] * 20),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": [256, 256, 256]},
        verbose=0,
        seed=0,
        device="cpu",
    )
    return model, T


def sb3_meter(steps: int) -> Callable[[], float]:
    """SB3's training env steps/s over `steps` steps a call, after a warm-up past
    learning_starts (its buffers allocated), as bench.training_meter is for pggbench."""
    model, T = sb3_model()
    model.learn(total_timesteps=4 * T)

    def measure() -> float:
        start = time.perf_counter()
        model.learn(total_timesteps=steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)

    return measure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per timed SB3 run")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--precisions",
        default="fp32,bf16",
        help="pggbench learner precisions to measure (SB3 is fp32)",
    )
    parser.add_argument(
        "--seed-batch",
        type=int,
        metavar="N",
        help="also time N seeds trained in one process, updates batched",
    )
    parser.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    parser.add_argument(
        "--sb3-train",
        type=int,
        metavar="STEPS",
        help="only train SB3 for STEPS env steps from scratch and exit, for timing "
        "whole processes against `pggbench run ... --epochs 1`",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.sb3_train:  # one training from scratch, untimed here
        sb3_model()[0].learn(total_timesteps=args.sb3_train)
        return
    task = load_task("hand-egg-spin-z-easy")
    figures: dict = {
        "task": task.name,
        "steps": args.steps,
        "repeats": args.repeats,
        "seed_batch": args.seed_batch,
        "cpu": cpu_name(),
        "cpu_generation": cpu_generation(),
        "torch_cpu": torch.backends.cpu.get_cpu_capability(),
    }
    print(f"machine: {machine_words(figures)}")
    with ExitStack() as stack:
        meters: dict[str, Callable[[], float]] = {}
        for precision in args.precisions.split(","):
            config = resolve_config(task, "paper", {"precision": precision})
            cycles = max(1, args.steps // (config.rollouts * task.env.episode_length))
            meters[f"pggbench_{precision}_steps_per_s"] = training_meter(
                task, config, stack, cycles
            )
            if args.seed_batch:  # the meter gives one cell's rate; the process makes N times it
                one = training_meter(task, config, stack, cycles, args.seed_batch)
                meters[f"pggbench_{precision}_seed_batch_steps_per_s"] = lambda one=one: (
                    args.seed_batch * one()
                )
        meters["sb3_steps_per_s"] = sb3_meter(args.steps)
        figures.update(interleaved(meters, args.repeats))
    sb3 = figures["sb3_steps_per_s"]
    print(f"Stable-Baselines3 DDPG + HerReplayBuffer (fp32): {sb3:,.0f} env steps/s")
    for precision in args.precisions.split(","):
        ours = figures[f"pggbench_{precision}_steps_per_s"]
        figures[f"ratio_{precision}"] = ours / sb3
        print(
            f"pggbench DDPG+HER+PGG ({precision}): {ours:,.0f} env steps/s, "
            f"{ours / sb3:.2f}x SB3 (target 3x)"
        )
        if args.seed_batch:
            batched = figures[f"pggbench_{precision}_seed_batch_steps_per_s"]
            figures[f"ratio_{precision}_seed_batch"] = batched / sb3
            print(
                f"pggbench, {args.seed_batch} seeds in one process ({precision}): "
                f"{batched:,.0f} env steps/s, {batched / sb3:.2f}x SB3 (target 3x)"
            )
    if args.out:
        write_json(args.out, figures)


if __name__ == "__main__":
    main()
