"""The env stage: a gymnasium-robotics env seen through a task.

The env only moves the world. Which goal an episode pursues is the collector's business (PGG
changes it every cycle), so this wrapper hands out observations and achieved goals, never
rewards: the reward is the task's, computed from the achieved goal and whatever goal is pursued.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import mujoco
import numpy as np

# gymnasium-robotics prints a notice about Adroit reward functions to stderr at import; pggbench
# uses no Adroit env, and the notice would break the one-line error contract of the CLI.
with contextlib.redirect_stderr(io.StringIO()):
    import gymnasium_robotics

    # The env modules keep the ImportError of mujoco_py (MUJOCO_PY_IMPORT_ERROR), whose
    # traceback holds every frame of the stack that imported them: imported first by an env
    # made inside a training cell, they would keep that cell (its 2 GB replay buffer at the
    # authors' budget) alive for the rest of its worker process. Imported here, the frames they
    # keep are this import's.
    import gymnasium_robotics.envs.robot_env  # noqa: F401

from pggbench.quaternion import about_axis, multiply
from pggbench.task import Task, TaskError

gym.register_envs(gymnasium_robotics)


@dataclass
class Step:
    observation: np.ndarray
    achieved_goal: np.ndarray
    on_palm: bool
    env_goal: np.ndarray  # the goal the env itself sampled (used only by multi-goal tasks)
    # after a real reset: the quaternion of the task's target.relative_to joint, if it names one
    reference: np.ndarray | None = None


class TaskEnv:
    """One env instance with the task's fixed start, goal extraction and drop check."""

    def __init__(self, task: Task, seed: int):
        self.task = task
        # unwrapped: episodes have the task's own fixed length, and the wrappers' checks cost time.
        # Any: its model, data and _get_obs are gymnasium-robotics' MujocoEnv's, not gym.Env's
        self._env: Any = cast(Any, gym.make(task.env.id, **task.env.kwargs).unwrapped)
        self._seed: int | None = seed
        self._drop_site = None
        if task.drop is not None:
            site_id = mujoco.mj_name2id(self._env.model, mujoco.mjtObj.mjOBJ_SITE, task.drop.site)
            if site_id < 0:
                raise ValueError(
                    f"task {task.name}: drop.site '{task.drop.site}' is not in the model"
                )
            self._drop_site = site_id
        self._fast = _HandStepper(self._env) if _HandStepper.fits(self._env) else None
        _raise_gripper(self._env, task)
        _turn_initial_state(self._env, task)
        self._start = _fixed_joints(self._env, task)  # [(qpos slice, dof slice, values)]
        self._start_state: np.ndarray | None = None  # the first reset's state, to restore
        self._stream_after_reset: dict | None = None  # load_state_dict's
        space = self._env.observation_space
        self.observation_dim = int(space["observation"].shape[0])
        self.goal_dim = (
            4 if task.goal.kind == "orientation" else int(space["achieved_goal"].shape[0])
        )
        self.action_dim = int(self._env.action_space.shape[0])
        self.action_max = float(self._env.action_space.high[0])

    @property
    def raw(self):
        """The gymnasium-robotics env underneath (unwrapped): its MuJoCo model and data, for
        meters that time the physics alone (pggbench bench)."""
        return self._env

    @property
    def fixed_start(self) -> bool:
        """Every reset puts the simulation in one and the same state, whatever came before, and
        a step is a function of that state and the action alone: episodes given the same
        actions are the same to the last bit. True only for the envs whose reset and step have
        been read for it: the hand with both randomisations off on pggbench's own stepper (a
        reset after the first copies MuJoCo's whole integration state of the first), and a
        Fetch env without an object (its reset is mj_resetData and the initial qpos, qvel;
        the object envs draw the object's position, unless the task's [start] sets it). The env's
        random stream still draws the env's own goal at a reset, which single-goal tasks
        ignore."""
        if self._fast is not None:
            return self.task.single_goal and self._fast.fixed_start
        from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv

        if not isinstance(self._env, MujocoFetchEnv):
            return False
        # an object env's reset draws only the object's x, y; a [start] of the object fixes it
        start = self.task.start
        return not self._env.has_object or (start is not None and "object0:joint" in start.joints)

    def _goal_of(self, raw: np.ndarray) -> np.ndarray:
        if self.task.goal.kind == "orientation":
            return np.asarray(raw[3:7], dtype=np.float64)
        return np.asarray(raw, dtype=np.float64)

    def _on_palm(self) -> bool:
        if self._drop_site is None:
            return True
        assert self.task.drop is not None  # _drop_site is set from it
        return bool(self._env.data.site_xpos[self._drop_site][2] > self.task.drop.min_height)

    def _step_of(self, obs: dict) -> Step:
        return Step(
            observation=np.asarray(obs["observation"], dtype=np.float32),
            achieved_goal=self._goal_of(obs["achieved_goal"]),
            on_palm=self._on_palm(),
            env_goal=self._goal_of(obs["desired_goal"]),
        )

    def reset(self) -> Step:
        """The env's reset, then the task's [start]. Where every reset ends in the same state
        (fixed_start, single goal), resets after the first restore the first one's MuJoCo
        integration state instead: the same state to the bit, without the settling physics."""
        model, data = self._env.model, self._env.data
        if self._start_state is not None:
            mujoco.mj_setState(model, data, self._start_state, _STATE)
            mujoco.mj_forward(model, data)
            return self._observe()
        options = self.task.env.reset_options or None
        obs, _ = self._env.reset(seed=self._seed, options=options)
        self._seed = None  # seed once; later resets continue the env's own stream
        if self._stream_after_reset is not None:  # see load_state_dict
            self._env.np_random.bit_generator.state = self._stream_after_reset
            self._stream_after_reset = None
        if self._start:
            for qpos, qvel, values in self._start:
                data.qpos[qpos], data.qvel[qvel] = values, 0.0
            mujoco.mj_forward(model, data)
            obs = self._env._get_obs()
        first = self._step_of(obs)
        first.reference = self._reference()
        self._env_goal = first.env_goal  # the env samples its goal at reset only
        if self.task.single_goal and self.fixed_start:
            self._start_state = np.empty(mujoco.mj_stateSize(model, _STATE))
            mujoco.mj_getState(model, data, self._start_state, _STATE)
        return first

    def _reference(self) -> np.ndarray | None:
        """The quaternion the task's target turns, where it names a joint (target.relative_to):
        that joint's after the env's reset, as the authors' _sample_goal reads target:joint."""
        name = self.task.target.relative_to
        if name is None:
            return None
        address = _free_joint_qpos(self._env.model, self.task, name, "target.relative_to")
        return self._env.data.qpos[address + 3 : address + 7].copy()

    def _observe(self) -> Step:
        if self._fast is not None:
            observation, achieved = self._fast.observe()
            return Step(observation, self._goal_of(achieved), self._on_palm(), self._env_goal)
        step = self._step_of(self._env._get_obs())
        step.env_goal = self._env_goal  # the goal the env drew at its last real reset
        return step

    def step(self, action: np.ndarray) -> Step:
        if self._fast is not None:
            observation, achieved = self._fast.step(action)
            return Step(observation, self._goal_of(achieved), self._on_palm(), self._env_goal)
        obs, *_ = self._env.step(action)
        return self._step_of(obs)

    def state_dict(self) -> dict:
        """What the next episodes depend on: every episode starts with a reset, so the env's
        random stream (and whether it was seeded yet), not its physics state."""
        return {"seed": self._seed, "np_random": self._env.np_random.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        """The env as state_dict() saw it. Where resets restore the first one's state, they
        draw nothing from the env's stream; a resumed env has no such state yet, so its first
        reset is the env's own and then gives back what it drew: the stream goes on as in an
        env that never stopped, and so do its later checkpoints."""
        self._seed = state["seed"]
        self._env.np_random.bit_generator.state = state["np_random"]
        restores = self._seed is None and self.task.single_goal and self.fixed_start
        self._stream_after_reset = state["np_random"] if restores else None

    def close(self) -> None:
        self._env.close()


_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # all that a step depends on


def _free_joint_qpos(model, task: Task, name: str, field: str) -> int:
    """qpos address of the free joint `name`; a ValueError of one line if it is none."""
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if joint < 0 or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        ]
        raise ValueError(
            f"task {task.name}: {field} '{name}' is not a free joint of "
            f"{task.env.id}; its free joints: {', '.join(names)}"
        )
    return int(model.jnt_qposadr[joint])


def _turn_initial_state(env, task: Task) -> None:
    """The task's start.orientations, written into the env's initial state (the qpos its reset
    starts from, before it lets the hand settle): what a body's euler or axisangle in the XML
    does, without editing gymnasium-robotics' files."""
    if task.start is None or not task.start.orientations:
        return
    if not hasattr(env, "initial_qpos"):
        raise ValueError(
            f"task {task.name}: start.orientations needs a gymnasium-robotics "
            f"MuJoCo env with an initial state; {task.env.id} has none"
        )
    for name, orientation in task.start.orientations.items():
        address = _free_joint_qpos(env.model, task, name, "start.orientations")
        env.initial_qpos[address + 3 : address + 7] = orientation.quaternion()


def _raise_gripper(env, task: Task) -> None:
    """The task's start.gripper_raise: the Fetch env's own setup (MujocoFetchEnv._env_setup)
    run again from fresh data and start.setup_qpos, with the gripper's target that much higher,
    and what the constructor keeps of a setup kept again: the initial time, qpos and qvel every
    reset starts from (RobotEnv._initialize_simulation); _env_setup itself stores
    initial_gripper_xpos and height_offset. The authors' fix_task raises it so."""
    if task.start is None or task.start.gripper_raise is None:
        return
    from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv

    if not isinstance(env, MujocoFetchEnv):
        raise ValueError(
            f"task {task.name}: start.gripper_raise needs a gymnasium-robotics "
            f"Fetch env (MujocoFetchEnv); {task.env.id} is none"
        )
    _joint_values(env, task, task.start.setup_qpos, "start.setup_qpos")  # names and sizes
    mujoco.mj_resetData(env.model, env.data)  # what a new MjData is, as the constructor's setup
    height = env.gripper_extra_height
    env.gripper_extra_height = height + task.start.gripper_raise
    try:
        env._env_setup(
            initial_qpos={
                name: np.atleast_1d(np.asarray(value, dtype=np.float64))
                for name, value in task.start.setup_qpos.items()
            }
        )
    finally:
        env.gripper_extra_height = height  # the env's own constant; only the setup reads it
    env.initial_time = env.data.time
    env.initial_qpos = np.copy(env.data.qpos)
    env.initial_qvel = np.copy(env.data.qvel)


def _fixed_joints(env, task: Task) -> list[tuple[slice, slice, np.ndarray]]:
    """The task's [start] joints as (qpos slice, qvel slice, values) of the env's model."""
    if task.start is None or not task.start.joints:
        return []
    return _joint_values(env, task, task.start.joints, "start.joints")


def _joint_values(
    env, task: Task, joints: dict, field: str
) -> list[tuple[slice, slice, np.ndarray]]:
    """joint name -> qpos as (qpos slice, qvel slice, values) of the env's model; a joint name
    not in the model, or values of the wrong size for the joint, is a ValueError of one line."""
    model = env.model
    sizes = {
        mujoco.mjtJoint.mjJNT_FREE: (7, 6),
        mujoco.mjtJoint.mjJNT_BALL: (4, 3),
        mujoco.mjtJoint.mjJNT_SLIDE: (1, 1),
        mujoco.mjtJoint.mjJNT_HINGE: (1, 1),
    }
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    fixed = []
    for name, values in joints.items():
        values = np.atleast_1d(np.asarray(values, dtype=np.float64))
        if name not in names:
            raise ValueError(
                f"task {task.name}: {field} '{name}' is not a joint of "
                f"{task.env.id}; its joints: {', '.join(n for n in names if n)}"
            )
        joint = names.index(name)
        n_qpos, n_dof = sizes[mujoco.mjtJoint(model.jnt_type[joint])]
        if len(values) != n_qpos:
            raise ValueError(
                f"task {task.name}: {field} '{name}' takes {n_qpos} values "
                f"(its qpos), not {len(values)}"
            )
        qpos, dof = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        fixed.append((slice(qpos, qpos + n_qpos), slice(dof, dof + n_dof), values))
    return fixed


def original_target(task: Task, initial: Step) -> np.ndarray | None:
    """The task's original target goal; None for multi-goal tasks (the env's goal each episode)."""
    spec = task.target
    if spec.from_env:
        return None
    if spec.goal is not None:
        return np.asarray(spec.goal, dtype=np.float64)
    # the initial orientation, or the joint's the task names (the authors' target:joint), turned
    # about a world axis, q(axis, angle) * q, or about the body's own axis, q * q(axis, angle)
    turned = initial.achieved_goal if spec.relative_to is None else initial.reference
    if turned is None:
        raise ValueError(
            f"task {task.name}: target.relative_to needs the joint's quaternion "
            "after a reset (TaskEnv.reset)"
        )
    assert spec.axis is not None and spec.angle is not None  # the task's one other way
    turn = about_axis(spec.axis, spec.angle)
    target = multiply(turn, turned) if spec.frame == "world" else multiply(turned, turn)
    return target / np.linalg.norm(target)


class _HandStepper:
    """gymnasium-robotics' Shadow Hand step without its per-name joint look-ups.

    The same arithmetic as MujocoHandEnv._set_action (absolute control), mj_step with the env's
    substeps and ManipulateEnv._get_obs, on joint addresses looked up once; it skips the env's
    reward and success checks against its own (ignored) goal. tests/test_env.py checks that its
    observations equal the env's own step for the same actions.
    """

    @staticmethod
    def fits(env) -> bool:
        from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate import (
            MujocoManipulateEnv,
        )

        return isinstance(env, MujocoManipulateEnv) and not env.relative_control

    def __init__(self, env):
        self._mujoco, self.model, self.data, self.n_substeps = (
            mujoco,
            env.model,
            env.data,
            env.n_substeps,
        )
        model = env.model
        ctrlrange = model.actuator_ctrlrange
        self.low, self.high = ctrlrange[:, 0].copy(), ctrlrange[:, 1].copy()
        self.center = (self.high + self.low) / 2.0
        self.half_range = (self.high - self.low) / 2.0
        robot = [name for name in env._model_names.joint_names if name.startswith("robot")]
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in robot]
        self.robot_qpos = model.jnt_qposadr[ids].copy()  # all hinges: one qpos, one dof each
        self.robot_qvel = model.jnt_dofadr[ids].copy()
        obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object:joint")
        self.obj_qpos = slice(model.jnt_qposadr[obj], model.jnt_qposadr[obj] + 7)
        self.obj_qvel = slice(model.jnt_dofadr[obj], model.jnt_dofadr[obj] + 6)
        self.action_low, self.action_high = env.action_space.low, env.action_space.high
        self._control = np.empty(model.nu)
        # the observation's parts, in ManipulateEnv._get_obs' order
        sizes = [len(self.robot_qpos), len(self.robot_qvel), 6, 7]  # object: 6 dofs, 7 qpos
        ends = np.cumsum(sizes)
        self.observation_parts = [slice(end - size, end) for size, end in zip(sizes, ends)]
        self.observation_dim = int(ends[-1])
        # with both randomisations off every reset settles into the same state
        self.fixed_start = not (env.randomize_initial_position or env.randomize_initial_rotation)

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        qpos, qvel = self.data.qpos, self.data.qvel
        achieved = qpos[self.obj_qpos].copy()
        observation = np.empty(self.observation_dim, np.float32)
        parts = self.observation_parts
        observation[parts[0]] = qpos[self.robot_qpos]
        observation[parts[1]] = qvel[self.robot_qvel]
        observation[parts[2]] = qvel[self.obj_qvel]
        observation[parts[3]] = achieved
        return observation, achieved

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        control = self._control  # the env's two clips and its scaling, without temporaries
        np.clip(action, self.action_low, self.action_high, out=control)
        np.multiply(control, self.half_range, out=control)
        np.add(self.center, control, out=control)
        np.clip(control, self.low, self.high, out=self.data.ctrl)
        self._mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        return self.observe()


_DIMENSIONS: dict[str, tuple[int, int, int]] = {}  # a task's JSON -> its env's sizes


def dimensions(task: Task) -> tuple[int, int, int]:
    """(observation, goal, action) sizes of the task's env: probe's, or the env built once
    here; the errors are probe's."""
    key = task.model_dump_json()
    if key not in _DIMENSIONS:
        probe(task)
    return _DIMENSIONS[key]


def probe(task: Task) -> float | None:
    """Build the task's env and reset it once (seed 0): the distance from the initial achieved
    goal to the original target (None for multi-goal tasks). Whatever the env refuses (an id
    gymnasium does not know, kwargs its constructor rejects, a drop site not in the model) is a
    TaskError of one line, raised before a run writes anything."""
    try:
        env = TaskEnv(task, seed=0)
    except gym.error.Error as err:  # unknown id, unregistered namespace, deprecated version
        raise TaskError(f"task {task.name}: env.id '{task.env.id}': {err}") from None
    except TypeError as err:  # the constructor refuses a keyword
        raise TaskError(
            f"task {task.name}: env.kwargs {task.env.kwargs} are refused by {task.env.id}: {err}"
        ) from None
    except ValueError as err:
        raise TaskError(str(err)) from None
    _DIMENSIONS[task.model_dump_json()] = (env.observation_dim, env.goal_dim, env.action_dim)
    try:
        first = env.reset()
        target = original_target(task, first)
        return None if target is None else float(task.distance(first.achieved_goal, target))
    except (TypeError, ValueError) as err:  # e.g. reset options the env refuses
        raise TaskError(
            f"task {task.name}: the env's reset fails: {type(err).__name__}: {err}"
        ) from None
    finally:
        env.close()
