"""Progressive Goal Generation (Kuang, Vogiatzis, Faria).

The paper: "Among all achieved goals of the agent's past trajectories, PGG simply selects the
achieved goal that has the minimal distance to the original target goal, which will be the new
target goal for the next data collection."

"All achieved goals of the past trajectories" are every time step's achieved goal of the
episodes in the replay buffer: 1e6 transitions hold the last 10,000 episodes of 100 steps, the
last 100 epochs of the paper preset, so a longer run forgets its oldest goals as the learner
does. Before any data exists the agent pursues the original target. The choice costs about
2 ms with the task metric on 1e6 stored goals (distances are cached when an episode is stored)
and about 25 ms with the normalized one (all recomputed, as the normaliser moves).

The distance is the task's own metric ('task', the default) or the Euclidean distance of the
goal vectors after the running goal normaliser ('normalized', the paper's "normalized
difference of the two goal vectors").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pggbench.goals import GoalContext, Pursued, Stateless
from pggbench.normalizer import Normalizer
from pggbench.replay import ReplayBuffer

PGG_DISTANCES = ("task", "normalized")


@dataclass
class GoalChoice:
    goal: np.ndarray
    distance_to_target: float  # in the task's metric, whatever metric chose it
    episode: int  # buffer slot and step it was achieved at (-1 before any data)
    step: int


def choose_goal(
    buffer: ReplayBuffer,
    target: np.ndarray,
    metric: str,
    goal_normalizer: Normalizer,
    exclude_drops: bool,
    goal_view: Callable[[np.ndarray], np.ndarray] | None = None,
) -> GoalChoice:
    """The stored achieved goal nearest to the original target (the target itself if none).
    goal_view: the goals as the normaliser sees them (DDPG.goal_view), for 'normalized'."""
    filled = buffer.filled()
    if metric == "task":
        # cached at insertion: the task distance to the fixed target never changes
        distances = buffer.target_distances[filled]
    elif metric == "normalized":
        # the normaliser changes every cycle, so every stored goal is measured again: in float32,
        # in place, one pass per operation (about 4x faster than normalize() on 1e6 goals)
        n, view = goal_normalizer, goal_view or (lambda goals: goals)
        scaled = view(buffer.achieved_goals[filled]).astype(np.float32)
        scaled -= n.mean
        scaled /= n.std
        np.clip(scaled, -n.clip, n.clip, out=scaled)
        scaled -= n.normalize(view(target))
        distances = np.sqrt(np.einsum("...i,...i->...", scaled, scaled))
    else:
        raise ValueError(f"unknown PGG distance '{metric}'; valid: {', '.join(PGG_DISTANCES)}")
    if exclude_drops:
        distances = np.where(buffer.on_palm[filled], distances, np.inf)
    if distances.size == 0 or not np.isfinite(distances).any():
        return GoalChoice(target.copy(), 0.0, -1, -1)
    episode, step = np.unravel_index(np.argmin(distances), distances.shape)
    goal = buffer.achieved_goals[episode, step].copy()
    return GoalChoice(goal, float(buffer.target_distances[episode, step]), int(episode), int(step))


class PGG(Stateless):
    """PGG as a goal strategy: every episode of the cycle pursues the one nearest goal."""

    def __init__(self, metric: str = "task", exclude_drops: bool = True):
        self.metric, self.exclude_drops = metric, exclude_drops

    def choose(self, context: GoalContext) -> Pursued | None:
        choice = choose_goal(
            context.buffer,
            context.target,
            self.metric,
            context.agent.goal_normalizer,
            self.exclude_drops,
            context.agent.goal_view,
        )
        if choice.episode < 0:  # nothing stored yet: the target itself
            return None
        n = context.episodes
        return Pursued(
            np.repeat(choice.goal[None], n, axis=0), np.full(n, choice.distance_to_target)
        )
