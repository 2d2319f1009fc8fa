"""The replay buffer stage: whole episodes, and HER's 'future' relabelling at sampling time.

Episodes are stored as fixed-length arrays (T steps, T+1 observations and achieved goals) in
max(1, buffer_size // T) slots. Once every slot is filled a new episode replaces the oldest (a
ring, as baselines) or, with replacement "random", one slot drawn uniformly (the authors'
replay_buffer._get_storage_idx). Every stored achieved goal also keeps its distance to the
original target and whether the object was on the palm, which is what PGG chooses from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pggbench.task import Task

REPLACEMENTS = ("oldest", "random")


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


def buffer_bytes(T: int, obs_dim: int, goal_dim: int, action_dim: int, size: int) -> int:
    """The memory a full ReplayBuffer of these sizes holds: per episode slot, T+1 float32
    observations, T+1 float64 achieved goals, T float32 actions, the pursued goal (float64),
    T+1 on-palm flags, T+1 float64 target distances and its index; max(1, size // T) slots."""
    slot = (
        (T + 1) * obs_dim * 4
        + (T + 1) * goal_dim * 8
        + T * action_dim * 4
        + goal_dim * 8
        + (T + 1) * 1
        + (T + 1) * 8
        + 8
    )
    return max(1, size // T) * slot


class ReplayBuffer:
    def __init__(
        self,
        task: Task,
        obs_dim: int,
        goal_dim: int,
        action_dim: int,
        size: int,
        target: np.ndarray | None,
        replacement: str = "oldest",
    ):
        T = task.env.episode_length
        if replacement not in REPLACEMENTS:
            raise ValueError(
                f"unknown replacement '{replacement}'; valid: {', '.join(REPLACEMENTS)}"
            )
        self.task, self.T, self.replacement = task, T, replacement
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
        # which stored episode (its index in the order of storing) each slot holds; -1: empty
        self.stored_index = np.full(self.capacity, -1, np.int64)

    def add(self, episode: Episode, rng: np.random.Generator | None = None) -> int:
        """Store an episode in the next empty slot, or once full over the oldest one or (random
        replacement) over the slot rng draws; returns its slot."""
        if self.replacement == "random" and self.n_episodes == self.capacity:
            if rng is None:
                raise ValueError("random replacement in a full buffer needs the cell's rng")
            i = int(rng.integers(self.capacity))
        else:
            i = self._next
        self.observations[i] = episode.observations
        self.achieved_goals[i] = episode.achieved_goals
        self.actions[i] = episode.actions
        self.desired_goals[i] = episode.desired_goal
        self.on_palm[i] = episode.on_palm
        if self.target is not None:
            self.target_distances[i] = self.task.distance(episode.achieved_goals, self.target)
        self.stored_index[i] = self.n_stored
        self._next = (self.n_stored + 1) % self.capacity
        self.n_episodes = min(self.n_episodes + 1, self.capacity)
        self.n_stored += 1
        return i

    def sample(
        self,
        batch_size: int,
        rng: np.random.Generator,
        future_p: float,
        episodes: np.ndarray | None = None,
    ) -> Batch:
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

    ARRAYS = (
        "observations",
        "achieved_goals",
        "actions",
        "desired_goals",
        "on_palm",
        "target_distances",
    )

    def oldest(self) -> int:
        """The index (in the order of storing) of the oldest episode still in the buffer."""
        if self.replacement == "oldest" or self.n_episodes == 0:
            return self.n_stored - self.n_episodes
        return int(self.stored_index[: self.n_episodes].min())

    def holds_any(self, start: int, end: int) -> bool:
        """Whether any episode stored as number start .. end - 1 is still in the buffer."""
        held = self.stored_index[: self.n_episodes]
        return bool(np.any((held >= start) & (held < end)))

    def chunk(self, start: int) -> dict[str, np.ndarray]:
        """The episodes stored since the buffer had stored `start` episodes that it still holds,
        oldest first: what a checkpoint writes each epoch instead of the whole buffer. With
        random replacement the chunk names each episode's number ("stored")."""
        if self.replacement == "oldest":
            if not max(0, self.n_stored - self.capacity) <= start <= self.n_stored:
                raise ValueError(f"episodes from {start} on are not all in the buffer any more")
            slots = np.arange(start, self.n_stored) % self.capacity  # the ring: index % capacity
            extra = {}
        else:
            if not 0 <= start <= self.n_stored:
                raise ValueError(f"episodes from {start} on are not all in the buffer any more")
            held = self.stored_index[: self.n_episodes]
            slots = np.flatnonzero(held >= start)
            slots = slots[np.argsort(held[slots])]
            extra = {"stored": held[slots]}
        return {
            "start": np.array(start),
            **extra,
            **{name: getattr(self, name)[slots] for name in self.ARRAYS},
        }

    def restore(
        self,
        chunks: list[dict[str, np.ndarray]],
        n_stored: int,
        stored_index: np.ndarray | None = None,
    ) -> None:
        """Refill an empty buffer from chunk()s to the state after n_stored episodes. A ring's
        slots follow from n_stored; a random-replacement buffer's are given (stored_index, as
        the checkpoint kept it)."""
        n = min(n_stored, self.capacity)
        if stored_index is None:  # a ring: the last n episodes, episode s in slot s % capacity
            stored_index = np.full(self.capacity, -1, np.int64)
            held = np.arange(n_stored - n, n_stored)
            stored_index[held % self.capacity] = held
        stored_index = np.asarray(stored_index, np.int64)
        slot_of = np.full(n_stored, -1, np.int64)
        slot_of[stored_index[:n]] = np.arange(n)
        written = np.zeros(self.capacity, bool)
        for chunk in chunks:
            stored = (
                np.asarray(chunk["stored"], np.int64)
                if "stored" in chunk
                else int(chunk["start"]) + np.arange(len(chunk["observations"]))
            )
            stored = stored[(stored >= 0) & (stored < n_stored)]
            rows = np.flatnonzero(slot_of[stored] >= 0)  # the chunk's episodes still held
            slots = slot_of[stored[rows]]
            for name in self.ARRAYS:
                getattr(self, name)[slots] = np.asarray(chunk[name])[rows]
            written[slots] = True
        if not written[:n].all():
            missing = int(stored_index[:n][~written[:n]].min())
            raise ValueError(f"the replay chunks hold episodes up to {missing}, not {n_stored}")
        self.stored_index = stored_index.copy()
        self.n_stored, self.n_episodes = n_stored, n
        self._next = n_stored % self.capacity

    def filled(self) -> slice:
        return slice(0, self.n_episodes)

    def recent(self, n: int) -> np.ndarray:
        """Slots of the n most recently stored episodes that the buffer holds (fewer if fewer
        are stored), oldest first."""
        n = min(n, self.n_episodes)
        if self.replacement == "oldest":
            return np.arange(self.n_stored - n, self.n_stored) % self.capacity
        order = np.argsort(self.stored_index[: self.n_episodes], kind="stable")
        return order[len(order) - n :]
