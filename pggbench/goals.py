"""What a goal strategy sees and returns: the seam between the cell and PGG, HGG, MEGA or a
plug-in's strategy (pggbench/methods.py registers them; docs/methods.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from pggbench.config import Config
    from pggbench.ddpg import DDPG
    from pggbench.env import Step
    from pggbench.replay import Episode, ReplayBuffer
    from pggbench.task import Task


@dataclass(frozen=True)
class GoalContext:
    """What a strategy may look at when it chooses the cycle's goals."""

    task: Task
    target: np.ndarray  # the original target goal
    buffer: ReplayBuffer  # every stored episode: observations, achieved goals, ...
    agent: DDPG  # agent.value(observations, goals): V = Q(o, g, pi(o, g))
    start: Step  # the envs' fixed initial state (observation, achieved goal)
    episodes: int  # how many goals to return
    config: Config
    rng: np.random.Generator  # the cell's generator (checkpointed with it)


@dataclass(frozen=True)
class Pursued:
    goals: np.ndarray  # (episodes, goal_dim): episode i pursues goals[i]
    distances: np.ndarray  # (episodes,): each goal's task distance to the target


class GoalStrategy(Protocol):
    def choose(self, context: GoalContext) -> Pursued | None:
        """The cycle's goals, or None to pursue the original target."""

    def observe(self, episodes: list[Episode], pursued: Pursued | None) -> None:
        """Feedback after the collection (MEGA adapts its value cutoff to it)."""

    def state_dict(self) -> dict:
        """The strategy's own state, checkpointed with the cell (plain data)."""

    def load_state_dict(self, state: dict) -> None: ...


class Stateless:
    """A base for strategies that keep nothing between cycles."""

    def observe(self, episodes: list[Episode], pursued: Pursued | None) -> None:
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
