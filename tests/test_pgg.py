import numpy as np
import pytest

from pggbench.normalizer import Normalizer
from pggbench.pgg import choose_goal
from pggbench.quaternion import rotation_distance
from pggbench.replay import Episode, ReplayBuffer
from pggbench.task import load_task


def random_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rotation_buffer(rng, episodes=30):
    task = load_task("hand-egg-spin-z-easy")
    T = task.env.episode_length
    target = random_quaternions(rng, 1)[0]
    buffer = ReplayBuffer(task, 5, 4, 2, size=episodes * T, target=target)
    for _ in range(episodes):
        buffer.add(
            Episode(
                np.zeros((T + 1, 5), np.float32),
                random_quaternions(rng, T + 1),
                np.zeros((T, 2), np.float32),
                target,
                rng.random(T + 1) > 0.3,
            )
        )
    return task, buffer, target


def test_task_metric_choice_is_the_brute_force_argmin():
    task, buffer, target = rotation_buffer(np.random.default_rng(0))
    goals = buffer.achieved_goals.reshape(-1, 4)
    on_palm = buffer.on_palm.reshape(-1)
    # brute force, with the angle formula written out here
    angles = np.array([2 * np.arccos(min(1.0, abs(float(g @ target)))) for g in goals])
    for exclude, allowed in ((False, np.ones_like(on_palm)), (True, on_palm)):
        choice = choose_goal(buffer, target, "task", Normalizer(4), exclude_drops=exclude)
        best = np.flatnonzero(allowed)[np.argmin(angles[allowed])]
        np.testing.assert_array_equal(choice.goal, goals[best])
        assert choice.distance_to_target == pytest.approx(angles[best])
        assert rotation_distance(choice.goal, target) == pytest.approx(angles[best])


def test_normalized_metric_choice_is_the_brute_force_argmin():
    task, buffer, target = rotation_buffer(np.random.default_rng(1))
    normalizer = Normalizer(4)
    normalizer.update(
        np.random.default_rng(2).normal([0.5, 0, 0, 0], [0.2, 0.1, 0.3, 0.05], size=(1000, 4))
    )
    goals = buffer.achieved_goals.reshape(-1, 4)
    scaled = lambda x: np.clip((x - normalizer.mean) / normalizer.std, -5, 5)  # noqa: E731
    best = min(range(len(goals)), key=lambda i: np.linalg.norm(scaled(goals[i]) - scaled(target)))
    choice = choose_goal(buffer, target, "normalized", normalizer, exclude_drops=False)
    np.testing.assert_allclose(choice.goal, goals[best])


def test_before_any_data_the_target_is_pursued():
    task = load_task("hand-egg-spin-z-easy")
    target = np.array([0.0, 0.0, 0.0, 1.0])
    buffer = ReplayBuffer(task, 5, 4, 2, size=1000, target=target)
    choice = choose_goal(buffer, target, "task", Normalizer(4), exclude_drops=True)
    np.testing.assert_array_equal(choice.goal, target)
    assert choice.episode == -1


def test_all_dropped_falls_back_to_the_target():
    task, buffer, target = rotation_buffer(np.random.default_rng(3), episodes=2)
    buffer.on_palm[:] = False
    choice = choose_goal(buffer, target, "task", Normalizer(4), exclude_drops=True)
    np.testing.assert_array_equal(choice.goal, target)
