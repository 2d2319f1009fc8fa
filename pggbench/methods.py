"""Methods: a method is data, a name, its paper label, its relabelling and its goal strategy.

    method = (name, label, HER 'future' relabelling or none, goal strategy)

A goal strategy chooses, before each collection, the goal each episode of the cycle pursues:
given the replay buffer, the original target, the agent (critic and normalisers), the envs'
fixed start and the number of episodes, it returns one goal per episode with its distance to
the target, or None to pursue the target itself. The built-in strategies are PGG (pgg.py),
HGG (hgg.py) and MEGA (mega.py); DDPG and DDPG+HER pursue the target.

A package of yours adds a method without editing pggbench, through the entry point group
`pggbench.methods`: each entry point names a Method (docs/methods.md, examples/).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING

# what a strategy sees and returns, here too for plug-ins: from pggbench.methods import ...
from pggbench.goals import GoalContext, GoalStrategy, Pursued, Stateless  # noqa: F401

if TYPE_CHECKING:
    from pggbench.config import Config
    from pggbench.task import Task

ENTRY_POINTS = "pggbench.methods"


@dataclass(frozen=True)
class Method:
    name: str
    label: str                     # the paper's name, shown in reports
    her: bool                      # HER 'future' relabelling (k = config.replay_k)
    strategy: Callable[[Task, Config], GoalStrategy] | None = None  # None: pursue the target
    needs_target: bool = False     # only for tasks with one fixed target (PGG, HGG)
    summary: str = ""


def _pgg(task: Task, config: Config) -> GoalStrategy:
    from pggbench.pgg import PGG

    return PGG(config.pgg_distance, config.pgg_exclude_drops)


def _hgg(task: Task, config: Config) -> GoalStrategy:
    from pggbench.hgg import HGG

    return HGG()


def _mega(task: Task, config: Config) -> GoalStrategy:
    from pggbench.mega import MEGA

    return MEGA(task, config.gamma)


BUILTIN = [
    Method("ddpg", "DDPG", her=False, summary="pursues the target, no relabelling"),
    Method("her", "DDPG+HER", her=True, summary="pursues the target; HER 'future', k = 4"),
    Method("pgg", "DDPG+HER+PGG", her=True, strategy=_pgg, needs_target=True,
           summary="pursues the stored achieved goal nearest the target (Kuang et al.)"),
    Method("pgg-noher", "DDPG+PGG", her=False, strategy=_pgg, needs_target=True,
           summary="PGG without HER (the paper's further work)"),
    Method("hgg", "DDPG+HER+HGG", her=True, strategy=_hgg, needs_target=True,
           summary="achieved goals matched to the target by value and distance (Ren et al.)"),
    Method("mega", "DDPG+HER+MEGA", her=True, strategy=_mega, needs_target=True,
           summary="the least explored achieved goal above a value cutoff (Pitis et al.)"),
]


class MethodError(ValueError):
    """A plug-in method that cannot be loaded or clashes with another: one line."""


def _load() -> dict[str, Method]:
    found = {m.name: m for m in BUILTIN}
    for entry in metadata.entry_points(group=ENTRY_POINTS):
        try:
            method = entry.load()
        except Exception as err:  # noqa: BLE001 - a broken plug-in must not break pggbench
            raise MethodError(f"method plug-in '{entry.name}' ({entry.value}) cannot be "
                              f"loaded: {type(err).__name__}: {err}") from None
        if not isinstance(method, Method):
            raise MethodError(f"method plug-in '{entry.name}' ({entry.value}) is a "
                              f"{type(method).__name__}, not a pggbench.methods.Method")
        if method.name != entry.name:
            raise MethodError(f"method plug-in '{entry.name}' names itself '{method.name}'")
        if method.name in found:
            raise MethodError(f"method plug-in '{entry.name}' ({entry.value}) clashes with "
                              "a method of that name")
        found[method.name] = method
    return found


_REGISTRY: dict[str, Method] | None = None


def methods() -> dict[str, Method]:
    """Every method: the built-in ones, then the plug-ins' (entry points), by name."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = _load()
    return _REGISTRY


def resolve(name: str) -> Method:
    known = methods()
    if name not in known:
        raise MethodError(f"unknown method '{name}'; valid methods: {', '.join(known)}")
    return known[name]
