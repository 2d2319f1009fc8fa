"""The options more than one command takes, declared once; run's setting flags, made from
config.py's FLAGS."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, get_origin, get_type_hints

import typer

from pggbench import config as settings  # pydantic only: keeps --help fast

Command = TypeVar("Command", bound=Callable[..., None])

# the folder of run directories, one option for every command that reads or writes runs
RunsDir = Annotated[
    Path, typer.Option(help="The folder of run directories (each run is a folder in it).")
]
# run's and bench's
Device = Annotated[str, typer.Option(help="Torch device for the learner: cpu, cuda or cuda:N.")]
# run's and suite's
Workers = Annotated[
    int | None,
    typer.Option(
        help="Cells at once, each in its own process with one torch thread (local backend).",
        show_default="the number of cores",
    ),
]
Quiet = Annotated[
    bool, typer.Option("--quiet", help="Plain log lines instead of progress bars (CI).")
]
Yes = Annotated[
    bool,
    typer.Option(
        "--yes",
        "-y",
        help="Start without asking, even a plan estimated at over an hour (a terminal asks, "
        "once for a whole suite; a script or CI never does).",
    ),
]
DropReplay = Annotated[
    bool,
    typer.Option(
        "--drop-replay",
        help="Remove a cell's checkpoint and replay chunks once it is done, "
        "keeping its contract files only (a hand cell at the authors' budget holds about 1 GB "
        "of replay); --epochs then retrains a done cell from the start.",
    ),
]
# report's, check's and suite's
Reps = Annotated[int, typer.Option(help="Bootstrap resamples for the 95% confidence intervals.")]
# check's and suite's: the adaptive design (docs/adaptive.md), over the file's [adaptive] table
Alpha = Annotated[
    float | None,
    typer.Option(help="--adaptive: the error allowed.", show_default="[adaptive]'s, else 0.05"),
]
StageSize = Annotated[
    int | None,
    typer.Option(
        help="--adaptive: seeds a method gets each stage.", show_default="[adaptive]'s, else 5"
    ),
]
Stages = Annotated[
    int | None,
    typer.Option(help="--adaptive: stages at most.", show_default="[adaptive]'s, else 3"),
]


# -- run's setting flags, one option for each of config.py's FLAGS -----------------------------


def with_setting_flags(before: str) -> Callable[[Command], Command]:
    """A command with one option for each settings.FLAGS entry, placed in its signature (so in
    --help) before its parameter `before`. Typer builds options from the signature and passes
    their values to the command's **kwargs (by setting name): given_settings turns them into
    settings."""

    def add(command: Command) -> Command:
        signature = inspect.signature(command)
        kept = [p for p in signature.parameters.values() if p.kind is not p.VAR_KEYWORD]
        names = [p.name for p in kept]
        made = [_setting_option(flag) for flag in settings.FLAGS]
        if taken := [p.name for p in made if p.name in names]:
            raise TypeError(f"{command.__name__} has parameters of setting flags: {taken}")
        at = names.index(before)
        command.__signature__ = signature.replace(  # type: ignore[attr-defined]
            parameters=[*kept[:at], *made, *kept[at:]]
        )
        return command

    return add


def _setting_option(flag: settings.Flag) -> inspect.Parameter:
    """The option of one setting flag: its help from the setting's description, its default
    shown from the setting's default (a Literal setting takes any text: the setting checks it,
    with one line naming the flag)."""
    text = flag.help.format(settings.describe(flag.setting))
    kind = get_type_hints(settings.Config)[flag.setting]
    kind = str if get_origin(kind) is Literal else kind
    option = typer.Option(help=text, show_default=str(settings.default(flag.setting)))
    return inspect.Parameter(
        flag.setting,
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        default=None,
        annotation=Annotated[kind | None, option],
    )


def given_settings(values: dict[str, Any]) -> dict[str, Any]:
    """The settings whose flags were given (not None), from the setting options' values."""
    return {
        flag.setting: values[flag.setting]
        for flag in settings.FLAGS
        if values[flag.setting] is not None
    }
