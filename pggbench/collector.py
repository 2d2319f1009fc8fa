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


def collect(envs: list[TaskEnv], agent: DDPG, goals: list[np.ndarray | None], T: int,
            rng: np.random.Generator, exploration: Exploration | None,
            threads: ThreadPoolExecutor | None = None) -> list[Episode]:
    """One episode per env, all envs in lockstep with one batched actor call a step.

    A goal of None pursues the goal the env sampled (multi-goal tasks). With a thread pool the
    envs step in parallel: MuJoCo releases the GIL while it integrates, and every env has its
    own model data, so the episodes are the same as without threads.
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
    act = agent.policy(desired)
    for t in range(T):
        u = act(obs[:, t])
        if exploration is not None:
            u = u + exploration.noise_eps * action_max * rng.standard_normal(u.shape)
            u = np.clip(u, -action_max, action_max)
            random = rng.uniform(-action_max, action_max, u.shape)
            u = np.where(rng.random((n, 1)) < exploration.random_eps, random, u)
        actions[:, t] = u
        if threads is None or n == 1:
            steps = [env.step(u[i]) for i, env in enumerate(envs)]
        else:
            steps = list(threads.map(lambda i: envs[i].step(u[i]), range(n)))
        for i, s in enumerate(steps):
            obs[i, t + 1], achieved[i, t + 1], on_palm[i, t + 1] = (
                s.observation, s.achieved_goal, s.on_palm)
    return [Episode(obs[i], achieved[i], actions[i], desired[i], on_palm[i]) for i in range(n)]
