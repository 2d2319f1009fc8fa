"""The authors' tasks (GitHub arielkuong/HER_PGG, gym_fixed_tasks) as pggbench builds them: the
start and target quaternions recomputed with MuJoCo's own functions from the numbers in their
XML and manipulate.py, their distance, and the egg on the palm after the settle."""

import math

import mujoco
import numpy as np
import pytest

from pggbench.env import TaskEnv, original_target
from pggbench.quaternion import env_rotation_distance, rotation_distance
from pggbench.task import load_task


def _euler(a, b, c):
    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.array([a, b, c], dtype=np.float64), "xyz")
    return q


def _axis_angle(axis, angle):
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.array(axis, dtype=np.float64), angle)
    return q


def _mul(a, b):
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, a, b)
    return q


def _joint_quat(env, name):
    raw = env.raw
    address = raw.model.joint(name).qposadr[0]
    return raw.data.qpos[address + 3:address + 7].copy()


@pytest.mark.parametrize("name, turn", [("hand-egg-rotate-fixed-easy", math.pi * 0.33),
                                        ("hand-egg-rotate-fixed-hard", math.pi * 0.999),
                                        ("hand-egg-rotate-fixed-easy-dense", math.pi * 0.33),
                                        ("hand-egg-rotate-fixed-hard-dense", math.pi * 0.999)])
def test_the_egg_starts_and_its_target_turns_as_in_the_authors_xml_and_manipulate_py(name, turn):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    try:
        # the initial state the env's reset starts from: manipulate_egg.xml's body orientations
        raw = env.raw
        obj = raw.model.joint("object:joint").qposadr[0]
        tgt = raw.model.joint("target:joint").qposadr[0]
        np.testing.assert_allclose(raw.initial_qpos[obj + 3:obj + 7], _euler(-1, 1, 0), atol=1e-12)
        np.testing.assert_allclose(raw.initial_qpos[tgt + 3:tgt + 7],
                                   _axis_angle([0, 1, 0], 1.57), atol=1e-12)
        first = env.reset()
        # _sample_goal: quat_mul(target joint's quaternion, rotation about x), after the settle
        expected = _mul(_joint_quat(env, "target:joint"), _axis_angle([1, 0, 0], turn))
        np.testing.assert_allclose(original_target(task, first), expected, atol=1e-12)
        # the target joint does not turn while the hand settles
        np.testing.assert_allclose(_joint_quat(env, "target:joint"), _axis_angle([0, 1, 0], 1.57),
                                   atol=1e-12)
    finally:
        env.close()


def test_the_tilted_egg_is_on_the_palm_after_the_settle():
    task = load_task("hand-egg-rotate-fixed-easy")
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        centre = env.raw.data.site("object:center").xpos
        assert first.on_palm and centre[2] > 0.04
        # settled, not where the XML put it: it fell from z = 0.2 onto the palm, and tipped
        assert centre[2] < 0.19
        assert rotation_distance(first.achieved_goal, _euler(-1, 1, 0)) > 0.01
        # and it stays there when the hand does nothing for a whole episode
        for _ in range(task.env.episode_length):
            step = env.step(np.zeros(env.action_dim))
        assert step.on_palm
    finally:
        env.close()


def test_the_authors_distance_has_no_abs_and_the_true_angle_does():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 4))
    b = rng.normal(size=(50, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    # the authors' formula on MuJoCo's product: 2*arccos(clip(w of a * conj(b)))
    expected = []
    for qa, qb in zip(a, b):
        conj = qb * np.array([1, -1, -1, -1])
        expected.append(2 * math.acos(max(-1.0, min(1.0, _mul(qa, conj)[0]))))
    np.testing.assert_allclose(env_rotation_distance(a, b), expected, atol=1e-9)
    # q and -q: one orientation, 2 pi apart by their distance, 0 by the true angle
    np.testing.assert_allclose(env_rotation_distance(a, -a), 2 * math.pi, atol=1e-6)
    np.testing.assert_allclose(rotation_distance(a, -a), 0.0, atol=1e-6)


def test_the_hard_egg_starts_farther_than_pi_by_the_authors_distance():
    # the settled egg against the Hard target: 3.49 rad by their distance, 2.80 by the true
    # angle; the sparse reward and success are theirs
    task = load_task("hand-egg-rotate-fixed-hard")
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        target = original_target(task, first)
        d = float(task.distance(first.achieved_goal, target))
        assert d == pytest.approx(float(env_rotation_distance(first.achieved_goal, target)))
        assert d > math.pi > float(rotation_distance(first.achieved_goal, target))
        assert task.reward(target, target) == 0.0 and task.reward(-target, target) == -1.0
    finally:
        env.close()


@pytest.mark.parametrize("name, turn", [("hand-block-rotate-fixed-easy", math.pi * 0.33),
                                        ("hand-block-rotate-fixed-hard", math.pi * 0.999)])
def test_the_block_target_turns_the_stock_target_joint_about_x(name, turn):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        # gym's stock manipulate_block.xml: the target body is not turned
        np.testing.assert_allclose(_joint_quat(env, "target:joint"), [1, 0, 0, 0], atol=1e-12)
        expected = _axis_angle([1, 0, 0], turn)
        np.testing.assert_allclose(original_target(task, first), expected, atol=1e-12)
    finally:
        env.close()


def test_the_authors_dense_reward_is_minus_their_distance():
    task = load_task("hand-egg-rotate-fixed-easy-dense")
    goal = _axis_angle([0, 0, 1], 0.0)
    achieved = np.stack([_axis_angle([0, 0, 1], a) for a in (0.0, 1.0, 3.0)] + [-goal])
    np.testing.assert_allclose(task.reward(achieved, goal), [0.0, -1.0, -3.0, -2 * math.pi],
                               atol=1e-6)
