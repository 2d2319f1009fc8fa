"""MEGA: Maximum Entropy Gain Exploration (Pitis, Chan, Zhao, Stadie, Ba; ICML 2020).

Before each collection, each episode draws candidate goals among the achieved goals of the
replay buffer (500, as in MEGA's code), drops those the agent does not expect to reach (value
V(s0, g) below a cutoff), and pursues the one in the least explored region: the lowest density
under a Gaussian kernel density estimate of the achieved goals (scikit-learn's KernelDensity,
bandwidth 0.1 on normalised goals, as MEGA's code). The cutoff adapts to how often the pursued
goals are reached: raised (only more reachable goals) when under half of them are, lowered when
more than 70% are (over the last 20 pursued goals), within [-1/(1-gamma), 0] in steps of 1.

MEGA ignores the target, so it measures whether PGG's pull toward the target matters, or only
its exploration does. The original applies it with HER and the same DDPG learner.
"""

from __future__ import annotations

import numpy as np
from sklearn.neighbors import KernelDensity

from pggbench.goals import GoalContext, Pursued
from pggbench.replay import Episode
from pggbench.task import Task

CANDIDATES = 500  # achieved goals drawn per episode
FIT = 10_000  # achieved goals the density is fitted to, per cycle
BANDWIDTH = 0.1  # of the Gaussian kernel, on goals normalised by the goal normaliser
LOW, HIGH = 0.5, 0.7  # success rates of the pursued goals that move the cutoff
WINDOW = 20  # pursued goals the success rate is taken over


def densities(fit: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The kernel density estimate fitted to `fit` at `points` (both normalised)."""
    return np.exp(
        KernelDensity(kernel="gaussian", bandwidth=BANDWIDTH).fit(fit).score_samples(points)
    )


class MEGA:
    def __init__(self, task: Task, gamma: float):
        self.task = task
        self.floor = -1.0 / (1.0 - gamma)
        self.cutoff = self.floor / 2  # starts halfway; adapts to the success rate
        self.outcomes: list[bool] = []  # whether the last WINDOW pursued goals were reached

    def choose(self, context: GoalContext) -> Pursued | None:
        buffer, rng, n = context.buffer, context.rng, context.episodes
        if buffer.n_episodes == 0:
            return None
        steps = buffer.T + 1
        agent = context.agent

        def normalise(goals):  # as the agent sees goals (DDPG.goal_view)
            return agent.goal_normalizer.normalize(agent.goal_view(goals))

        flat = rng.integers(0, buffer.n_episodes * steps, FIT)
        fitted = normalise(buffer.achieved_goals[flat // steps, flat % steps])
        drawn = rng.integers(0, buffer.n_episodes * steps, (n, CANDIDATES))
        episode, step = drawn // steps, drawn % steps
        candidates = buffer.achieved_goals[episode, step]  # (n, 500, dim)
        flat_candidates = candidates.reshape(-1, candidates.shape[-1])
        start = context.start.observation
        values = context.agent.value(
            np.broadcast_to(start, (len(flat_candidates), len(start))), flat_candidates
        ).reshape(n, CANDIDATES)
        density = densities(fitted, normalise(flat_candidates)).reshape(n, CANDIDATES)
        return Pursued(
            *self.pick(candidates, values, density, buffer.target_distances[episode, step])
        )

    def pick(
        self, candidates: np.ndarray, values: np.ndarray, density: np.ndarray, distances: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per episode, the candidate of lowest density among those whose value is at least
        the cutoff (the highest-valued one where none is)."""
        rows = np.arange(len(candidates))
        allowed = np.where(values >= self.cutoff, density, np.inf)
        pick = np.where(
            np.isfinite(allowed).any(axis=1), np.argmin(allowed, axis=1), np.argmax(values, axis=1)
        )
        return candidates[rows, pick], distances[rows, pick]

    def observe(self, episodes: list[Episode], pursued: Pursued | None) -> None:
        if pursued is None:
            return
        for e in episodes:
            self.outcomes.append(
                bool(
                    self.task.distance(e.achieved_goals[-1], e.desired_goal)
                    < self.task.goal.threshold
                )
            )
        self.outcomes = self.outcomes[-WINDOW:]
        if len(self.outcomes) < WINDOW:
            return
        reached = float(np.mean(self.outcomes))
        if reached < LOW:
            self.cutoff = min(0.0, self.cutoff + 1.0)
        elif reached > HIGH:
            self.cutoff = max(self.floor, self.cutoff - 1.0)

    def state_dict(self) -> dict:
        return {"cutoff": float(self.cutoff), "outcomes": list(self.outcomes)}

    def load_state_dict(self, state: dict) -> None:
        self.cutoff = float(state.get("cutoff", self.cutoff))
        self.outcomes = [bool(o) for o in state.get("outcomes", [])]
