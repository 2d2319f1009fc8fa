"""Faults and bad input, tried as a user would (docs/faults.md lists them): each ends with one
line, a non-zero exit code and nothing lost or half-written."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import (
    as_in_a_terminal,
    error_line,
    in_a_terminal,
    invoke,
    leftovers,
    session_members,
    start,
    wait_for_rows,
)

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

REPO = Path(__file__).resolve().parent.parent
CONSOLE_SCRIPT = Path(sys.executable).with_name("pggbench")


def tiny_run(tmp_path, task_file, *extra, methods="ddpg", run_id="r"):
    result = invoke(
        "run",
        "--task",
        task_file,
        "--methods",
        methods,
        "--seeds",
        1,
        "--preset",
        "quick",
        "--runs-dir",
        tmp_path,
        "--run-id",
        run_id,
        "--quiet",
        *extra,
    )
    assert result.exit_code == 0, result.output
    return tmp_path / run_id


def snapshot(folder: Path) -> dict:
    return {
        p.relative_to(folder): (p.read_bytes() if p.is_file() else None)
        for p in sorted(folder.rglob("*"))
    }


# -- a checkpoint is data ---------------------------------------------------------------------


class _Planted:
    """What an attacker would save as checkpoint.pt: unpickling it runs a shell command."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_checkpoint_runs_nothing_on_resume(tmp_path, tiny_task):
    run_dir = tiny_run(tmp_path, tiny_task())
    cell = run_dir / "tiny" / "ddpg" / "seed_0"
    marker = tmp_path / "owned"
    torch.save({"format": 2, "payload": _Planted(marker)}, cell / "checkpoint.pt")
    record = json.loads((run_dir / "run.json").read_text())
    record["cells"][0]["status"] = "interrupted"
    record["config"]["tasks"]["tiny"]["epochs"] = 2
    (run_dir / "run.json").write_text(json.dumps(record))
    result = invoke("run", "--resume", run_dir, "--epochs", 3, "--quiet")
    assert not marker.exists(), "loading the checkpoint ran the planted command"
    assert result.exit_code == 1
    assert "is not a pggbench checkpoint of plain data (it asks for posix.system)" in result.output


def test_a_real_checkpoint_loads_as_weights_only_data(tmp_path, tiny_task):
    cell = tiny_run(tmp_path, tiny_task()) / "tiny" / "ddpg" / "seed_0"
    # torch's own list of what a weights-only load would refuse: nothing
    assert torch.serialization.get_unsafe_globals_in_checkpoint(cell / "checkpoint.pt") == []


# -- everything is validated before anything is written ------------------------------------------


@pytest.mark.parametrize(
    "edit, flags, expected",
    [
        (('id = "FetchReach-v4"', 'id = "FetchNope-v4"'), [], "env.id 'FetchNope-v4'"),
        (
            ('id = "FetchReach-v4"', 'id = "FetchPush-v4"\nkwargs = { obj_range = 0.2 }'),
            [],
            "env.kwargs {'obj_range': 0.2} are refused by FetchPush-v4",
        ),
        (
            ("hidden = [64, 64]", "hidden = [64, 64]\nbatch_size = -5"),
            [],
            "learner.batch_size = -5: Input should be greater than or equal to 1",
        ),
        (
            ("hidden = [64, 64]", 'hidden = [64, 64]\nlr_actor = "fast"'),
            [],
            "learner.lr_actor = 'fast': Input should be a valid number",
        ),
        (
            ("hidden = [64, 64]", "hidden = [64, 0]"),
            [],
            "every hidden layer width must be at least 1",
        ),
        (None, ["--gamma", "2.5"], "--gamma 2.5: Input should be less than 1"),
        (None, ["--gamma", "-1"], "--gamma -1.0: Input should be greater than 0"),
        (None, ["--precision", "fp8"], "--precision fp8: Input should be 'fp32' or 'bf16'"),
    ],
)
def test_bad_task_or_setting_is_one_line_exit_2_and_writes_nothing(
    tmp_path, tiny_task, edit, flags, expected
):
    task_file = tiny_task()
    if edit is not None:
        text = task_file.read_text()
        assert edit[0] in text
        task_file.write_text(text.replace(edit[0], edit[1], 1))
    runs = tmp_path / "runs"
    result = invoke("run", "--task", task_file, "--preset", "quick", "--runs-dir", runs, *flags)
    assert result.exit_code == 2, result.output
    assert expected in error_line(result)
    assert not runs.exists()


def _mount_tmpfs(path: Path, options: str) -> None:
    path.mkdir()
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")


@pytest.fixture
def small_disk(tmp_path):
    """A real 4 MB file system: a disk that fills up."""
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "size=4m")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk: Path) -> Path:
    filler = disk / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError:
            pass
    return filler


def test_read_only_runs_folder_is_one_line_and_leaves_nothing(tmp_path, tiny_task):
    runs = tmp_path / "ro"
    _mount_tmpfs(runs, "size=1m,ro")
    try:
        result = invoke("run", "--task", tiny_task(), "--preset", "quick", "--runs-dir", runs)
        assert result.exit_code == 2
        assert "Read-only file system; nothing was written" in error_line(result)
    finally:
        subprocess.run(["umount", "-l", str(runs)], check=False)


def test_full_disk_at_the_start_is_one_line_and_leaves_no_empty_run(
    tmp_path, tiny_task, small_disk
):
    filler = fill(small_disk)
    result = invoke(
        "run", "--task", tiny_task(), "--preset", "quick", "--runs-dir", small_disk, "--run-id", "r"
    )
    assert result.exit_code == 2
    assert "No space left on device; nothing was written" in error_line(result)
    assert sorted(p.name for p in small_disk.iterdir()) == [filler.name]


def test_full_disk_mid_run_says_so_and_resume_equals_an_uninterrupted_run(
    tmp_path, tiny_task, small_disk
):
    task_file = tiny_task(epochs=4)
    reference = tiny_run(tmp_path / "ref", task_file, methods="her")
    process = start(
        "run",
        "--task",
        task_file,
        "--methods",
        "her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--workers",
        1,
        "--runs-dir",
        small_disk,
        "--run-id",
        "r",
        "--quiet",
    )
    cell = small_disk / "r" / "tiny" / "her" / "seed_0"
    wait_for_rows(cell / "metrics.csv", 1, process)
    filler = fill(small_disk)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 1, output
    assert "No space left on device" in output
    assert "inline_container" not in output
    filler.unlink()
    resumed = invoke("run", "--resume", small_disk / "r", "--quiet")
    assert resumed.exit_code == 0, resumed.output
    pd.testing.assert_frame_equal(
        pd.read_csv(cell / "metrics.csv").drop(columns=["wall_time_s"]),
        pd.read_csv(reference / "tiny" / "her" / "seed_0" / "metrics.csv").drop(
            columns=["wall_time_s"]
        ),
    )


# -- managing a job ------------------------------------------------------------------------------


def test_a_second_resume_of_a_run_in_training_is_refused(tmp_path, tiny_task):
    process = start(
        "run",
        "--task",
        tiny_task(epochs=12, cycles=4),
        "--methods",
        "her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--workers",
        1,
        "--runs-dir",
        tmp_path,
        "--run-id",
        "r",
        "--quiet",
    )
    try:
        wait_for_rows(tmp_path / "r" / "tiny" / "her" / "seed_0" / "metrics.csv", 1, process)
        before = (tmp_path / "r" / "run.json").read_bytes()
        second = invoke("run", "--resume", tmp_path / "r", "--quiet")
        assert second.exit_code == 2
        assert f"is being trained by another process (pid {process.pid})" in error_line(second)
        assert (tmp_path / "r" / "run.json").read_bytes() == before
        shown = invoke("show", tmp_path / "r")
        assert "being trained now" in shown.output and "running" in shown.output
        live = invoke("report", tmp_path / "r", "--out", tmp_path / "live", "--reps", 100)
        assert live.exit_code == 0, live.output
        assert "1 running" in (tmp_path / "live" / "report.md").read_text()
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate(timeout=60)
    # the lock died with its process: the run is shown as interrupted, and resumes
    shown = invoke("show", tmp_path / "r")
    assert shown.exit_code == 0
    assert "interrupted" in shown.output and "running" not in shown.output
    assert f"resume with\n  pggbench run --resume {tmp_path / 'r'}" in shown.output
    listed = invoke("ls", "--runs-dir", tmp_path)
    assert "1 interrupted" in listed.output
    # and `report` reads it as show does (it printed 'running' for a dead run's cells)
    dead = invoke("report", tmp_path / "r", "--out", tmp_path / "dead", "--reps", 100)
    assert dead.exit_code == 0, dead.output
    text = (tmp_path / "dead" / "report.md").read_text()
    assert "1 interrupted" in text and "running" not in text
    assert invoke("run", "--resume", tmp_path / "r", "--quiet").exit_code == 0


def test_a_killed_driver_leaves_no_worker_behind(tmp_path, tiny_task):
    """kill -9 of the driver alone: its worker ends the cell at the end of the epoch it is in,
    with that epoch's files and checkpoint written, and exits (it does not wait for the dead
    driver's next job), and the run resumes to the end."""
    process = start(
        "run",
        "--task",
        tiny_task(epochs=12, cycles=4),
        "--methods",
        "her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--workers",
        1,
        "--runs-dir",
        tmp_path,
        "--run-id",
        "r",
        "--quiet",
    )
    metrics = tmp_path / "r" / "tiny" / "her" / "seed_0" / "metrics.csv"
    try:
        wait_for_rows(metrics, 1, process)
        process.kill()  # the driver only: its worker is left to find out
        process.communicate(timeout=60)
        deadline = time.monotonic() + 120
        while session_members(process.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert session_members(process.pid) == []
    finally:
        for pid in session_members(process.pid):
            os.kill(pid, signal.SIGKILL)
    assert 1 <= len(pd.read_csv(metrics)) < 12
    assert invoke("run", "--resume", tmp_path / "r", "--quiet").exit_code == 0
    assert list(pd.read_csv(metrics)["epoch"]) == list(range(1, 13))


@pytest.mark.parametrize("delay_s", [0.2, 1.5, 4.0])
def test_ctrl_c_at_any_moment_is_one_message_and_exit_130(tmp_path, tiny_task, delay_s):
    """While the command imports, calibrates, or its workers import torch."""
    process = start(
        "run",
        "--task",
        tiny_task(epochs=40),
        "--methods",
        "ddpg,her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--workers",
        2,
        "--runs-dir",
        tmp_path,
        "--quiet",
        command=[str(CONSOLE_SCRIPT)],
    )
    time.sleep(delay_s)
    os.killpg(process.pid, signal.SIGINT)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert "interrupted" in output
    runs = list(tmp_path.glob("*/run.json"))
    if "nothing was written" in output:
        assert runs == []
    else:  # the command as the user typed it, so that it can be pasted
        assert f"{CONSOLE_SCRIPT} run --resume {runs[0].parent}" in output


# A Ctrl-C while pggbench.cli is imported, as pydantic-core met one in CI: the library catches
# the KeyboardInterrupt and raises another error, with the interrupt in its text only.
_CTRL_C_IN_AN_IMPORT = """
import os, signal, sys, time
class SwallowsTheInterrupt:
    def find_spec(self, name, path=None, target=None):
        if name == "pggbench.cli":
            sys.meta_path.remove(self)
            caught = False
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)
            except KeyboardInterrupt:
                caught = True
            if caught:  # raised outside the handler: no __context__ says what it was
                raise RuntimeError("SchemaError: KeyboardInterrupt")
        return None
sys.meta_path.insert(0, SwallowsTheInterrupt())
sys.argv = ["pggbench", "--help"]
from pggbench.__main__ import main

main()
"""


def test_ctrl_c_inside_an_import_that_swallows_it_is_one_message_and_exit_130():
    """The Ctrl-C waits for the imports to end, so no library's handling of it mid-import can
    turn it into a traceback; the command then ends at once, before --help prints."""
    process = start(command=[sys.executable, "-c", _CTRL_C_IN_AN_IMPORT])
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 130, output
    assert output.strip() == "interrupted before the command started: nothing was written"


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads /proc")
def test_a_local_worker_has_sigint_blocked_from_its_first_instruction():
    """A Ctrl-C while a worker is still starting Python (before the pool's initializer) never
    reaches it: the kernel's record of the new process, read at once, has SIGINT blocked, and
    the driver's own mask is as before."""
    import multiprocessing

    from pggbench import grid

    def blocked(pid: int | str) -> bool:
        status = Path(f"/proc/{pid}/status").read_text()
        mask = int(re.search(r"SigBlk:\s*([0-9a-f]+)", status).group(1), 16)
        return bool(mask & (1 << (signal.SIGINT - 1)))

    assert not blocked("self")
    before = {p.pid for p in multiprocessing.active_children()}
    submit, cancel = grid._start_backend(grid.Backend(workers=1))
    future = submit([{}])  # not a job: the worker returns a failure, which is not the point
    try:
        workers = [p.pid for p in multiprocessing.active_children() if p.pid not in before]
        assert len(workers) == 1
        assert blocked(workers[0])
        assert not blocked("self")
    finally:
        cancel([future])


CTRL_C_IN_SUBMIT = """
import os, signal, threading, time
from concurrent.futures import ProcessPoolExecutor
from pggbench import grid

# a thread that does not block SIGINT, as rich's refresh thread of a run's progress bars
threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
spawn = ProcessPoolExecutor.submit
def submit_with_a_ctrl_c(self, fn, *args):
    os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the pool spawns its worker
    return spawn(self, fn, *args)
ProcessPoolExecutor.submit = submit_with_a_ctrl_c
submit, cancel = grid._start_backend(grid.Backend(workers=1))
try:
    future = submit([{}])
    time.sleep(2)
    print("lost")
except KeyboardInterrupt:
    print("interrupted")
cancel([future] if "future" in dir() else [])
"""


def test_a_ctrl_c_while_the_pool_spawns_a_worker_reaches_the_driver():
    """Blocking SIGINT while the pool spawns a worker blocks it in that thread only: the
    kernel hands a Ctrl-C of that moment to another thread of the driver. It used to meet
    SIG_IGN there and vanish (a run went on training after its Ctrl-C, under load); now it
    is raised in the driver once submit is done."""
    got = subprocess.run(
        [sys.executable, "-c", CTRL_C_IN_SUBMIT],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=as_in_a_terminal,  # SIGINT as a terminal leaves it, however pytest was started
    )
    assert got.stdout.strip() == "interrupted", got.stdout + got.stderr


def test_a_plan_over_an_hour_asks_on_a_terminal_and_no_writes_nothing(tmp_path):
    code, output = in_a_terminal(
        ["run", "--methods", "ddpg,her,pgg", "--seeds", "5", "--runs-dir", str(tmp_path)], b"n\n"
    )
    assert "This plan takes about" in output and "Start it? [y/N]" in output, output
    assert code == 1 and "nothing was started" in output
    assert list(tmp_path.iterdir()) == []
    # the plan is wrapped at word boundaries: every word of it is whole on one line
    lines = [re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", line).strip() for line in output.splitlines()]
    plan = " ".join(line for line in lines if line)
    for word in ("hand-egg-rotate-fixed-easy:", "calibration", "distance", "episodes"):
        assert word in plan.split(), plan
    assert max(len(line) for line in lines) <= 80


def test_yes_skips_the_question_on_a_terminal(tmp_path):
    """The plan that asks above (over an hour, on a terminal) with --yes: no question, the run
    folder is written and training starts (then a Ctrl-C stops it)."""
    code, output = in_a_terminal(
        ["run", "--methods", "ddpg", "--seeds", "1", "--runs-dir", str(tmp_path), "--yes"],
        b"n\n",
        stop_when=lambda: bool(list(tmp_path.glob("*/run.json"))),
    )
    assert "This plan takes about" not in output and "Start it?" not in output, output
    assert code == 130 and list(tmp_path.glob("*/run.json")), output


def test_scripts_are_never_asked(tmp_path, tiny_task):
    result = invoke(
        "run",
        "--task",
        tiny_task(),
        "--methods",
        "ddpg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--runs-dir",
        tmp_path,
        "--yes",
        "--quiet",
    )
    assert result.exit_code == 0 and "Start it?" not in result.output


def test_resume_with_more_epochs_equals_a_run_of_that_many(tmp_path, tiny_task):
    task_file = tiny_task(epochs=2)
    short = tiny_run(tmp_path, task_file, methods="pgg", run_id="short")
    extended = invoke("run", "--resume", short, "--epochs", 4, "--quiet")
    assert extended.exit_code == 0, extended.output
    straight = tiny_run(tmp_path, task_file, "--epochs", 4, methods="pgg", run_id="straight")
    for name in ("metrics.csv", "cycles.csv", "eval_episodes.csv"):
        a = pd.read_csv(short / "tiny" / "pgg" / "seed_0" / name)
        b = pd.read_csv(straight / "tiny" / "pgg" / "seed_0" / name)
        pd.testing.assert_frame_equal(
            a.drop(columns=["wall_time_s"], errors="ignore"),
            b.drop(columns=["wall_time_s"], errors="ignore"),
        )
    record = json.loads((short / "run.json").read_text())
    assert record["config"]["tasks"]["tiny"]["epochs"] == 4
    # each training session records the code it ran
    assert len(record["segments"]) == 2
    assert all(len(s["git"]["commit"] or "") in (0, 40) for s in record["segments"])
    shorter = invoke("run", "--resume", short, "--epochs", 3)
    assert shorter.exit_code == 2 and "not shorten it" in error_line(shorter)


# -- tasks ---------------------------------------------------------------------------------------


def test_tasks_takes_a_task_file_and_shows_its_initial_distance(tmp_path, tiny_task):
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    task_file = tiny_task()
    env = gym.make("FetchReach-v4").unwrapped
    obs, _ = env.reset(seed=0)
    target = np.array([1.162, 0.929, 0.685])
    expected = float(np.linalg.norm(obs["achieved_goal"] - target))
    env.close()
    result = invoke("tasks", task_file)
    assert result.exit_code == 0, result.output
    assert "tiny" in result.output and f"{expected:.3f}" in result.output
    missing = invoke("tasks", tmp_path / "nope.toml")
    assert missing.exit_code == 2 and "does not exist" in error_line(missing)


def test_a_wheel_install_finds_its_tasks_from_any_folder(tmp_path):
    pytest.importorskip("setuptools")
    source, wheel_dir, target = tmp_path / "src", tmp_path / "wheel", tmp_path / "site"
    source.mkdir()
    for part in ("pyproject.toml", "README.md", "pggbench", "tasks"):  # what a wheel is built of
        copy = shutil.copytree if (REPO / part).is_dir() else shutil.copy
        copy(
            REPO / part,
            source / part,
            **({"ignore": shutil.ignore_patterns("__pycache__")} if (REPO / part).is_dir() else {}),
        )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(source),
        ],
        check=True,
        capture_output=True,
    )
    wheel = next(wheel_dir.glob("pggbench-*.whl"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    listed = subprocess.run(
        [sys.executable, "-m", "pggbench", "tasks", "--no-measure"],
        cwd=elsewhere,
        env={**os.environ, "PYTHONPATH": str(target)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert listed.returncode == 0, listed.stderr
    # every subpackage comes from the wheel, not from the checkout an editable install maps
    for module in ("pggbench.cli", "pggbench.report", "pggbench.trackers"):
        where = subprocess.run(
            [sys.executable, "-c", f"import {module} as m; print(m.__file__)"],
            cwd=elsewhere,
            env={**os.environ, "PYTHONPATH": str(target)},
            capture_output=True,
            text=True,
        ).stdout
        assert str(target) in where, (module, where)
    shipped = sorted(p.stem for p in (REPO / "tasks").glob("*.toml"))
    assert [name for name in shipped if name in listed.stdout] == shipped
    assert (
        str(target)
        in subprocess.run(
            [sys.executable, "-c", "import pggbench.task as t; print(t.TASKS_DIR)"],
            cwd=elsewhere,
            env={**os.environ, "PYTHONPATH": str(target)},
            capture_output=True,
            text=True,
        ).stdout
    )


# -- help ----------------------------------------------------------------------------------------


def test_help_shows_every_default_and_flags_take_no_value():
    result = invoke("run", "--help")
    # one line, and a name the help wrapped at one of its hyphens ("hand-\negg-...") made whole
    text = re.sub(r"(?<=\w)- (?=\w)", "-", " ".join(result.output.split()))
    for shown in (
        "[default: (hand-egg-rotate-fixed-easy, the paper's Easy)]",
        "[default: (ddpg,her,pgg)]",
        "[default: (5)]",
        "[default: (authors where every task has it, else paper)]",
        "[default: (fp32)]",
        "[default: (0.98)]",
        "[default: (the number of cores)]",
        "pip install 'pggbench[ray]'",
    ):
        assert shown in text, shown
    assert "<bool>" not in text
    assert "--pgg-allow-drops Let PGG" in text and "--quiet Plain" in text


def test_a_ctrl_c_that_broke_an_import_is_still_a_ctrl_c():
    """A C extension (mujoco) whose import a Ctrl-C interrupts raises ImportError: initialization
    failed, from the KeyboardInterrupt; pggbench treats it as the Ctrl-C it is."""
    from pggbench import is_ctrl_c

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise ImportError("initialization failed") from interrupt
    except ImportError as err:
        assert is_ctrl_c(err)
    assert not is_ctrl_c(ImportError("no module named x"))


def test_extending_a_run_committed_without_checkpoints_retrains_to_the_same_numbers(
    tmp_path, tiny_task
):
    """A result committed as contract files only (benchmarks/results/): --epochs retrains its
    cells from the start, and they end as a run of that many epochs does."""
    import shutil

    task_file = tiny_task(epochs=2)
    short = tiny_run(tmp_path, task_file, methods="her", run_id="committed")
    cell = short / "tiny" / "her" / "seed_0"
    (cell / "checkpoint.pt").unlink()
    shutil.rmtree(cell / "replay")
    assert invoke("run", "--resume", short, "--epochs", 3, "--quiet").exit_code == 0
    straight = tiny_run(tmp_path, task_file, "--epochs", 3, methods="her", run_id="straight")
    pd.testing.assert_frame_equal(
        pd.read_csv(cell / "metrics.csv").drop(columns=["wall_time_s"]),
        pd.read_csv(straight / "tiny" / "her" / "seed_0" / "metrics.csv").drop(
            columns=["wall_time_s"]
        ),
    )


# -- hostile folders: links planted in a run -----------------------------------------------------


def checksums(folder: Path) -> dict:
    """Every file under folder (links as links) with its bytes' hash: a tree outside the run that
    an attack must leave as it was."""
    import hashlib

    return {
        str(p.relative_to(folder)): (
            os.readlink(p) if p.is_symlink() else hashlib.sha256(p.read_bytes()).hexdigest()
        )
        for p in sorted(folder.rglob("*"))
        if p.is_symlink() or p.is_file()
    }


def decoy_tree(tmp_path: Path) -> Path:
    """A user's files beside the run: a thesis, and a folder of numpy archives."""
    decoy = tmp_path / "home"
    (decoy / "data").mkdir(parents=True)
    (decoy / "thesis.tex").write_text("\\documentclass{article} % years of work\n")
    np.savez(decoy / "data" / "epoch_00001.npz", x=np.arange(3))
    np.savez(decoy / "data" / "results.npz", x=np.arange(5))
    (decoy / "notes.txt").write_text("keep me\n")
    return decoy


@pytest.mark.parametrize(
    "planted, target",
    [
        (".lock", "thesis.tex"),  # the lock's pid went into the file
        ("tiny/ddpg/seed_0/replay", "data"),  # save() removed every chunk it did not list
        ("tiny/ddpg/seed_0/log.txt", "notes.txt"),  # appended to
        ("tiny/ddpg/seed_0/checkpoint.pt", "thesis.tex"),  # read as the cell's state
        ("tiny/ddpg", "data"),  # a whole method's folder elsewhere
    ],
)
def test_a_planted_link_in_a_run_is_refused_on_resume_and_nothing_changes(
    tmp_path, tiny_task, planted, target
):
    run_dir = tiny_run(tmp_path / "runs", tiny_task())
    decoy = decoy_tree(tmp_path)
    link = run_dir / planted
    if link.is_dir():  # the attacker copies the run's own files there, so that training goes on
        shutil.copytree(link, decoy / target, dirs_exist_ok=True)
        shutil.rmtree(link)
    else:
        link.unlink()
    link.symlink_to(decoy / target)
    outside, inside = checksums(decoy), checksums(run_dir)
    result = invoke("run", "--resume", run_dir, "--epochs", 3, "--quiet")
    assert result.exit_code == 2, result.output
    assert f"{link} is a symbolic link (to {decoy / target})" in error_line(result)
    assert checksums(decoy) == outside
    assert checksums(run_dir) == inside


# -- a task is data: it never imports code -----------------------------------------------------

_PLANTED_MODULE = "from pathlib import Path\nPath('imported').write_text('ran')\n"


def _pggbench_in(folder: Path, *args, **env) -> subprocess.CompletedProcess:
    """`python -m pggbench ...` started in folder, so a module planted there is importable."""
    return subprocess.run(
        [sys.executable, "-m", "pggbench", *map(str, args)],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **env},
    )


def test_a_task_naming_a_module_imports_nothing_unless_allowed(tmp_path, tiny_task):
    (tmp_path / "planted.py").write_text(_PLANTED_MODULE)
    task_file = tiny_task()
    task_file.write_text(
        task_file.read_text().replace('id = "FetchReach-v4"', 'id = "planted:FetchReach-v4"')
    )
    refused = _pggbench_in(tmp_path, "tasks", task_file)
    assert refused.returncode == 2, refused.stderr
    assert not (tmp_path / "imported").exists()
    [line] = [line for line in refused.stderr.splitlines() if line.strip()]
    assert "env.id" in line and "would have gymnasium import the module 'planted'" in line
    assert "PGGBENCH_ENV_MODULES=planted" in line
    allowed = _pggbench_in(tmp_path, "tasks", task_file, PGGBENCH_ENV_MODULES="planted")
    assert allowed.returncode == 0, allowed.stderr
    assert (tmp_path / "imported").read_text() == "ran"


def test_a_run_json_naming_a_module_imports_nothing_on_resume(tmp_path, tiny_task):
    run_dir = tiny_run(tmp_path / "runs", tiny_task())
    (tmp_path / "planted.py").write_text(_PLANTED_MODULE)
    record = json.loads((run_dir / "run.json").read_text())
    record["config"]["task_specs"]["tiny"]["env"]["id"] = "planted:FetchReach-v4"
    (run_dir / "run.json").write_text(json.dumps(record))
    (run_dir / ".lock").unlink()  # taken before run.json is read under it: not the point here
    inside = checksums(run_dir)
    resumed = _pggbench_in(tmp_path, "run", "--resume", run_dir, "--epochs", 3, "--quiet")
    assert resumed.returncode == 2, resumed.stdout + resumed.stderr
    assert not (tmp_path / "imported").exists()
    [line] = [line for line in resumed.stderr.splitlines() if line.strip()]
    assert "config.task_specs: env.id" in line and "PGGBENCH_ENV_MODULES=planted" in line
    (run_dir / ".lock").unlink()
    assert checksums(run_dir) == inside


# -- text from run files is shown as text ---------------------------------------------------------


def test_markup_and_control_characters_in_run_files_are_shown_as_text(
    tmp_path, tiny_task, monkeypatch
):
    """A '[/]' in a run id, a task name, an error or the command, and an ESC[2J (clear the
    screen), printed by ls, show and report as the characters they are."""
    run_dir = tiny_run(tmp_path / "runs", tiny_task())
    record = json.loads((run_dir / "run.json").read_text())
    hostile = "t[/]\x1b[2J"
    record["id"] = f"run {hostile}"
    record["command"] = ["pggbench", f"--x={hostile}"]
    record["config"]["tasks"] = {hostile: record["config"]["tasks"]["tiny"]}
    record["config"]["task_specs"] = {hostile: record["config"]["task_specs"]["tiny"]}
    record["cells"][0].update(task=hostile, status="failed", error=f"[/]boom {hostile}")
    (run_dir / "run.json").write_text(json.dumps(record))
    written = hostile.replace("\x1b", "\\x1b")  # as the reader prints it
    monkeypatch.chdir(tmp_path)
    for args in (
        ["ls", "--runs-dir", tmp_path / "runs"],
        ["show", run_dir],
        ["report", run_dir, "--reps", 100],
    ):
        result = invoke(*args)
        assert result.exception is None or isinstance(result.exception, SystemExit), (
            args,
            result.exception,
        )
        assert result.exit_code == 0, (args, result.output)
        assert "\x1b" not in result.output, args
        assert written in " ".join(result.output.split()), (args, result.output)
    shown = invoke("show", run_dir).output
    assert f"[/]boom {written}" in shown and f"command: pggbench --x={written}" in shown


def test_sigterm_to_the_driver_ends_like_ctrl_c(tmp_path, tiny_task):
    """kill (SIGTERM) of the driver alone, as `timeout` or Slurm's scancel sends it: its worker
    is stopped before it exits, the run is marked interrupted, one message gives the resume
    command, and the run resumes to the end."""
    process = start(
        "run",
        "--task",
        tiny_task(epochs=12, cycles=4),
        "--methods",
        "her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--workers",
        1,
        "--runs-dir",
        tmp_path,
        "--run-id",
        "r",
        "--quiet",
    )
    cell = tmp_path / "r" / "tiny" / "her" / "seed_0"
    try:
        wait_for_rows(cell / "metrics.csv", 1, process)
        os.kill(process.pid, signal.SIGTERM)
        output, _ = process.communicate(timeout=120)
        left = leftovers(process.pid)  # the driver has exited: its worker must be gone
    finally:
        for pid in session_members(process.pid):
            os.kill(pid, signal.SIGKILL)
    assert process.returncode == 143, output
    assert left == {}
    assert "Traceback" not in output
    assert (
        f"terminated (SIGTERM): finished cells and checkpoints are kept; resume with\n"
        f"  {Path(sys.executable).name} -m pggbench.cli run --resume {tmp_path / 'r'}"
        in output.replace(sys.executable, Path(sys.executable).name)
    ), output
    [row] = json.loads((tmp_path / "r" / "run.json").read_text())["cells"]
    assert row["status"] == "interrupted"
    rows = len(pd.read_csv(cell / "metrics.csv"))
    assert 1 <= rows < 12 and (cell / "checkpoint.pt").is_file()
    time.sleep(2)
    assert len(pd.read_csv(cell / "metrics.csv")) == rows  # nobody trains it any more
    assert invoke("run", "--resume", tmp_path / "r", "--quiet").exit_code == 0
    assert list(pd.read_csv(cell / "metrics.csv")["epoch"]) == list(range(1, 13))
