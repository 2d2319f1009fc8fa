import dataclasses

import numpy as np
import pandas as pd
import pytest
from helpers import rows_alike

from pggbench.task import load_task
from pggbench.train import Cell, resolve_config, train_cell

CLOCK_COLUMNS = ["wall_time_s"]  # the only column measured by a clock


def tiny(task, **changes):
    config = resolve_config(task, "quick")
    small = {"epochs": 2, "cycles": 2, "batches": 5, "test_rollouts": 3}
    return dataclasses.replace(config, **{**small, **changes})


@pytest.mark.slow
@pytest.mark.parametrize("method", ["her", "pgg"])
def test_same_seed_gives_identical_files(tmp_path, method):
    task = load_task("fetch-reach-far")
    for name in ("a", "b", "c"):
        train_cell(
            task, method, seed=7 if name != "c" else 8, config=tiny(task), cell_dir=tmp_path / name
        )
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
    assert list(metrics["updates"]) == [
        config.cycles * config.batches,
        2 * config.cycles * config.batches,
    ]
    for column in (
        "wall_time_s",
        "final_distance",
        "success_rate",
        "pursued_goal_distance",
        "drop_rate",
        "critic_loss",
    ):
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


@pytest.mark.slow
def test_env_threads_do_not_change_results(tmp_path):
    task = load_task("fetch-reach-far")
    for threads in (1, 2):
        train_cell(
            task,
            "her",
            seed=3,
            config=tiny(task, env_threads=threads),
            cell_dir=tmp_path / str(threads),
        )
    assert (tmp_path / "1" / "cycles.csv").read_bytes() == (
        tmp_path / "2" / "cycles.csv"
    ).read_bytes()
    one, two = (pd.read_csv(tmp_path / n / "metrics.csv") for n in "12")
    pd.testing.assert_frame_equal(one.drop(columns=CLOCK_COLUMNS), two.drop(columns=CLOCK_COLUMNS))


@pytest.mark.slow
def test_bf16_learner_trains_with_its_own_arithmetic(tmp_path):
    """The same cell in bf16 and fp32: other losses (bf16 really computes in bf16), and its
    critic learns the sparse task's negative returns as fp32's does (a non-finite loss would
    already have stopped the cell: record_update raises on one)."""
    task = load_task("fetch-reach-far")
    rows = {
        precision: train_cell(
            task,
            "her",
            seed=0,
            config=tiny(task, precision=precision),
            cell_dir=tmp_path / precision,
        )
        for precision in ("fp32", "bf16")
    }
    fp32, bf16 = rows["fp32"], rows["bf16"]
    assert [r["critic_loss"] for r in bf16] != [r["critic_loss"] for r in fp32]
    assert bf16[-1]["mean_q"] < 0 and fp32[-1]["mean_q"] < 0
    # measured (2026-12-21, Zen 3): -0.5169 against -0.5171 after 20 updates
    assert bf16[-1]["mean_q"] == pytest.approx(fp32[-1]["mean_q"], rel=0.05)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_an_actor_gone_nan_stops_the_cell_at_that_update(precision):
    """A NaN in the actor's weights (not its target's) leaves that update's critic loss finite,
    since the critic's step acts with the target actor; the actor loss is NaN, and the cell
    stops on it then, not updates later."""
    task = load_task("fetch-reach-far")
    cell = Cell(task, "her", 0, tiny(task, precision=precision))
    try:
        cell.gather()
        cell.agent.actor.params[0] = float("nan")
        cell.agent.actor.sync()
        batch = cell.sample_batch()
        stats = cell.agent.update(batch)
        assert np.isfinite(stats.critic_loss) and np.isnan(stats.actor_loss)
        with pytest.raises(FloatingPointError, match="actor loss is nan at epoch 1, cycle 0"):
            cell.record_update(0, 0, batch, stats)
    finally:
        cell.close()


@pytest.mark.slow
def test_resume_with_a_wrapped_ring_and_only_needed_replay_chunks(tmp_path):
    """A cell whose ring wrapped resumes from its per-epoch replay chunks to the same files as a
    cell that never stopped, and replay/ keeps only chunks with episodes still in the ring."""
    task = load_task("fetch-reach-far")
    T = task.env.episode_length
    small = {"buffer_size": 6 * T, "rollouts": 2}  # 4 episodes an epoch, a ring of 6
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=4, **small), cell_dir=tmp_path / "a")
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=2, **small), cell_dir=tmp_path / "b")
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=4, **small), cell_dir=tmp_path / "b")
    for name in ("eval_episodes.csv", "cycles.csv", "eval_paths.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # 16 episodes stored, the newest 6 (10-15) kept: epoch 3 holds 8-11, epoch 4 holds 12-15
    for cell in "ab":
        assert sorted(p.name for p in (tmp_path / cell / "replay").iterdir()) == [
            "epoch_00003.npz",
            "epoch_00004.npz",
        ]


def test_an_old_checkpoint_format_is_refused_clearly(tmp_path):
    import torch

    task = load_task("fetch-reach-far")
    config = tiny(task, epochs=1)
    train_cell(task, "her", seed=0, config=config, cell_dir=tmp_path)
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    del state["format"]
    torch.save(state, tmp_path / "checkpoint.pt")
    with pytest.raises(ValueError, match="format 1, this pggbench reads format 2"):
        train_cell(task, "her", seed=0, config=tiny(task, epochs=2), cell_dir=tmp_path)


def count_env_steps(monkeypatch) -> list[int]:
    """Every TaskEnv.step from now on adds one to the returned counter's single item."""
    from pggbench.env import TaskEnv

    counter, step = [0], TaskEnv.step

    def counted(env, action):
        counter[0] += 1
        return step(env, action)

    monkeypatch.setattr(TaskEnv, "step", counted)
    return counter


@pytest.mark.slow
@pytest.mark.parametrize("kernels", ["this machine's", "rows alike"])
@pytest.mark.parametrize("task_name", ["fetch-reach-far", "hand-egg-spin-z-easy"])
def test_simulating_identical_evaluation_episodes_once_changes_no_file(
    tmp_path, monkeypatch, task_name, kernels
):
    """Both tasks start every episode in one state: with the shortcut, evaluation simulates
    one episode per batch size where the actor gives a batch's identical rows one action, and
    every file is the same as when it simulates them all. On this machine's own kernels the
    files are the same too; it simulates fewer steps where they round identical rows alike."""
    from pggbench import train
    from pggbench.ddpg import DDPG

    if kernels == "rows alike":
        policy = DDPG.policy
        monkeypatch.setattr(
            DDPG, "policy", lambda agent, goals: rows_alike(lambda g: policy(agent, g))(goals)
        )
    task = load_task(task_name)
    # 2 test envs, 5 episodes: batches of 2, 2 and 1, and a batch of one rounds differently
    config = tiny(task, epochs=1, test_rollouts=5)
    steps = count_env_steps(monkeypatch)
    counted = {}
    for shortcut in (False, True):
        monkeypatch.setattr(train, "EVAL_SHORTCUT", shortcut)
        steps[0] = 0
        train_cell(task, "pgg", seed=0, config=config, cell_dir=tmp_path / str(shortcut))
        counted[shortcut] = steps[0]
    slow, fast = tmp_path / "False", tmp_path / "True"
    for name in ("eval_episodes.csv", "eval_paths.csv", "cycles.csv", "config.json"):
        assert (slow / name).read_bytes() == (fast / name).read_bytes(), name
    a, b = (pd.read_csv(d / "metrics.csv").drop(columns=CLOCK_COLUMNS) for d in (slow, fast))
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    episodes = pd.read_csv(fast / "eval_episodes.csv")
    assert list(episodes["episode"]) == [0, 1, 2, 3, 4]
    T = task.env.episode_length
    training = config.cycles * config.rollouts * T
    assert counted[False] == training + 5 * T
    if kernels == "rows alike":
        assert counted[True] == training + 2 * T
    else:  # a batch of 2 and one of 1 simulated, at most every step of both
        assert training + 2 * T <= counted[True] <= training + 3 * T


def test_a_task_without_a_fixed_start_simulates_every_evaluation_episode(tmp_path, monkeypatch):
    """FetchPush draws the object's position at each reset: no shortcut, every episode runs."""
    from pggbench.train import Cell

    path = tmp_path / "push.toml"
    path.write_text("""name = "push"
description = "FetchPush with one fixed target for the object"
[env]
id = "FetchPush-v4"
episode_length = 4
[goal]
kind = "position"
distance = "euclidean"
threshold = 0.05
[target]
goal = [1.3, 0.75, 0.42]
[presets.quick]
epochs = 1
cycles = 1
rollouts = 2
batches = 1
test_rollouts = 3
[presets.paper]
epochs = 1
cycles = 1
rollouts = 2
batches = 1
test_rollouts = 3
""")
    task = load_task(path)
    cell = Cell(task, "ddpg", 0, resolve_config(task, "quick"))
    try:
        assert not any(env.fixed_start for env in cell.test_envs)
        steps = count_env_steps(monkeypatch)
        episodes = cell.evaluate()
        assert steps[0] == 3 * 4
        starts = {tuple(e.achieved_goals[0]) for e in episodes}
        assert len(starts) == 3  # three object positions: three different episodes
    finally:
        cell.close()
    reach = load_task("fetch-reach-far")
    cell = Cell(reach, "ddpg", 0, resolve_config(reach, "quick"))
    try:
        assert all(env.fixed_start for env in cell.test_envs)
    finally:
        cell.close()


def test_goal_sign_target_is_for_an_orientation_goal_with_a_target_and_old_checkpoints_load():
    """goal_sign = "target" on a position task is refused in one line; a checkpoint written
    before the setting existed (its config without goal_sign) loads as the default's."""
    from pggbench.checkpoint import FORMAT
    from pggbench.task import TaskError
    from pggbench.train import Cell, Config, resolve_config

    task = load_task("fetch-reach-far")
    config = resolve_config(task, "quick", {"goal_sign": "target"})
    with pytest.raises(
        TaskError,
        match="goal_sign 'target' is for a task with an orientation "
        "goal and one fixed target; task fetch-reach-far has a position goal",
    ):
        Cell(task, "her", 0, config)
    # and a run of it is refused at planning, before anything is written
    from pggbench.grid import PlanError, plan_run

    with pytest.raises(PlanError, match="has a position goal"):
        plan_run(["fetch-reach-far"], ["her"], 1, "quick", {"goal_sign": "target"})
    cell = Cell(task, "her", 0, resolve_config(task, "quick"))
    try:
        state = cell.state_dict(FORMAT)
        del state["describe"]["config"]["goal_sign"]
        cell.load_state_dict(state, [])
        state["describe"]["config"]["goal_sign"] = "target"  # another setting: refused
        with pytest.raises(Exception, match="another cell or config"):
            cell.load_state_dict(state, [])
    finally:
        cell.close()
    assert Config().goal_sign == "achieved"


@pytest.mark.slow
def test_random_replacement_resumes_to_the_same_files_and_keeps_only_held_chunks(tmp_path):
    """The authors' buffer (a random slot once full) checkpointed per epoch: a cell stopped
    after epoch 2 and resumed ends with the files of one that never stopped, and replay/ keeps
    a chunk exactly while the buffer holds one of its episodes."""
    task = load_task("fetch-reach-far")
    T = task.env.episode_length
    small = {
        "buffer_size": 6 * T,
        "rollouts": 2,
        "buffer_replacement": "random",
        "eval_before_training": True,
    }  # 4 episodes an epoch, 6 slots
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=5, **small), cell_dir=tmp_path / "a")
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=2, **small), cell_dir=tmp_path / "b")
    train_cell(task, "pgg", seed=5, config=tiny(task, epochs=5, **small), cell_dir=tmp_path / "b")
    for name in ("eval_episodes.csv", "cycles.csv", "eval_paths.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    cell = Cell(task, "pgg", 5, tiny(task, epochs=5, **small))
    try:
        from pggbench import checkpoint

        checkpoint.load(cell, tmp_path / "a")
        held = cell.buffer.stored_index
        # 20 episodes stored in 6 slots: the first 6 fill them in order, later ones land at
        # random, so some old episodes outlive newer ones (a ring would hold 14-19 only)
        assert cell.buffer.n_stored == 20 and sorted(held) != list(range(14, 20))
        assert len(set(held.tolist())) == 6 and held.max() == 19
        # each epoch's chunk holds its 4 episodes (epoch 1: 0-3, ...); kept where one is held
        wanted = {
            f"epoch_{e:05d}.npz" for e in range(1, 6) if any(4 * (e - 1) <= s < 4 * e for s in held)
        }
        for name in "ab":
            assert {p.name for p in (tmp_path / name / "replay").iterdir()} == wanted
    finally:
        cell.close()


@pytest.mark.slow
def test_the_evaluation_before_training_is_epoch_zero(tmp_path):
    task = load_task("fetch-reach-far")
    train_cell(
        task, "her", seed=3, config=tiny(task, eval_before_training=True), cell_dir=tmp_path / "a"
    )
    train_cell(task, "her", seed=3, config=tiny(task), cell_dir=tmp_path / "b")
    a, b = (pd.read_csv(tmp_path / n / "metrics.csv") for n in "ab")
    assert a["epoch"].tolist() == [0, 1, 2] and b["epoch"].tolist() == [1, 2]
    untrained = a.iloc[0]
    assert untrained["env_steps"] == 0 and untrained["updates"] == 0
    # the untrained actor's episodes, 3 of them: the same policy as the cell's before training
    # draws nothing from the cell's generators, so epochs 1 and 2 are the other cell's
    episodes = pd.read_csv(tmp_path / "a" / "eval_episodes.csv")
    assert (episodes["epoch"] == 0).sum() == 3
    assert untrained["final_distance"] == pytest.approx(
        episodes.loc[episodes["epoch"] == 0, "final_distance"].mean()
    )
    pd.testing.assert_frame_equal(
        a.iloc[1:].drop(columns=CLOCK_COLUMNS).reset_index(drop=True), b.drop(columns=CLOCK_COLUMNS)
    )


FRESH_PROCESS_CELL = """
import gc, sys
from pathlib import Path
from pggbench.task import load_task
from pggbench.train import Cell, resolve_config, train_cell
task = load_task("fetch-reach-far")
config = resolve_config(task, "quick", {"epochs": 1, "cycles": 1})
train_cell(task, "pgg", 0, config, Path(sys.argv[1]), keep_checkpoint=False)
gc.collect()
print(sum(isinstance(o, Cell) for o in gc.get_objects()))
"""


@pytest.mark.slow
def test_a_finished_cell_is_freed_in_the_process_that_trained_it(tmp_path):
    """A worker process trains cell after cell: once one has finished, nothing may keep it (and
    its replay buffer, about 2 GB at the authors' budget) alive. The first cell of a process is
    the one that imports the env modules, whose stored ImportError of mujoco_py holds the
    frames of that import; so the check runs in a fresh process."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", FRESH_PROCESS_CELL, str(tmp_path / "cell")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.split()[-1] == "0", out.stdout + out.stderr


def test_goal_normalizer_desired_learns_from_the_pursued_goals_only(tmp_path):
    """goal_normalizer "desired" (the authors' _update_normalizer): without PGG every episode of
    the fixed-target task pursues the target, so the normaliser's mean is the target and its
    std the floor norm_eps; with PGG its mean and std are those of the goals cycles.csv says
    the cycles pursued, each cycle weighing rollouts x T. The default learns from the goals
    training sees, relabelled achieved goals included, which spread past the floor."""
    task = load_task("fetch-reach-far")
    config = tiny(task, epochs=1, cycles=3, goal_normalizer="desired")
    for method in ("her", "pgg"):
        cell = Cell(task, method, 2, config)
        try:
            cell.run_epoch()
            cell.write_files(tmp_path / method)
            normalizer = cell.agent.goal_normalizer
            cycles = pd.read_csv(tmp_path / method / "cycles.csv")
            pursued = cycles[[f"pursued_goal_{i}" for i in range(3)]].to_numpy()
            T = task.env.episode_length
            assert normalizer.count == len(cycles) * config.rollouts * T
            if method == "her":
                np.testing.assert_allclose(pursued, np.tile(cell.target, (len(cycles), 1)))
            else:
                assert np.ptp(pursued, axis=0).max() > 0  # PGG moved the goal
            std = np.sqrt(np.maximum(config.norm_eps**2, pursued.var(axis=0)))
            np.testing.assert_allclose(normalizer.mean, pursued.mean(axis=0), rtol=0, atol=1e-6)
            np.testing.assert_allclose(normalizer.std, std, rtol=1e-5, atol=1e-7)
        finally:
            cell.close()
    default = Cell(task, "her", 2, tiny(task, epochs=1, cycles=3))
    try:
        default.run_epoch()
        assert default.agent.goal_normalizer.std.min() > 2 * config.norm_eps
    finally:
        default.close()
