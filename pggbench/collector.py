"""The collector stage: run episodes in a few envs at once, pursuing a given goal.

Training episodes explore (Gaussian noise plus epsilon-random actions, as in baselines' HER);
evaluation episodes act deterministically and always pursue the original target.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pggbench.ddpg import DDPG
from pggbench.env import TaskEnv
from pggbench.replay import Episode


@dataclass
class Exploration:
    noise_eps: float  # std of the Gaussian action noise, as a share of the action range
    random_eps: float  # probability of a uniformly random action instead


def collect(
    envs: list[TaskEnv],
    agent: DDPG,
    goals: list[np.ndarray | None],
    T: int,
    rng: np.random.Generator,
    exploration: Exploration | None,
    threads: ThreadPoolExecutor | None = None,
    replicas: bool = False,
) -> list[Episode]:
    """One episode per env, all envs in lockstep with one batched actor call a step.

    A goal of None pursues the goal the env sampled (multi-goal tasks). With a thread pool the
    envs step in parallel: MuJoCo releases the GIL while it integrates, and every env has its
    own model data, so the episodes are the same as without threads.

    replicas: the envs start in one state and step deterministically (TaskEnv.fixed_start).
    Then, without exploration, an env that starts where the first one does and pursues the same
    goal is given the first env's action as long as the batched actor gives it that action, to
    the last bit, so its episode is the first env's and it is not stepped. The actor still sees
    the whole batch, as without replicas: its kernels may round a batch of one differently from
    a batch of two. Should an env's action ever differ, it catches up by replaying the first
    env's actions, and steps on its own from there. The episodes are the same either way.
    """
    n = len(envs)
    first = [env.reset() for env in envs]
    desired = np.stack([g if g is not None else s.env_goal for g, s in zip(goals, first)])
    obs = np.zeros((n, T + 1, envs[0].observation_dim), np.float32)
    achieved = np.zeros((n, T + 1, envs[0].goal_dim), np.float64)
    on_palm = np.zeros((n, T + 1), bool)
    actions = np.zeros((n, T, envs[0].action_dim), np.float32)
    for i, s in enumerate(first):
        obs[i, 0], achieved[i, 0], on_palm[i, 0] = s.observation, s.achieved_goal, s.on_palm
    action_max = envs[0].action_max
    # the envs that are the first env's replicas so far: not stepped, their rows copied
    followers = [
        i
        for i in range(1, n)
        if replicas
        and exploration is None
        and np.array_equal(desired[i], desired[0])
        and np.array_equal(obs[i, 0], obs[0, 0])
        and np.array_equal(achieved[i, 0], achieved[0, 0])
        and on_palm[i, 0] == on_palm[0, 0]
    ]
    leader: list[np.ndarray] = []  # the first env's actions, as it was given them
    act = agent.policy(desired)
    for t in range(T):
        u = act(obs[:, t])
        if exploration is not None:
            u = u + exploration.noise_eps * action_max * rng.standard_normal(u.shape)
            u = np.clip(u, -action_max, action_max)
            random = rng.uniform(-action_max, action_max, u.shape)
            u = np.where(rng.random((n, 1)) < exploration.random_eps, random, u)
        actions[:, t] = u
        if followers:
            for i in [i for i in followers if not np.array_equal(u[i], u[0])]:
                for action in leader:  # to where the first env is now, as a replica would be
                    envs[i].step(action)
                followers.remove(i)
            leader.append(u[0].copy())
        stepping = [i for i in range(n) if i not in followers]
        if threads is None or len(stepping) == 1:
            steps = [envs[i].step(u[i]) for i in stepping]
        else:
            steps = list(threads.map(lambda i, u=u: envs[i].step(u[i]), stepping))
        for i, s in zip(stepping, steps):
            obs[i, t + 1], achieved[i, t + 1], on_palm[i, t + 1] = (
                s.observation,
                s.achieved_goal,
                s.on_palm,
            )
        for i in followers:
            obs[i, t + 1], achieved[i, t + 1], on_palm[i, t + 1] = (
                obs[0, t + 1],
                achieved[0, t + 1],
                on_palm[0, t + 1],
            )
    return [Episode(obs[i], achieved[i], actions[i], desired[i], on_palm[i]) for i in range(n)]
