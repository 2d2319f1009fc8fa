import math

import gymnasium
import mujoco
import numpy as np
import pytest

from pggbench.env import TaskEnv, original_target
from pggbench.task import load_task


@pytest.fixture(scope="module")
def easy():
    task = load_task("hand-egg-spin-z-easy")
    env = TaskEnv(task, seed=0)
    yield task, env
    env.close()


def test_every_episode_starts_in_the_same_state(easy):
    task, env = easy
    first = env.reset()
    # the egg's quaternion with both randomisations off, as measured with gymnasium-robotics
    # 1.4.2 directly (gym.make("HandManipulateEggRotate-v1", randomize_initial_*=False).reset())
    np.testing.assert_allclose(first.achieved_goal, [0.9987, 0.048, -0.014, 0.013], atol=2e-3)
    for _ in range(3):
        env.step(np.random.default_rng(0).uniform(-1, 1, 20))
    again = TaskEnv(task, seed=123).reset()
    np.testing.assert_allclose(env.reset().observation, first.observation, atol=1e-6)
    np.testing.assert_allclose(again.observation, first.observation, atol=1e-6)


@pytest.mark.parametrize(
    "name, angle", [("hand-egg-spin-z-easy", math.pi / 2), ("hand-egg-spin-z-hard", math.pi)]
)
def test_target_is_the_initial_orientation_turned_about_world_z(name, angle):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    first = env.reset()
    target = original_target(task, first)
    assert task.distance(first.achieved_goal, target) == pytest.approx(angle, abs=1e-6)

    # rotate the egg's long axis (body z) by both quaternions, independently of pggbench
    def long_axis(q):
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        return m.reshape(3, 3)[:, 2]

    a, b = long_axis(first.achieved_goal), long_axis(target)
    turned = np.array(
        [
            math.cos(angle) * a[0] - math.sin(angle) * a[1],
            math.sin(angle) * a[0] + math.cos(angle) * a[1],
            a[2],
        ]
    )
    np.testing.assert_allclose(b, turned, atol=1e-6)
    env.close()


def test_drop_is_the_egg_centre_below_four_centimetres(easy):
    task, env = easy
    assert env.reset().on_palm
    raw = env._env
    joint = raw.model.joint("object:joint")
    raw.data.qpos[joint.qposadr[0] + 2] = 0.0  # put the egg on the floor, under the palm
    mujoco.mj_forward(raw.model, raw.data)
    site = raw.data.site("object:center").xpos
    assert site[2] < 0.04 and not env._on_palm()


def test_goal_dims(easy):
    _, env = easy
    assert (env.observation_dim, env.goal_dim, env.action_dim) == (61, 4, 20)


def test_fast_hand_step_equals_gymnasium_robotics_step():
    task = load_task("hand-egg-spin-z-easy")
    fast, reference = TaskEnv(task, seed=0), TaskEnv(task, seed=0)
    assert fast._fast is not None
    reference._fast = None  # the env's own public reset and step
    rng = np.random.default_rng(0)
    for _episode in range(3):  # the first reset is the env's; later ones restore its state
        a, b = fast.reset(), reference.reset()
        reference._start_state = None  # the reference resets through the env every time
        assert fast._start_state is not None
        np.testing.assert_array_equal(a.observation, b.observation)
        for _ in range(60):
            action = rng.uniform(-1.2, 1.2, 20)  # also out of range: both clip
            a, b = fast.step(action), reference.step(action)
            np.testing.assert_array_equal(a.observation, b.observation)
            np.testing.assert_array_equal(a.achieved_goal, b.achieved_goal)
            assert a.on_palm == b.on_palm
    # the sparse reward against gymnasium-robotics' own, for goals 0.05 and 0.2 rad away (small
    # angles, where its 2*arccos(w) without abs() agrees with the true angle)
    raw = reference._env
    pose = np.concatenate([[1.0, 0.9, 0.2], a.achieved_goal])
    for angle, expected in ((0.05, 0.0), (0.2, -1.0)):
        turned = np.zeros(4)
        mujoco.mju_mulQuat(turned, [np.cos(angle / 2), 0, np.sin(angle / 2), 0], a.achieved_goal)
        goal = np.concatenate([pose[:3], turned])
        assert raw.compute_reward(pose, goal, {}) == expected
        assert task.reward(a.achieved_goal, turned) == expected


FIXED_FETCH = ["fetch-push-fixed", "fetch-pick-and-place-fixed", "fetch-slide-fixed"]


@pytest.mark.parametrize("name", FIXED_FETCH)
def test_a_fetch_start_table_starts_every_episode_in_the_same_state(name):
    task = load_task(name)
    start = np.asarray(task.start.joints["object0:joint"])
    env, other = TaskEnv(task, seed=0), TaskEnv(task, seed=7)
    assert env.fixed_start
    first = env.reset()
    np.testing.assert_array_equal(first.achieved_goal, start[:3])  # the object is where it is set
    # what gymnasium-robotics itself observes after its own reset and the same qpos set by its
    # own utilities: the observation pggbench hands out
    raw = gymnasium.make(task.env.id).unwrapped
    raw.reset(seed=0)
    raw._utils.set_joint_qpos(raw.model, raw.data, "object0:joint", start)
    raw._utils.set_joint_qvel(raw.model, raw.data, "object0:joint", np.zeros(6))
    mujoco.mj_forward(raw.model, raw.data)
    own = raw._get_obs()
    np.testing.assert_array_equal(first.observation, own["observation"].astype(np.float32))
    np.testing.assert_array_equal(first.achieved_goal, own["achieved_goal"])
    rng = np.random.default_rng(0)
    for _ in range(3):  # after moving the world, every reset (a restored state) is the first
        for _ in range(20):
            env.step(rng.uniform(-1, 1, env.action_dim))
        again = env.reset()
        np.testing.assert_array_equal(again.observation, first.observation)
        np.testing.assert_array_equal(again.achieved_goal, first.achieved_goal)
    np.testing.assert_array_equal(other.reset().observation, first.observation)  # any seed
    # and the episodes that follow a restored start are those that follow the env's own reset
    fresh = TaskEnv(task, seed=3)
    fresh.reset()
    actions = rng.uniform(-1, 1, (30, env.action_dim))
    env.reset()
    for action in actions:
        a, b = env.step(action), fresh.step(action)
        np.testing.assert_array_equal(a.observation, b.observation)
    for e in (env, other, fresh):
        e.close()
    raw.close()


def test_without_a_start_table_the_fetch_object_start_is_random():
    """What [start] is for: FetchPush draws the block's start at every reset."""
    task = load_task("fetch-push-fixed").model_copy(update={"start": None})
    env = TaskEnv(task, seed=0)
    assert not env.fixed_start
    starts = {tuple(env.reset().achieved_goal[:2]) for _ in range(5)}
    assert len(starts) == 5
    env.close()


@pytest.mark.parametrize(
    "name, angle", [("hand-block-spin-z-easy", math.pi / 2), ("hand-block-spin-z-hard", math.pi)]
)
def test_block_tasks_turn_the_cube_about_world_z_from_one_start(name, angle):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    assert env.fixed_start and env.reset().on_palm
    first = env.reset()
    target = original_target(task, first)
    # the angle between the two orientations, from mujoco's own quaternion arithmetic
    difference, velocity = np.zeros(4), np.zeros(3)
    mujoco.mju_negQuat(difference, first.achieved_goal)
    mujoco.mju_mulQuat(difference, target, difference)
    mujoco.mju_quat2Vel(velocity, difference, 1.0)
    np.testing.assert_allclose(velocity / np.linalg.norm(velocity), [0, 0, 1], atol=1e-6)
    assert np.linalg.norm(velocity) == pytest.approx(angle, abs=1e-6)
    assert TaskEnv(task, seed=5).reset().observation.tolist() == first.observation.tolist()
    env.close()


@pytest.mark.parametrize("name", ["hand-egg-spin-z-easy", "fetch-reach-far", "fetch-push-fixed"])
def test_a_resumed_env_goes_on_with_the_random_stream_of_one_that_never_stopped(name):
    """Resets after the first restore its state and draw nothing from the env's stream, while a
    resumed env's first reset is the env's own: it gives its draws back, so the streams, and
    the checkpoints that hold them, stay equal."""
    task = load_task(name)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (3, 5, TaskEnv(task, seed=0).action_dim))
    never, stopped = TaskEnv(task, seed=0), TaskEnv(task, seed=0)
    for env in (never, stopped):
        for episode in actions[:2]:
            env.reset()
            for action in episode:
                env.step(action)
    resumed = TaskEnv(task, seed=0)
    resumed.load_state_dict(stopped.state_dict())
    seen = []
    for env in (never, resumed):
        first = env.reset()
        seen.append(
            [first.observation.tolist()] + [env.step(a).observation.tolist() for a in actions[2]]
        )
    assert seen[0] == seen[1]
    assert resumed.state_dict() == never.state_dict()
    for env in (never, stopped, resumed):
        env.close()
