import dataclasses

import numpy as np
import pandas as pd
import pytest

from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

CLOCK_COLUMNS = ["wall_time_s"]  # the only column measured by a clock


def tiny(task, **changes):
    config = resolve_config(task, "quick")
    return dataclasses.replace(config, epochs=2, cycles=2, batches=5, test_rollouts=3, **changes)


@pytest.mark.parametrize("method", ["her", "pgg"])
def test_same_seed_gives_identical_files(tmp_path, method):
    task = load_task("fetch-reach-far")
    for name in ("a", "b", "c"):
        train_cell(task, method, seed=7 if name != "c" else 8, config=tiny(task),
                   cell_dir=tmp_path / name)
    a, b, c = (pd.read_csv(tmp_path / n / "metrics.csv") for n in "abc")
    pd.testing.assert_frame_equal(a.drop(columns=CLOCK_COLUMNS), b.drop(columns=CLOCK_COLUMNS))
    for name in ("eval_episodes.csv", "cycles.csv", "config.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # and the seed matters
    assert not a["final_distance"].equals(c["final_distance"])


def test_metrics_rows_and_columns(tmp_path):
    task = load_task("fetch-reach-far")
    config = tiny(task)
    train_cell(task, "pgg", seed=0, config=config, cell_dir=tmp_path)
    metrics = pd.read_csv(tmp_path / "metrics.csv")
    assert list(metrics["epoch"]) == [1, 2]
    steps_per_epoch = config.cycles * config.rollouts * task.env.episode_length
    assert list(metrics["env_steps"]) == [steps_per_epoch, 2 * steps_per_epoch]
    assert list(metrics["updates"]) == [config.cycles * config.batches,
                                        2 * config.cycles * config.batches]
    for column in ("wall_time_s", "final_distance", "success_rate", "pgg_goal_distance",
                   "drop_rate", "critic_loss"):
        assert metrics[column].notna().all(), column
    episodes = pd.read_csv(tmp_path / "eval_episodes.csv")
    assert len(episodes) == 2 * config.test_rollouts
    # the epoch's final_distance is the mean of its episodes' values
    means = episodes.groupby("epoch")["final_distance"].mean().to_numpy()
    assert metrics["final_distance"].to_numpy() == pytest.approx(means)
    assert (episodes["success"] == (episodes["final_distance"] < 0.05)).all()
    cycles = pd.read_csv(tmp_path / "cycles.csv")
    assert len(cycles) == 2 * config.cycles
    # the first cycle has no data yet: PGG pursues the target itself
    assert cycles.loc[0, "pursued_goal_distance"] == 0.0
    # PGG's choice only improves with the task metric
    assert cycles["pursued_goal_distance"].iloc[1:].is_monotonic_decreasing


def test_env_threads_do_not_change_results(tmp_path):
    task = load_task("fetch-reach-far")
    for threads in (1, 2):
        train_cell(task, "her", seed=3, config=tiny(task, env_threads=threads),
                   cell_dir=tmp_path / str(threads))
    assert (tmp_path / "1" / "cycles.csv").read_bytes() == (tmp_path / "2" / "cycles.csv").read_bytes()
    one, two = (pd.read_csv(tmp_path / n / "metrics.csv") for n in "12")
    pd.testing.assert_frame_equal(one.drop(columns=CLOCK_COLUMNS), two.drop(columns=CLOCK_COLUMNS))


def test_bf16_learner_trains_and_stays_finite(tmp_path):
    task = load_task("fetch-reach-far")
    metrics = train_cell(task, "her", seed=0, config=tiny(task, precision="bf16"),
                         cell_dir=tmp_path)
    assert all(np.isfinite(row["critic_loss"]) for row in metrics)
