"""A cell's settings: one validated model, the only place a setting's default, range and help live.

Defaults are baselines' HER (3x256 networks, Adam 1e-3, batch 256, 1e6 transitions, polyak 0.95,
action L2 1.0, clipped returns, normalisers, random_eps 0.3, noise_eps 0.2), with gamma 0.98 as
in HGG and the PyTorch HER reproductions. A task file's [learner] table and its presets override
them, and the command line's flags override those (resolve_config). A method's own settings (PGG's
distance) are the method's (pggbench/methods.py), not these.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator
from pydantic.dataclasses import dataclass

from pggbench.rundir import OLD_PGG_SETTINGS
from pggbench.task import Task, TaskError


@dataclass(config=ConfigDict(extra="forbid", strict=True))
class Config:
    """Everything a cell's training depends on."""

    epochs: int = Field(10, ge=1, description="epochs to train")
    cycles: int = Field(50, ge=1, description="cycles per epoch")
    rollouts: int = Field(2, ge=1, description="episodes collected per cycle (parallel envs)")
    batches: int = Field(40, ge=0, description="learner updates per cycle")
    test_rollouts: int = Field(10, ge=1, description="evaluation episodes per epoch")
    eval_before_training: bool = Field(
        False,
        description="evaluate once before the first epoch too (epoch 0 in metrics.csv), "
        "as the authors' loop does",
    )
    hidden: list[int] = Field(
        default_factory=lambda: [256, 256, 256],
        min_length=1,
        description="hidden layer widths of actor and critic",
    )
    lr_actor: float = Field(1e-3, gt=0, description="Adam step size of the actor")
    lr_critic: float = Field(1e-3, gt=0, description="Adam step size of the critic")
    batch_size: int = Field(256, ge=1, description="transitions per update")
    buffer_size: int = Field(1_000_000, ge=1, description="transitions the replay buffer keeps")
    buffer_replacement: Literal["oldest", "random"] = Field(
        "oldest",
        description="which stored episode a new one replaces once the buffer is full: "
        "the oldest (a ring, as baselines), or one at random (the authors' replay buffer)",
    )
    polyak: float = Field(
        0.95, ge=0, le=1, description="target <- polyak * target + (1 - polyak) * network"
    )
    # baselines uses 1 - 1/T = 0.99 for T = 100; 0.98 looks about 50 steps ahead, half an episode.
    # Returns are clipped to [-1/(1-gamma), 0], so gamma = 1 has no meaning here.
    gamma: float = Field(0.98, gt=0, lt=1, description="discount, in (0, 1)")
    action_l2: float = Field(1.0, ge=0, description="weight of the actor's action penalty")
    clip_obs: float = Field(200.0, gt=0, description="observations are clipped to +- this")
    norm_eps: float = Field(0.01, gt=0, description="smallest std of the normalisers")
    goal_normalizer: Literal["training", "desired"] = Field(
        "training",
        description="the goals the goal normaliser learns its mean and std from: training "
        "(the goals training sees, relabelled ones included, as baselines), or desired (the "
        "episodes' pursued goals only, as the authors' _update_normalizer: on a fixed target "
        "without PGG its std stays at norm_eps)",
    )
    norm_clip: float = Field(5.0, gt=0, description="normalised inputs are clipped to +- this")
    random_eps: float = Field(0.3, ge=0, le=1, description="probability of a random action")
    noise_eps: float = Field(0.2, ge=0, description="std of the Gaussian action noise")
    replay_k: int = Field(4, ge=0, description="HER 'future': relabelled goals per real goal")
    goal_sign: Literal["achieved", "target"] = Field(
        "achieved",
        description="the sign of an orientation goal (a quaternion: q and -q are "
        "one orientation) as the networks see it: achieved (as the simulator gives it, and the "
        "target as the task file makes it), or target (every goal, pursued, relabelled or "
        "evaluated, on the target's side: q or -q, whichever has <q, target> >= 0)",
    )
    torch_threads: int = Field(1, ge=1, le=1024, description="torch threads of a cell")
    device: str = Field(
        "cpu",
        pattern=r"^(cpu|cuda(:\d+)?)$",
        description="torch device of the learner: cpu, cuda or cuda:N",
    )
    precision: Literal["fp32", "bf16"] = Field(
        "fp32",
        description="learner arithmetic: fp32, or bf16 (every layer in bf16 but the "
        "critic's last; weights, Adam and the networks' outputs fp32)",
    )
    env_threads: int = Field(
        1,
        ge=1,
        le=1024,
        description="threads stepping a cell's envs (MuJoCo "
        "releases the GIL); 2 puts one cell's physics on two cores",
    )

    @field_validator("hidden")
    @classmethod
    def _widths(cls, widths: list[int]) -> list[int]:
        if any(w < 1 for w in widths):
            raise ValueError("every hidden layer width must be at least 1")
        return widths

    @field_validator(
        "lr_actor",
        "lr_critic",
        "gamma",
        "polyak",
        "action_l2",
        "clip_obs",
        "norm_eps",
        "norm_clip",
        "random_eps",
        "noise_eps",
    )
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @property
    def future_p(self) -> float:
        return 1.0 - 1.0 / (1.0 + self.replay_k)


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def describe(name: str) -> str:
    """A setting's help text, for the command line."""
    return FIELDS[name].default.description


def default(name: str) -> Any:
    info = FIELDS[name].default
    return info.default_factory() if info.default_factory is not None else info.default


@dataclasses.dataclass(frozen=True)
class Flag:
    """A setting that `pggbench run` sets with a flag of its own, named after it (env_threads:
    --env-threads) and taking a value of its type; the flag's help is `help` with the setting's
    description for {}, its default shown is the setting's. A flag not given leaves the setting
    to the task file, else its default."""

    setting: str
    help: str = "The {}."

    @property
    def name(self) -> str:
        return "--" + self.setting.replace("_", "-")


# The settings `pggbench run` takes as flags, in the order --help lists them: a new one is one
# line here (pggbench/cli/options.py makes the option).
FLAGS = (
    Flag("gamma", "Override the {}."),
    Flag(
        "precision", "The {}; faster on CPUs with bf16 instructions (AMX, AVX512_BF16) and on GPUs."
    ),
    Flag("env_threads"),
)


def as_dict(config: Config) -> dict:
    return dataclasses.asdict(config)


def resolve_config(task: Task, preset: str, overrides: dict | None = None) -> Config:
    """Defaults <- the task's [learner] table <- the preset <- explicit overrides (flags).

    A bad value raises TaskError with one line naming where it came from and what is valid."""
    if preset not in task.presets:
        raise TaskError(
            f"task {task.name} has no preset '{preset}'; "
            f"valid presets: {', '.join(sorted(task.presets))}"
        )
    preset_values = task.presets[preset].model_dump()
    for table, keys in (("learner", task.learner), (f"presets.{preset}", preset_values)):
        for key in keys:
            if key in OLD_PGG_SETTINGS:
                raise TaskError(
                    f"task file {task.source}: field '{table}.{key}': PGG's setting, now "
                    f"{OLD_PGG_SETTINGS[key]} in the tables [method.pgg] and [method.pgg-noher]"
                )
            if key not in FIELDS:
                raise TaskError(
                    f"task file {task.source}: field '{table}.{key}': unknown "
                    f"setting; valid: {', '.join(sorted(FIELDS))}"
                )
    flags = {k: v for k, v in (overrides or {}).items() if v is not None}
    try:
        return Config(**{**task.learner, **preset_values, **flags})
    except ValidationError as err:
        first = err.errors()[0]
        key = str(first["loc"][0]) if first["loc"] else ""
        if key in flags:
            where = f"--{key.replace('_', '-')} {flags[key]}"
        elif key in preset_values:
            where = f"task file {task.source}: presets.{preset}.{key} = {preset_values[key]!r}"
        else:
            where = f"task file {task.source}: learner.{key} = {task.learner.get(key)!r}"
        raise TaskError(f"{where}: {first['msg']}") from None
