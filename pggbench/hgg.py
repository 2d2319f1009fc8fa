"""Hindsight Goal Generation (Ren, Dong, Zhou, Liu, Peng; NeurIPS 2019), for one fixed target.

HGG picks, before each collection, one goal per episode from the achieved trajectories of the
past, by a minimum-cost bipartite matching between the trajectories and the episodes' desired
goals. Matching trajectory i to desired goal g with initial achieved goal a0 costs

    min over t of ( d(ag_t, g) - (1 - gamma) * max_dis / L * V(s0, ag_t) ) + c * d(ag_0, a0)

and the chosen goal is the ag_t that attains the minimum. d is the task's distance (so it works
for rotations as well as positions), V the critic's value of the fixed start pursuing ag_t
(clipped to [-1/(1-gamma), 0]), max_dis the largest initial distance to the target (with a
fixed start and target: the initial distance itself), L = 5 and c = 3 as in HGG's code.

With one fixed target every desired goal is the same, so the matching returns distinct
trajectories, each with its best goal: the goals of the lowest costs, each a different
trajectory's. That is PGG (the nearest achieved goal) plus a value term (prefer what the agent
can reach) plus diversity (one goal per trajectory). The matching is scipy's
linear_sum_assignment.

Kept from HGG: the pool of up to 1,000 recent trajectories, only those whose achieved goal
moved more than 0.01, L, c and the cost. Dropped, so that HGG differs from the other methods by
its goals alone: its energy-based replay prioritisation (pggbench replays uniformly, as
baselines' HER and the paper do), its 50 episodes and 20 updates an episode per cycle (the
task's preset sets the budget of every method alike).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from pggbench.goals import GoalContext, Pursued, Stateless

POOL = 1000  # recent achieved trajectories considered
MIN_MOVE = 0.01  # a trajectory whose achieved goal moved less is left out (HGG's test)
L = 5.0  # weight of the value term: (1 - gamma) * max_dis / L
C = 3.0  # weight of the distance between initial achieved goals


def trajectory_costs(context: GoalContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(slots, best step, cost) of each trajectory in the pool: the cost of matching it to the
    target, and the step of its goal that attains it."""
    task, buffer, start, target = context.task, context.buffer, context.start, context.target
    slots = buffer.recent(POOL)
    if not len(slots):
        return slots, np.zeros(0, int), np.zeros(0)
    goals = buffer.achieved_goals[slots]  # (m, T+1, goal_dim)
    moved = task.distance(goals, goals[:, :1]).max(axis=1) > MIN_MOVE
    slots, goals = slots[moved], goals[moved]
    if not len(slots):
        return slots, np.zeros(0, int), np.zeros(0)
    m, steps, dim = goals.shape
    observations = np.broadcast_to(start.observation, (m * steps, start.observation.shape[0]))
    values = context.agent.value(observations, goals.reshape(-1, dim)).reshape(m, steps)
    max_dis = float(task.distance(start.achieved_goal, target))
    gamma = context.config.gamma
    per_step = buffer.target_distances[slots] - (1.0 - gamma) * max_dis / L * values
    best = np.argmin(per_step, axis=1)
    initial = C * task.distance(goals[:, 0], start.achieved_goal)
    return slots, best, per_step[np.arange(m), best] + initial


def match(costs: np.ndarray, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost matching of `episodes` copies of the target to trajectories (each used at
    most once): (episode indices, trajectory indices) of the matched pairs."""
    matrix = np.broadcast_to(costs[None, :], (episodes, len(costs)))
    return linear_sum_assignment(matrix)


class HGG(Stateless):
    def choose(self, context: GoalContext) -> Pursued | None:
        slots, best, costs = trajectory_costs(context)
        if not len(slots):
            return None  # nothing has moved yet: the target itself
        rows, cols = match(costs, context.episodes)
        goals = np.repeat(context.target[None], context.episodes, axis=0)
        distances = np.zeros(context.episodes)
        for episode, trajectory in zip(rows, cols):  # fewer trajectories: the rest, the target
            slot, step = slots[trajectory], best[trajectory]
            goals[episode] = context.buffer.achieved_goals[slot, step]
            distances[episode] = context.buffer.target_distances[slot, step]
        return Pursued(goals, distances)
