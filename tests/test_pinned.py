"""A refactoring changes no number: four small cells against the files commit c887b95 wrote
(tests/data/pinned/README.md), every column but the clock's, to the last digit."""

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

PINNED = Path(__file__).resolve().parent / "data" / "pinned"
CELLS = [("fetch-reach-far", "pgg"), ("fetch-reach-far", "her"),
         ("hand-egg-rotate-easy", "pgg"), ("hand-egg-rotate-easy", "ddpg")]


@pytest.mark.parametrize("task_name, method", CELLS)
def test_metrics_equal_the_pinned_ones(tmp_path, task_name, method):
    task = load_task(task_name)
    config = dataclasses.replace(resolve_config(task, "quick"), epochs=2, cycles=2, batches=5,
                                 test_rollouts=2)
    train_cell(task, method, 0, config, tmp_path, keep_checkpoint=False)
    for name in ("metrics.csv", "cycles.csv", "eval_episodes.csv"):
        ours = pd.read_csv(tmp_path / name).drop(columns=["wall_time_s"], errors="ignore")
        pinned = pd.read_csv(PINNED / task_name / method / name).drop(columns=["wall_time_s"],
                                                                      errors="ignore")
        # run format 2 names PGG's column for every goal strategy: the same numbers
        pinned = pinned.rename(columns={"pgg_goal_distance": "pursued_goal_distance"})
        pd.testing.assert_frame_equal(ours, pinned, check_exact=True)
