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
import os
import platform
import secrets
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

RUN_FORMAT = 1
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
            out = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True,
                                 text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def versions() -> dict:
    found = {"python": platform.python_version()}
    for package in ("pggbench", "torch", "mujoco", "gymnasium", "gymnasium-robotics", "numpy",
                    "rerun-sdk"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return found


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def new_run_record(run_id: str, config: dict, cells: list[dict]) -> dict:
    return {
        "format": RUN_FORMAT,
        "id": run_id,
        "created": now(),
        "command": sys.argv[:],
        "config": config,
        "git": git_state(),
        "versions": versions(),
        "host": {"machine": platform.machine(), "cpus": os.cpu_count()},
        "cells": cells,
    }


class RunFileError(ValueError):
    """A run file that is missing, truncated or not what the contract says: one line, naming it."""


def read_run(run_dir: Path) -> dict:
    """run.json, checked against the contract (runs/README.md): a RunFileError names the file and
    the first thing wrong with it."""
    path = run_dir / "run.json"
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFileError(f"no run at {run_dir} (no run.json)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise RunFileError(f"{path}: cannot be read ({err})") from None
    except json.JSONDecodeError as err:
        raise RunFileError(f"{path}: not valid JSON ({err})") from None
    _check_run_record(record, path)
    return record


def _check_run_record(record, path: Path) -> None:
    def wrong(what: str) -> RunFileError:
        return RunFileError(f"{path}: {what}")

    if not isinstance(record, dict):
        raise wrong(f"a JSON object was expected, not {type(record).__name__}")
    for key, kind in (("id", str), ("created", str), ("config", dict), ("cells", list)):
        if not isinstance(record.get(key), kind):
            raise wrong(f"'{key}' is missing or not a {kind.__name__}")
    config = record["config"]
    for key in ("tasks", "task_specs", "methods", "seeds"):
        if key not in config:
            raise wrong(f"'config.{key}' is missing")
    if not isinstance(config["tasks"], dict) or not isinstance(config["task_specs"], dict):
        raise wrong("'config.tasks' and 'config.task_specs' must be objects")
    for i, cell in enumerate(record["cells"]):
        if not isinstance(cell, dict):
            raise wrong(f"cells[{i}] is not an object")
        for key, kind in (("task", str), ("method", str), ("seed", int), ("status", str),
                          ("folder", str)):
            if not isinstance(cell.get(key), kind) or isinstance(cell.get(key), bool):
                raise wrong(f"cells[{i}].{key} is missing or not a {kind.__name__}")
        folder = Path(cell["folder"])
        if folder.is_absolute() or ".." in folder.parts:
            raise wrong(f"cells[{i}].folder '{cell['folder']}' is not a folder inside the run")
        if cell["task"] not in config["tasks"] or cell["task"] not in config["task_specs"]:
            raise wrong(f"cells[{i}].task '{cell['task']}' is not in config.tasks")
        if not isinstance(config["tasks"][cell["task"]], dict) or \
                not isinstance(config["tasks"][cell["task"]].get("epochs"), int):
            raise wrong(f"config.tasks.{cell['task']}.epochs is missing")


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

    fd = os.open(run_dir / LOCK, os.O_RDWR | os.O_CREAT, 0o666 & ~UMASK)
    try:
        deadline = time.monotonic() + wait_s  # `ls` and `show` take it shared for a moment
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                    raise RunLocked(f"run {run_dir} is being trained by another process (pid "
                                    f"{holder}); wait for it to end or stop it first") from None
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
        fd = os.open(run_dir / LOCK, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
