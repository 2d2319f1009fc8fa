"""What every command shares: the console, the one-line ending of bad input, the count flags'
bounds, and the run paths and commands a message names."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path
from typing import NoReturn

import typer
from rich.console import Console

from pggbench import rundir
from pggbench.rundir import shown

# wide enough for a table when the output is a file or a pipe
console = Console(soft_wrap=True, width=None if sys.stdout.isatty() else 160)
PENDING_EXIT = 3  # check / suite: no rule fails, some wait for cells not finished


def fail(message: str, code: int = 2) -> NoReturn:
    """One clear line on stderr and a non-zero exit: the way every bad input ends."""
    err = Console(stderr=True, soft_wrap=True, highlight=False)
    err.print("[bold red]error:[/] ", end="")
    err.print(shown(message))  # it may quote a file's text: no markup, no control characters
    raise typer.Exit(code)


# The count flags' upper bounds: far above any real use, low enough that a typo (--reps 1e12
# typed as 1000000000000) is one line, not a MemoryError or a plan that never ends.
MAX_REPS = 1_000_000  # bootstrap resamples: a 95% interval needs about 10,000
MAX_SEEDS = rundir.MAX_SEEDS  # seeds of a run, and of a seed batch
MAX_FIRST_SEED = rundir.MAX_FIRST_SEED
MAX_WORKERS = 1_024  # worker processes on this machine
MAX_REPEATS = 1_000  # bench's timed runs per figure


def check_count(flag: str, value: int | None, low: int, high: int, why: str = "") -> None:
    """One line and exit 2 when a count flag is outside [low, high] (None: not given)."""
    if value is None:
        return
    if value < low:
        fail(f"{flag} must be at least {low} (got {value})")
    if value > high:
        fail(f"{flag} must be at most {high:,} (got {value:,})" + (f": {why}" if why else ""))


def check_reps(reps: int) -> None:
    """--reps of report, check and suite."""
    check_count("--reps", reps, 100, MAX_REPS, "a 95% interval needs about 10,000")


def split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def check_device(device: str) -> None:
    if device not in ("cpu", "cuda") and not re.fullmatch(r"cuda:\d+", device):
        fail(f"unknown device '{device}'; valid devices: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {device} asked for, but torch sees no CUDA device; use --device cpu")


def run_path(name: str, runs_dir: Path) -> Path:
    """A run given as an id in runs_dir, or as a path."""
    return Path(name) if ("/" in name or Path(name).is_dir()) else runs_dir / name


def invoked_as() -> str:
    """The command as the user typed it (.venv/bin/pggbench, python -m pggbench.cli, ...)."""
    argv0 = Path(sys.argv[0] if sys.argv else "")
    if argv0.name == "pggbench":
        return shlex.quote(str(argv0))
    if argv0.name == "__main__.py" and argv0.parent.name == "pggbench":
        return f"{shlex.quote(sys.executable)} -m pggbench"
    if argv0.name == "__main__.py" and argv0.parent.parts[-2:] == ("pggbench", "cli"):
        return f"{shlex.quote(sys.executable)} -m pggbench.cli"
    return "pggbench"


def resume_command(run_dir: Path) -> str:
    path = str(run_dir) if "/" in str(run_dir) else f"./{run_dir}"
    return f"{invoked_as()} run --resume {shlex.quote(path)}"


def duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
