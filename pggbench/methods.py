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
    label: str  # the paper's name, shown in reports
    her: bool  # HER 'future' relabelling (k = config.replay_k)
    strategy: Callable[[Task, Config], GoalStrategy] | None = None  # None: pursue the target
    needs_target: bool = False  # only for tasks with one fixed target (PGG, HGG)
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
    Method(
        "pgg",
        "DDPG+HER+PGG",
        her=True,
        strategy=_pgg,
        needs_target=True,
        summary="pursues the stored achieved goal nearest the target (Kuang et al.)",
    ),
    Method(
        "pgg-noher",
        "DDPG+PGG",
        her=False,
        strategy=_pgg,
        needs_target=True,
        summary="PGG without HER (the paper's further work)",
    ),
    Method(
        "hgg",
        "DDPG+HER+HGG",
        her=True,
        strategy=_hgg,
        needs_target=True,
        summary="achieved goals matched to the target by value and distance (Ren et al.)",
    ),
    Method(
        "mega",
        "DDPG+HER+MEGA",
        her=True,
        strategy=_mega,
        needs_target=True,
        summary="the least explored achieved goal above a value cutoff (Pitis et al.)",
    ),
]


class MethodError(ValueError):
    """A plug-in method that cannot be loaded or clashes with another: one line."""


def _load() -> tuple[dict[str, Method], dict[str, str]]:
    """The methods that load, and the plug-ins that do not: entry point name -> why (one
    line). A broken plug-in is refused only where it is asked for (resolve)."""
    found = {m.name: m for m in BUILTIN}
    broken: dict[str, str] = {}
    for entry in metadata.entry_points(group=ENTRY_POINTS):
        try:
            method = entry.load()
        except Exception as err:  # noqa: BLE001 - a broken plug-in must not break pggbench
            broken[entry.name] = (
                f"method plug-in '{entry.name}' ({entry.value}) cannot be "
                f"loaded: {type(err).__name__}: {err}"
            )
            continue
        if not isinstance(method, Method):
            broken[entry.name] = (
                f"method plug-in '{entry.name}' ({entry.value}) is a "
                f"{type(method).__name__}, not a pggbench.methods.Method"
            )
        elif method.name != entry.name:
            broken[entry.name] = f"method plug-in '{entry.name}' names itself '{method.name}'"
        elif method.name in found:
            broken[entry.name] = (
                f"method plug-in '{entry.name}' ({entry.value}) clashes "
                "with a method of that name, which is used instead"
            )
        else:
            found[method.name] = method
    return found, {name: " ".join(why.split()) for name, why in broken.items()}


_REGISTRY: dict[str, Method] | None = None
_BROKEN: dict[str, str] = {}


def methods() -> dict[str, Method]:
    """Every method that loads: the built-in ones, then the plug-ins' (entry points), by name."""
    global _REGISTRY, _BROKEN
    if _REGISTRY is None:
        _REGISTRY, _BROKEN = _load()
    return _REGISTRY


def broken_methods() -> dict[str, str]:
    """The plug-ins that do not load, by entry point name: why, in one line."""
    methods()
    return dict(_BROKEN)


def check_methods(names: list[str]) -> None:
    """MethodError (one line) when a name asked for is a broken plug-in (and no other
    method has that name)."""
    known, broken = methods(), broken_methods()
    for name in names:
        if name in broken and name not in known:
            raise MethodError(broken[name])


def resolve(name: str) -> Method:
    known = methods()
    check_methods([name])
    if name not in known:
        raise MethodError(f"unknown method '{name}'; valid methods: {', '.join(known)}")
    return known[name]
