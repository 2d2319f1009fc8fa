"""The replay buffer stage: whole episodes, and HER's 'future' relabelling at sampling time.

Episodes are stored as fixed-length arrays (T steps, T+1 observations and achieved goals), in a
ring of max(1, buffer_size // T) episodes. Every stored achieved goal also keeps its distance to
the original target and whether the object was on the palm, which is what PGG chooses from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pggbench.task import Task


@dataclass
class Episode:
    """One collected episode: T actions, T+1 observations and achieved goals."""

    observations: np.ndarray  # (T+1, obs_dim) float32
    achieved_goals: np.ndarray  # (T+1, goal_dim) float64
    actions: np.ndarray  # (T, action_dim) float32
    desired_goal: np.ndarray  # (goal_dim,) the goal this episode pursued
    on_palm: np.ndarray  # (T+1,) bool


@dataclass
class Batch:
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    goals: np.ndarray
    relabelled: np.ndarray  # bool: the goal came from the episode's future (HER)


class ReplayBuffer:
    def __init__(self, task: Task, obs_dim: int, goal_dim: int, action_dim: int, size: int,
                 target: np.ndarray | None):
        T = task.env.episode_length
        self.task, self.T = task, T
        self.capacity = max(1, size // T)
        self.target = target
        self.observations = np.zeros((self.capacity, T + 1, obs_dim), np.float32)
        self.achieved_goals = np.zeros((self.capacity, T + 1, goal_dim), np.float64)
        self.actions = np.zeros((self.capacity, T, action_dim), np.float32)
        self.desired_goals = np.zeros((self.capacity, goal_dim), np.float64)
        self.on_palm = np.zeros((self.capacity, T + 1), bool)
        # distance of every stored achieved goal to the original target (inf where empty)
        self.target_distances = np.full((self.capacity, T + 1), np.inf)
        self.n_episodes = 0  # filled slots
        self.n_stored = 0  # episodes ever stored
        self._next = 0

    def add(self, episode: Episode) -> int:
        """Store an episode (over the oldest one when full); returns its slot."""
        i = self._next
        self.observations[i] = episode.observations
        self.achieved_goals[i] = episode.achieved_goals
        self.actions[i] = episode.actions
        self.desired_goals[i] = episode.desired_goal
        self.on_palm[i] = episode.on_palm
        if self.target is not None:
            self.target_distances[i] = self.task.distance(episode.achieved_goals, self.target)
        self._next = (i + 1) % self.capacity
        self.n_episodes = min(self.n_episodes + 1, self.capacity)
        self.n_stored += 1
        return i

    def sample(self, batch_size: int, rng: np.random.Generator, future_p: float,
               episodes: np.ndarray | None = None) -> Batch:
        """Uniform transitions; with probability future_p the goal is replaced by an achieved goal
        of the same episode at a later step (HER 'future'), and the reward is recomputed."""
        if episodes is None:
            ep = rng.integers(0, self.n_episodes, batch_size)
        else:
            ep = episodes[rng.integers(0, len(episodes), batch_size)]
        t = rng.integers(0, self.T, batch_size)
        goals = self.desired_goals[ep].copy()
        relabel = rng.random(batch_size) < future_p
        # future step in [t+1, T]: the achieved goal after this transition or any later one
        future_t = t + 1 + (rng.random(batch_size) * (self.T - t)).astype(np.int64)
        goals[relabel] = self.achieved_goals[ep[relabel], future_t[relabel]]
        next_achieved = self.achieved_goals[ep, t + 1]
        return Batch(
            observations=self.observations[ep, t],
            actions=self.actions[ep, t],
            rewards=self.task.reward(next_achieved, goals),
            next_observations=self.observations[ep, t + 1],
            goals=goals,
            relabelled=relabel,
        )

    ARRAYS = ("observations", "achieved_goals", "actions", "desired_goals", "on_palm",
              "target_distances")

    def chunk(self, start: int) -> dict[str, np.ndarray]:
        """The episodes stored since the buffer had stored `start` episodes, oldest first: what
        a checkpoint writes each epoch instead of the whole buffer."""
        if not max(0, self.n_stored - self.capacity) <= start <= self.n_stored:
            raise ValueError(f"episodes from {start} on are not all in the buffer any more")
        slots = np.arange(start, self.n_stored) % self.capacity  # the ring: slot = index % capacity
        return {"start": np.array(start), **{name: getattr(self, name)[slots]
                                              for name in self.ARRAYS}}

    def restore(self, chunks: list[dict[str, np.ndarray]], n_stored: int) -> None:
        """Refill an empty buffer from chunk()s, oldest first, to the state after n_stored episodes."""
        first = max(0, n_stored - self.capacity)  # the oldest episode still in the ring
        covered = first
        for chunk in chunks:
            start = int(chunk["start"])
            stored = start + np.arange(len(chunk["observations"]))
            if start > covered:
                break
            keep = (stored >= first) & (stored < n_stored)
            for name in self.ARRAYS:
                getattr(self, name)[stored[keep] % self.capacity] = chunk[name][keep]
            covered = max(covered, int(stored[-1]) + 1 if len(stored) else covered)
        if covered < n_stored:
            raise ValueError(f"the replay chunks hold episodes up to {covered}, not {n_stored}")
        self.n_stored, self.n_episodes = n_stored, min(n_stored, self.capacity)
        self._next = n_stored % self.capacity

    def filled(self) -> slice:
        return slice(0, self.n_episodes)

    def recent(self, n: int) -> np.ndarray:
        """Slots of the n most recently stored episodes (fewer if fewer are stored), oldest
        first."""
        n = min(n, self.n_episodes)
        return np.arange(self.n_stored - n, self.n_stored) % self.capacity
