"""Run directories: the plain-file contract between `run` and `report`, `check`, `view`.

runs/<run-id>/run.json                                  what was run, by whom, with what, and how far
runs/<run-id>/<task>/<method>/seed_<k>/config.json      the cell's resolved config and task
runs/<run-id>/<task>/<method>/seed_<k>/metrics.csv      one row per epoch
runs/<run-id>/<task>/<method>/seed_<k>/eval_episodes.csv one row per evaluation episode
runs/<run-id>/<task>/<method>/seed_<k>/cycles.csv       one row per cycle (the pursued goal)

Every file is written whole to a temporary name and renamed into place, so a reader never sees a
half-written file, and a run id is claimed with an exclusive mkdir, so two runs never share one.
See runs/README.md for every column.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import secrets
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from enum import StrEnum
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

# 2: metrics.csv's pgg_goal_distance is pursued_goal_distance, for every goal strategy
RUN_FORMAT = 2
MAX_SEEDS = 10_000  # the seeds of a run at most (and of a seed batch)
MAX_FIRST_SEED = 2**32 - 1 - MAX_SEEDS  # a run's seeds (S..S+N-1) stay numpy's 32-bit seeds
REPO_ROOT = Path(__file__).resolve().parent.parent


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


UMASK = _umask()


@contextmanager
def replacing(path: Path) -> Iterator[str]:
    """A temporary file name beside path to write to; renamed over path when the block ends
    without an error, removed when it raises. Readers see the old file or the new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~UMASK)  # mkstemp makes files 0600; run files are for everyone to read
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: Path, text: str) -> None:
    with replacing(path) as tmp, open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def write_json(path: Path, data) -> None:
    write_atomic(path, json.dumps(data, indent=2) + "\n")


def write_csv(path: Path, rows: list[dict]) -> None:
    columns: list[str] = []
    for row in rows:  # union of keys in first-seen order: rows may gain columns
        columns += [k for k in row if k not in columns]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, out.getvalue())


def cell_folder(task: str, method: str, seed: int) -> str:
    return f"{task}/{method}/seed_{seed}"


def new_run_id() -> str:
    return datetime.now().strftime("%Y%m%d-%H%M%S-") + secrets.token_hex(3)


def claim_run_dir(runs_dir: Path, run_id: str | None) -> Path:
    """Create runs/<run-id>/ exclusively. A given id that exists raises FileExistsError."""
    runs_dir.mkdir(parents=True, exist_ok=True)
    if run_id is not None:
        path = runs_dir / run_id
        path.mkdir()  # raises FileExistsError: never reuse a run directory
        return path
    while True:
        path = runs_dir / new_run_id()
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue


def git_state() -> dict:
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(
                ["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def versions() -> dict:
    found = {"python": platform.python_version()}
    for package in (
        "pggbench",
        "torch",
        "mujoco",
        "gymnasium",
        "gymnasium-robotics",
        "numpy",
        "rerun-sdk",
    ):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return found


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields in /proc/cpuinfo (Linux); {} where there is none."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as lines:
            for line in lines:
                if not line.strip():
                    break  # the first processor's block
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def cpu_name() -> str:
    """This machine's processor as its OS names it, vendor first ("AuthenticAMD AMD EPYC"):
    /proc/cpuinfo on Linux, else platform.processor(). The same code and seed give other
    floating-point numbers on another kind of CPU (BLAS, MKL and oneDNN choose their kernels,
    and so their order of summation, by vendor, instruction set and cache sizes), so runs,
    their segments and cells record it."""
    fields = _cpuinfo()
    name = " ".join(v for v in (fields.get("vendor_id"), fields.get("model name")) if v)
    return name or platform.processor() or platform.machine() or "unknown"


def cpu_generation() -> str:
    """The x86 CPU's family and model numbers ("family 25, model 17"), "" where the OS gives
    none. A cloud VM's model name often leaves the generation out ("AMD EPYC" for a Zen 4
    and a Zen 5 alike), and speed figures differ by generation (bf16's products ran 2x
    slower on the Zen 4 than on the Zen 5: benchmarks/LOG.md), so `pggbench bench` records
    it beside cpu_name(). Run records keep cpu_name() alone: the two gave the same numbers."""
    fields = _cpuinfo()
    if "cpu family" not in fields or "model" not in fields:
        return ""
    return f"family {fields['cpu family']}, model {fields['model']}"


def gpu_name(device: str) -> str | None:
    """The GPU a torch device string names ("cuda", "cuda:1"), None for the CPU: a cell's
    trained_on and `pggbench bench`'s figures record it."""
    if not device.startswith("cuda"):
        return None
    import torch

    return torch.cuda.get_device_name(device)


def host() -> dict:
    """run.json's and each segment's `host`: architecture, CPU count and CPU."""
    return {"machine": platform.machine(), "cpus": os.cpu_count(), "cpu": cpu_name()}


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def new_run_record(run_id: str, config: dict, cells: list[dict]) -> dict:
    return {
        "format": RUN_FORMAT,
        "id": run_id,
        "created": now(),
        "command": sys.argv[:],
        "config": config,
        "git": git_state(),
        "versions": versions(),
        "host": host(),
        "cells": cells,
    }


class RunFileError(ValueError):
    """A run file that is missing, truncated or not what the contract says: one line, naming it."""


class CorruptFile(RunFileError):
    """A run file that cannot be read as the contract says: `<path> is corrupt: <problem>`."""

    def __init__(self, path: Path, problem: str):
        super().__init__(f"{path} is corrupt: {problem}")
        self.path, self.problem = path, problem


class CellStatus(StrEnum):
    """A cell's status in run.json (a plain string there: these compare equal to it)."""

    DONE = "done"
    RUNNING = "running"
    PENDING = "pending"
    INTERRUPTED = "interrupted"
    FAILED = "failed"


# what a resume trains: every cell not done (a failed one is tried again)
TO_RESUME = frozenset(
    {CellStatus.PENDING, CellStatus.RUNNING, CellStatus.FAILED, CellStatus.INTERRUPTED}
)
# whose numbers are still to come: what a rule of `check` waits for (a failed cell gets no
# further until someone resumes it, so a rule judges it as it is)
IN_PROGRESS = frozenset({CellStatus.RUNNING, CellStatus.PENDING, CellStatus.INTERRUPTED})
STATUS_ORDER = tuple(CellStatus)  # done, running, pending, interrupted, failed: how tables sort
FORMAT_1_NAMES = {"pgg_goal_distance": "pursued_goal_distance"}  # runs before 2026-12-16
# Runs before 2026-12-21 kept PGG's settings in the training config (run.json config.tasks.<task>,
# config.json config), for every cell; they are pgg's and pgg-noher's own now (method_settings).
OLD_PGG_SETTINGS = {"pgg_distance": "distance", "pgg_exclude_drops": "exclude_drops"}
OLD_PGG_METHODS = ("pgg", "pgg-noher")


def split_settings(config: dict, method: str) -> tuple[dict, dict]:
    """A training config as a run recorded it: without PGG's old keys, and the settings of
    method they hold (pgg's and pgg-noher's; {} for any other method, or a config of now)."""
    training = {k: v for k, v in config.items() if k not in OLD_PGG_SETTINGS}
    if method not in OLD_PGG_METHODS:
        return training, {}
    return training, {new: config[old] for old, new in OLD_PGG_SETTINGS.items() if old in config}


def method_settings(record_config: dict, task: str, method: str) -> dict:
    """The settings run.json's config records for method on task: its method_settings, or in
    a run from before they had their own section, those its training config held."""
    recorded = record_config.get("method_settings")
    by_method = recorded.get(task) if isinstance(recorded, dict) else None
    if isinstance(by_method, dict) and isinstance(by_method.get(method), dict):
        return by_method[method]
    tasks = record_config.get("tasks")
    config = tasks.get(task) if isinstance(tasks, dict) else None
    return split_settings(config, method)[1] if isinstance(config, dict) else {}


def cell_settings(cell_config: dict) -> tuple[dict, dict]:
    """A cell's config.json: its training config and its method's settings, in either format."""
    config = cell_config.get("config")
    training, old = split_settings(
        config if isinstance(config, dict) else {}, str(cell_config.get("method"))
    )
    own = cell_config.get("method_settings")
    return training, own if isinstance(own, dict) else old


def upgraded_config(record_config: dict) -> dict:
    """run.json's config in today's form: PGG's old keys out of each task's training config, and
    method_settings for each task and method of the run (an old run's: those keys)."""
    tasks = record_config.get("tasks")
    if not isinstance(tasks, dict) or "method_settings" in record_config:
        return record_config
    methods = record_config.get("methods")
    names = [str(m) for m in methods] if isinstance(methods, list) else []
    return {
        **record_config,
        "tasks": {
            task: split_settings(c, "")[0] if isinstance(c, dict) else c
            for task, c in tasks.items()
        },
        "method_settings": {
            task: {name: method_settings(record_config, task, name) for name in names}
            for task in tasks
        },
    }


# -- strict reading of a run's files --------------------------------------------------------------------------


def read_json(path: Path) -> dict | None:
    """A run's JSON file (config.json) as an object, or None if it is absent; CorruptFile-style
    RunFileError when it is not JSON or not an object."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise RunFileError(f"{path} is corrupt: {one_line(err)}") from None
    except RecursionError:
        raise RunFileError(f"{path} is corrupt: nested too deeply to read") from None
    if not isinstance(data, dict):
        raise RunFileError(f"{path} is corrupt: not a JSON object")
    return data


def _csv_problem(text: str) -> str | None:
    """What is wrong with a CSV file's structure, or None: every file of the contract is written
    whole, so a last line without its newline, a row with more or fewer fields than the header,
    an empty line or a repeated column name means the file is damaged."""
    if not text.endswith("\n"):
        return "its last line is cut short (no newline at the end)"
    rows = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(rows)
        if not any(header):
            return "line 1 (the header) is empty"
        seen: set[str] = set()
        for name in header:
            if name in seen:
                return f"the header names column '{name}' twice"
            seen.add(name)
        for row in rows:
            if not row:
                return f"line {rows.line_num} is empty"
            if len(row) != len(header):
                return f"line {rows.line_num} has {len(row)} fields, the header has {len(header)}"
    except csv.Error as err:
        return f"line {rows.line_num}: {one_line(err)}"
    return None


def read_csv_strict(path: Path) -> pd.DataFrame | None:
    """A CSV file of the run-directory contract: None when it does not exist, an empty frame
    (no columns) when it is empty (a cell before its first row), CorruptFile when it cannot be
    decoded or _csv_problem finds it damaged. Values are parsed by pandas as they always were;
    whether a column holds numbers is for the caller (numeric_column) to check."""
    import pandas as pd  # here, not at the top: the training side reads no CSV

    if not path.is_file():
        return None
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise CorruptFile(path, one_line(err)) from None
    if not text.strip():
        return pd.DataFrame()
    problem = _csv_problem(text)
    if problem:
        raise CorruptFile(path, problem)
    try:
        return pd.read_csv(io.StringIO(text))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as err:
        raise CorruptFile(path, one_line(err)) from None


def numeric_column(frame: pd.DataFrame, column: str, path: Path, required: bool) -> pd.Series:
    """frame[column] as floats; CorruptFile naming the line when a value is not a number, or
    when required and a value is empty. The conversion is pandas' own (pd.to_numeric)."""
    import numpy as np
    import pandas as pd

    values = frame[column]
    try:
        numbers = pd.to_numeric(values, errors="raise").astype(float)
    except (ValueError, TypeError):
        coerced = pd.to_numeric(values, errors="coerce")
        bad = np.flatnonzero(coerced.isna().to_numpy() & values.notna().to_numpy())
        where = f" (line {bad[0] + 2}: '{values.iloc[bad[0]]}')" if len(bad) else ""
        raise CorruptFile(path, f"a value in column '{column}' is not a number{where}") from None
    if required and numbers.isna().any():
        row = int(np.flatnonzero(numbers.isna())[0]) + 2  # 1-based, after the header
        raise CorruptFile(path, f"line {row} has no '{column}'")
    return numbers


# -- the one reader of run directories ------------------------------------------------------------
# report, check, view, ls, show and the driver's --resume all find and read runs here, and so can
# a notebook: `from pggbench.rundir import latest_run, read_run`.


def run_ids(runs_dir: Path) -> list[str]:
    """Names of the folders in runs_dir that hold a run.json, sorted."""
    if not runs_dir.is_dir():
        return []
    return sorted(p.name for p in runs_dir.iterdir() if (p / "run.json").is_file())


def _valid_choices(runs_dir: Path) -> str:
    names = run_ids(runs_dir)
    if not names:
        return f"{runs_dir} has no runs"
    shown = ", ".join(names[-12:])
    return f"valid runs in {runs_dir}: " + (f"... {shown}" if len(names) > 12 else shown)


def resolve_run(name: str, runs_dir: Path) -> Path:
    """A run id inside runs_dir, or a path to a run directory."""
    if name and "/" not in name and (runs_dir / name).is_dir():
        return runs_dir / name
    path = Path(name)
    if path.is_dir():
        return path
    if path.exists():
        raise RunFileError(f"{name} is not a directory; give a run id or a run directory")
    raise RunFileError(
        f"no run '{name}' (neither a run id in {runs_dir} nor a directory); "
        + _valid_choices(runs_dir)
    )


def created_at(record: dict) -> float:
    """run.json `created` as a UTC timestamp; -inf when it is missing or not ISO 8601."""
    try:
        when = datetime.fromisoformat(str(record.get("created")))
    except ValueError:
        return -math.inf
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return when.timestamp()


def latest_run(runs_dir: Path) -> Path:
    """The run in runs_dir created last: run.json `created` (parsed, so time zones compare),
    then the folder name. A renamed folder keeps its place; a corrupt run is never the latest."""
    candidates = []
    for name in run_ids(runs_dir):
        try:
            record = read_run(runs_dir / name)
        except RunFileError:
            continue  # naming it explicitly says what is wrong with it
        candidates.append((created_at(record), name))
    if not candidates:
        raise RunFileError(
            f"no runs in {runs_dir} (no folder with a valid run.json); make one with `pggbench run`"
        )
    return runs_dir / max(candidates)[1]


def printable(value: object) -> str:
    """Text from a run file with its control characters written out ("\\x1b"): an ESC[2J in a
    run id or a command must not clear the terminal of whoever lists the runs."""
    return "".join(c if c.isprintable() or c == "\n" else ascii(c)[1:-1] for c in str(value))


def shown(value: object) -> str:
    """Text from a run file (a run id, a task name, an error, the command) to print as rich
    markup: printable(), with markup escaped (a "[/]" must not stop a reader with a
    MarkupError)."""
    from rich.markup import escape

    return escape(printable(value))


def one_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def read_run(run_dir: Path, complete: bool = False) -> dict:
    """run.json, checked against the contract (runs/README.md): a JSON object whose `cells` are
    objects with a task, method, integer seed, status and a folder inside the run, no cell twice.
    complete: also what training and `show` need (`config.tasks` with each cell's task and its
    epochs, `config.task_specs`, `methods`, `seeds`). A RunFileError names the file and the
    first thing wrong with it."""
    if not run_dir.is_dir():
        raise RunFileError(f"{run_dir} is not a directory")
    path = run_dir / "run.json"
    if not path.is_file():
        what = "is empty" if not any(run_dir.iterdir()) else "has no run.json"
        raise RunFileError(f"{run_dir} {what}: not a run directory")
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise RunFileError(f"{path} is corrupt: {one_line(err)}") from None
    problem = _record_problem(record) or (_config_problem(record) if complete else None)
    if problem:
        raise RunFileError(f"{path} is corrupt: {problem}")
    return record


def _record_problem(record: object) -> str | None:
    if not isinstance(record, dict):
        return "not a JSON object"
    cells = record.get("cells")
    if not isinstance(cells, list):
        return "no 'cells' list"
    if "config" in record and not isinstance(record["config"], dict):
        return "'config' is not an object"
    seen = set()
    for i, cell in enumerate(cells):
        if not isinstance(cell, dict):
            return f"cell {i} is not an object"
        for key in ("task", "method", "seed", "status", "folder"):
            if key not in cell:
                return f"cell {i} lacks '{key}'"
        for key in ("task", "method", "status", "folder"):
            if not isinstance(cell[key], str):
                return f"cell {i} has a {key} that is not a string"
        if not isinstance(cell["seed"], int) or isinstance(cell["seed"], bool):
            return f"cell {i} has a seed that is not an integer"
        folder = Path(cell["folder"])
        if folder.is_absolute() or ".." in folder.parts:
            return f"cell {i} has a folder outside the run ({cell['folder']})"
        key = (cell["task"], cell["method"], cell["seed"])
        if key in seen:
            return f"cell {i} repeats task {key[0]}, method {key[1]}, seed {key[2]}"
        seen.add(key)
    return None


def _config_problem(record: dict) -> str | None:
    for key, kind in (("id", str), ("created", str), ("config", dict)):
        if not isinstance(record.get(key), kind):
            return f"'{key}' is missing or not a {kind.__name__}"
    config = record["config"]
    for key, kind in (("tasks", dict), ("task_specs", dict), ("methods", list), ("seeds", list)):
        if not isinstance(config.get(key), kind):
            return f"'config.{key}' is missing or not a {kind.__name__}"
    if not all(isinstance(s, int) and not isinstance(s, bool) for s in config["seeds"]):
        return "'config.seeds' holds a seed that is not an integer"
    for i, cell in enumerate(record["cells"]):
        task = cell["task"]
        if task not in config["tasks"] or task not in config["task_specs"]:
            return f"cell {i}'s task '{task}' is not in config.tasks and config.task_specs"
        settings = config["tasks"][task]
        if not isinstance(settings, dict) or not isinstance(settings.get("epochs"), int):
            return f"config.tasks.{task}.epochs is missing or not an integer"
    return None


# -- links: pggbench writes, reads back and deletes only its own files -----------------------------
# pggbench never makes a link inside a run or report folder, so a link there was planted (or
# copied in by hand): a file written, appended to or deleted through it could be anyone's. Every
# writer opens its files with O_NOFOLLOW, and whoever trains a run first refuses one that holds
# a link anywhere, before anything is written.


class LinkRefused(RunFileError):
    """A symbolic link where pggbench keeps a file or folder of its own."""

    def __init__(self, link: Path):
        try:
            target = os.readlink(link)
        except OSError:
            target = "?"
        super().__init__(
            f"{link} is a symbolic link (to {target}) where pggbench keeps a file "
            "of its own, and pggbench never follows a link in a run or report "
            "folder; replace it with the file itself or remove it"
        )


def link_on_the_way(root: Path, path: Path) -> Path | None:
    """The first symbolic link among path's components below root (path included), None when
    each is a plain file or folder or does not exist yet."""
    current = root
    for part in path.relative_to(root).parts:
        current = current / part
        if current.is_symlink():
            return current
    return None


def refuse_links_in(folder: Path) -> None:
    """LinkRefused for the first link anywhere inside folder (it walks without following)."""
    for parent, dirs, files in os.walk(folder):
        for name in sorted(dirs + files):
            if (Path(parent) / name).is_symlink():
                raise LinkRefused(Path(parent) / name)


def open_own(path: Path, flags: int) -> int:
    """os.open of one of pggbench's own files, never through a link (LinkRefused)."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, 0o666 & ~UMASK)
    except OSError:
        if path.is_symlink():  # ELOOP
            raise LinkRefused(path) from None
        raise


def append_text(path: Path, text: str) -> None:
    """Append to one of pggbench's own text files (a cell's log.txt), creating it."""
    fd = open_own(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    with open(fd, "a", encoding="utf-8") as file:
        file.write(text)


# -- who is training a run -----------------------------------------------------------------------

LOCK = ".lock"


class RunLocked(RuntimeError):
    """Another live process trains this run."""


@contextmanager
def run_lock(run_dir: Path, wait_s: float = 2.0) -> Iterator[None]:
    """Hold the run's lock while training it. The lock is an flock on run_dir/.lock: the kernel
    drops it when its process dies (kill -9 included), so a dead run never stays locked."""
    import fcntl
    import time

    fd = open_own(run_dir / LOCK, os.O_RDWR | os.O_CREAT)  # a planted link: LinkRefused
    try:
        deadline = time.monotonic() + wait_s  # `ls` and `show` take it shared for a moment
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                    raise RunLocked(
                        f"run {run_dir} is being trained by another process (pid "
                        f"{holder}); wait for it to end or stop it first"
                    ) from None
                time.sleep(0.1)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def run_is_active(run_dir: Path) -> bool:
    """Whether a live process holds the run's lock (reads only; works on a read-only folder)."""
    import fcntl

    try:
        fd = os.open(run_dir / LOCK, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
