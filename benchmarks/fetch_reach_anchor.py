"""Multi-goal sanity anchor: DDPG+HER on FetchReach-v4 reaches a test success rate of 0.9 quickly.

The reference implementations solve FetchReach within one or two epochs; if pggbench's learning
core did not, something in DDPG or HER would be broken. Prints one line per epoch and exits
non-zero when no epoch reached the bar.

    python benchmarks/fetch_reach_anchor.py [--epochs 4] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

TASK_FILE = Path(__file__).resolve().parent / "fetch-reach.toml"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bar", type=float, default=0.9, help="success rate to reach")
    args = parser.parse_args()
    task = load_task(TASK_FILE)
    config = resolve_config(task, "paper", {"epochs": args.epochs})
    with tempfile.TemporaryDirectory() as folder:
        metrics = train_cell(
            task,
            "her",
            args.seed,
            config,
            Path(folder),
            on_epoch=lambda row: print(
                f"epoch {row['epoch']}: success_rate {row['success_rate']:.2f}, final_distance "
                f"{row['final_distance']:.3f}, {row['env_steps']} env steps, {row['wall_time_s']:.0f} s",
                flush=True,
            ),
        )
    best = max(row["success_rate"] for row in metrics)
    first = next((row["epoch"] for row in metrics if row["success_rate"] >= args.bar), None)
    print(
        f"FetchReach-v4 DDPG+HER seed {args.seed}: best success rate {best:.2f}; "
        f"first epoch at >= {args.bar}: {first}"
    )
    return 0 if first is not None else 1


if __name__ == "__main__":
    sys.exit(main())
