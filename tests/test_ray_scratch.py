"""The Ray backend without a shared file system (--ray-files copy, the default), on a real
two-node Ray on this machine: a head with no CPUs (so no cell can run on it) and a worker node
with a temp dir of its own, started in a mount namespace of its own where the driver's runs
folder is an empty tmpfs: a cell that wrote the driver's path would write where the driver
never sees it. The cells train in the node's scratch and the driver writes what they send.

Same token handling as tests/test_ray.py (its helpers start and stop the processes).
"""

import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import error_line, invoke, start, wait_for_rows
from test_ray import (
    AUTH_VARS,
    RAY,
    START_S,
    Head,
    reread_ray_auth,
    session_members,
    start_head,
    stop_head,
    use_token,
)

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

ray = pytest.importorskip("ray")

# the head notices a dead node in about 3 s, not Ray's default 30 s or so
FAST_HEALTH_CHECKS = {
    "RAY_health_check_period_ms": "1000",
    "RAY_health_check_timeout_ms": "1000",
    "RAY_health_check_failure_threshold": "3",
}


def can_unshare() -> bool:
    try:
        return (
            subprocess.run(
                ["unshare", "--mount", "true"], capture_output=True, timeout=10, check=False
            ).returncode
            == 0
        )
    except (OSError, subprocess.TimeoutExpired):
        return False


@dataclass
class Cluster:
    head: Head
    root: Path  # the head's folder
    runs: Path  # the driver's runs folder: an empty tmpfs in the worker node's namespace
    hidden: bool  # whether the node really cannot see `runs` (unshare worked)
    node: subprocess.Popen | None = None
    node_dir: Path | None = None  # the worker node's --temp-dir

    def start_node(self, name: str) -> None:
        """A worker node (2 CPUs) with its own temp dir, in its own mount namespace."""
        self.node_dir = self.root / name
        (self.node_dir / "home").mkdir(parents=True)
        env = {k: v for k, v in os.environ.items() if k not in AUTH_VARS}
        env.update(
            HOME=str(self.node_dir / "home"),
            RAY_AUTH_MODE="token",
            RAY_AUTH_TOKEN=self.head.token,
            RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S="0",
        )
        command = [
            RAY,
            "start",
            "--block",
            "--address",
            self.head.address,
            "--temp-dir",
            str(self.node_dir / "ray"),
            "--num-cpus",
            "2",
            "--disable-usage-stats",
        ]
        if self.hidden:  # mount the tmpfs, then become `ray start` (same pid, same session)
            command = [
                "unshare",
                "--mount",
                "--propagation",
                "private",
                "sh",
                "-c",
                f'mount -t tmpfs tmpfs "{self.runs}" && exec "$@"',
                "sh",
                *command,
            ]
        log = self.node_dir / "node.log"
        with open(log, "wb") as out:
            self.node = subprocess.Popen(
                command,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        ray.shutdown()  # an in-process `pggbench run` before stays connected
        ray.init(address=self.head.address, log_to_driver=False, configure_logging=False)
        try:
            deadline = time.monotonic() + START_S
            while not any(
                n["Alive"] and str(self.node_dir) in n["ObjectStoreSocketName"] for n in ray.nodes()
            ):
                if self.node.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"the worker node did not start:\n{log.read_text()}", pytrace=False)
                time.sleep(0.3)
        finally:
            ray.shutdown()

    def kill_node(self) -> None:
        """SIGKILL everything of the worker node, as when its machine is lost."""
        for pid in session_members(self.node.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.node.wait(timeout=30)

    def stop_node(self) -> None:
        if self.node is not None:
            stop_head(self.node)
            self.node = None


@pytest.fixture(scope="module")
def cluster():
    root = Path(tempfile.mkdtemp(prefix="pggscr-"))  # short: Ray's unix sockets live under it
    runs = root / "driver-runs"
    runs.mkdir()
    try:
        with pytest.MonkeyPatch.context() as env:
            process, head = start_head(root, num_cpus=0, extra_env=FAST_HEALTH_CHECKS)
            made = Cluster(head, root, runs, can_unshare())
            try:
                use_token(env, head)
                made.start_node("node-a")
                yield made
            finally:
                ray.shutdown()
                made.stop_node()
                stop_head(process)
        reread_ray_auth()
    finally:
        shutil.rmtree(root, ignore_errors=True)


# -- comparing a cell folder with a local run's ------------------------------------------------

STAMP = re.compile(r"^\S+ ")  # log.txt's time stamp
ATTEMPT = re.compile(r"started \S+")


def log_lines(path: Path) -> list[str]:
    return [ATTEMPT.sub("started", STAMP.sub("", line)) for line in path.read_text().splitlines()]


def same_state(a, b, where="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            same_state(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            same_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, float) and (where.endswith("wall_time_s") or where == "/counters[3]"):
        pass  # the clock (Cell.state_dict's counters end with wall_time_s)
    else:
        assert a == b, where


def assert_same_cell(local: Path, other: Path, resumed: bool = False) -> None:
    """Same files; the same bytes but for what runs/README.md says varies: wall_time_s (in
    metrics.csv and the checkpoint), log.txt's time stamps and attempt ids, the zip time stamps
    of replay chunks, the Rerun recording (its own ids and times). A resumed cell's log has
    each attempt's lines."""
    files = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(other).as_posix() for p in other.rglob("*") if p.is_file())
    assert {
        "config.json",
        "metrics.csv",
        "cycles.csv",
        "eval_episodes.csv",
        "eval_paths.csv",
        "log.txt",
        "goals.rrd",
        "checkpoint.pt",
    } <= set(files)
    for name in files:
        a, b = local / name, other / name
        if name == "metrics.csv":
            pd.testing.assert_frame_equal(
                pd.read_csv(a).drop(columns=["wall_time_s"]),
                pd.read_csv(b).drop(columns=["wall_time_s"]),
            )
        elif name == "log.txt":
            if not resumed:
                assert log_lines(a) == log_lines(b)
            else:  # a resumed cell: the same epochs, each once
                assert [x for x in log_lines(a) if x.startswith("epoch")] == [
                    x for x in log_lines(b) if x.startswith("epoch")
                ]
        elif name.endswith(".npz"):
            with np.load(a) as x, np.load(b) as y:
                assert x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)
        elif name == "checkpoint.pt":
            same_state(torch.load(a, weights_only=True), torch.load(b, weights_only=True))
        elif name != "goals.rrd":
            assert a.read_bytes() == b.read_bytes(), name


def statuses(run: Path) -> list[str]:
    return [c["status"] for c in json.loads((run / "run.json").read_text())["cells"]]


# -- the tests ----------------------------------------------------------------------------------


def test_cells_train_in_the_nodes_scratch_and_the_driver_gets_a_local_runs_files(
    tmp_path, tiny_task, cluster
):
    task = tiny_task()
    common = [
        "--task",
        task,
        "--methods",
        "her,pgg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--run-id",
        "copied",
        "--quiet",
    ]
    local = invoke("run", *common, "--runs-dir", tmp_path, "--workers", 2)
    assert local.exit_code == 0, local.output
    driver = start(
        "run",
        *common,
        "--runs-dir",
        cluster.runs,
        "--backend",
        "ray",
        "--address",
        cluster.head.address,
    )
    scratch = cluster.node_dir / "ray" / "pggbench-scratch" / "copied"
    trained_there = set()
    while driver.poll() is None:  # the node's scratch holds each cell while it trains
        trained_there |= {p.parts[-3] for p in scratch.glob("*/tiny/*/seed_0/checkpoint.pt")}
        time.sleep(0.1)
    output = driver.stdout.read()
    assert driver.returncode == 0, output
    assert "files through Ray" in output
    assert trained_there == {"her", "pgg"}
    assert not scratch.exists()  # removed once the driver had every file
    assert not (cluster.root / "ray" / "pggbench-scratch").exists()  # nothing ran on the head
    assert statuses(cluster.runs / "copied") == ["done", "done"]
    for method in ("her", "pgg"):
        folder = f"tiny/{method}/seed_0"
        assert_same_cell(tmp_path / "copied" / folder, cluster.runs / "copied" / folder)


def test_the_node_does_not_see_the_drivers_runs_folder(tiny_task, cluster):
    """The control for the test above: --ray-files shared, whose cells write the driver's path,
    trains there but leaves the driver's run without a cell file."""
    if not cluster.hidden:
        pytest.skip("unshare --mount is not allowed here: the node sees the driver's folder")
    result = invoke(
        "run",
        "--task",
        tiny_task(epochs=1),
        "--methods",
        "ddpg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--run-id",
        "shared",
        "--quiet",
        "--runs-dir",
        cluster.runs,
        "--backend",
        "ray",
        "--address",
        cluster.head.address,
        "--ray-files",
        "shared",
    )
    assert result.exit_code == 0, result.output
    assert statuses(cluster.runs / "shared") == ["done"]
    assert not (cluster.runs / "shared" / "tiny").exists()


def test_a_lost_node_costs_its_unfinished_epoch_and_resume_ships_the_checkpoint(
    tmp_path, tiny_task, cluster
):
    task = tiny_task(epochs=4, cycles=3)
    common = [
        "--task",
        task,
        "--methods",
        "pgg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--run-id",
        "lost",
        "--quiet",
    ]
    local = invoke("run", *common, "--runs-dir", tmp_path, "--workers", 1)
    assert local.exit_code == 0, local.output
    driver = start(
        "run",
        *common,
        "--runs-dir",
        cluster.runs,
        "--backend",
        "ray",
        "--address",
        cluster.head.address,
    )
    cell = cluster.runs / "lost" / "tiny" / "pgg" / "seed_0"
    wait_for_rows(cell / "metrics.csv", 2, driver, timeout=240)  # two epochs at the driver
    cluster.kill_node()
    output, _ = driver.communicate(timeout=120)
    assert driver.returncode == 1, output  # the cell failed: its node is gone
    assert statuses(cluster.runs / "lost") == ["failed"]
    kept = len(pd.read_csv(cell / "metrics.csv"))
    assert 2 <= kept < 4
    error = json.loads((cluster.runs / "lost" / "run.json").read_text())["cells"][0]["error"]
    assert error.startswith("NodeDiedError"), error
    # the dead node's scratch goes with it; a new node has none of the cell's files
    shutil.rmtree(cluster.node_dir / "ray", ignore_errors=True)
    cluster.start_node("node-b")
    resumed = invoke(
        "run",
        "--resume",
        "lost",
        "--runs-dir",
        cluster.runs,
        "--backend",
        "ray",
        "--address",
        cluster.head.address,
        "--quiet",
    )
    assert resumed.exit_code == 0, resumed.output
    assert statuses(cluster.runs / "lost") == ["done"]
    log = (cell / "log.txt").read_text()
    assert log.count(" started ") == 2  # the first attempt's log lines came along too
    assert_same_cell(tmp_path / "lost" / "tiny" / "pgg" / "seed_0", cell, resumed=True)
    assert not (cluster.node_dir / "ray" / "pggbench-scratch" / "lost").exists()


def test_a_scratch_folder_no_node_can_write_is_one_line_and_writes_nothing(tmp_path, cluster):
    blocker = cluster.root / "a-file"
    blocker.write_text("not a folder")
    runs = tmp_path / "runs"
    result = invoke(
        "run",
        "--runs-dir",
        runs,
        "--backend",
        "ray",
        "--address",
        cluster.head.address,
        "--task",
        "fetch-reach-far",
        "--preset",
        "quick",
        "--ray-scratch",
        blocker / "scratch",
    )
    assert result.exit_code == 2, result.output
    line = error_line(result)
    assert f"--ray-scratch {blocker / 'scratch'} cannot be written on Ray node" in line
    assert not runs.exists()


@pytest.mark.parametrize(
    "flags, message",
    [
        (
            ["--backend", "ray", "--ray-scratch", "scratch"],
            "--ray-scratch scratch is not an absolute",
        ),
        (
            ["--backend", "ray", "--ray-files", "nfs"],
            "unknown --ray-files 'nfs'; valid: copy, shared",
        ),
        (["--ray-files", "copy"], "--ray-files is for --backend ray"),
        (
            ["--backend", "ray", "--ray-files", "shared", "--ray-scratch", "/tmp/x"],
            "--ray-scratch is for --ray-files copy",
        ),
    ],
)
def test_bad_ray_file_flags_are_one_line_and_write_nothing(tmp_path, flags, message):
    runs = tmp_path / "runs"
    result = invoke(
        "run", "--runs-dir", runs, "--task", "fetch-reach-far", "--preset", "quick", *flags
    )
    assert result.exit_code == 2, result.output
    assert message in error_line(result)
    assert not runs.exists()


def test_a_growing_csv_travels_as_its_new_bytes_and_lands_whole(tmp_path):
    """FolderChanges and apply_changes, without Ray: the node's folder, the driver's copy."""
    from pggbench.ray_backend import FolderChanges, apply_changes
    from pggbench.rundir import write_csv

    node, driver = tmp_path / "node", tmp_path / "driver"
    node.mkdir()
    driver.mkdir()
    changes = FolderChanges(node)
    rows = [{"epoch": 1, "final_distance": 0.5}]
    write_csv(node / "metrics.csv", rows)
    (node / "checkpoint.pt").write_bytes(b"one")
    first = changes.take()
    assert set(first["files"]) == {"metrics.csv", "checkpoint.pt"} and not first["appended"]
    apply_changes(driver, first)
    head = (node / "metrics.csv").read_bytes()

    rows.append({"epoch": 2, "final_distance": 0.25})
    write_csv(node / "metrics.csv", rows)  # rewritten whole, renamed into place, as cells do
    (node / "checkpoint.pt").write_bytes(b"two")
    second = changes.take()
    assert set(second["files"]) == {"checkpoint.pt"}
    offset, tail = second["appended"]["metrics.csv"]
    assert offset == len(head) and tail == b"2,0.25\n"
    assert changes.bytes_sent == len(head) + 3 + 3 + len(tail)
    apply_changes(driver, second)
    for name in ("metrics.csv", "checkpoint.pt"):
        assert (driver / name).read_bytes() == (node / name).read_bytes()

    # a CSV whose earlier rows changed (a new column) goes whole again
    write_csv(node / "metrics.csv", [{**row, "success_rate": 0.0} for row in rows])
    third = changes.take()
    assert "metrics.csv" in third["files"] and not third["appended"]
    apply_changes(driver, third)
    assert (driver / "metrics.csv").read_bytes() == (node / "metrics.csv").read_bytes()

    # bytes that do not follow what the driver has are refused, and its copy is left as it was
    before = (driver / "metrics.csv").read_bytes()
    with pytest.raises(ValueError, match="the driver has"):
        apply_changes(driver, {"files": {}, "appended": {"metrics.csv": [3, b"x"]}, "removed": []})
    assert (driver / "metrics.csv").read_bytes() == before


def test_a_new_session_removes_what_its_runs_dead_cells_left_in_scratch(tmp_path):
    """remove_stale_attempts, on folders as a node's scratch holds them (no Ray needed)."""
    from pggbench.ray_backend import ATTEMPT_MARK, remove_stale_attempts

    run = tmp_path / "scratch" / "fig3"

    def attempt(name: str, mark: dict | None) -> Path:
        folder = run / name
        (folder / "tiny" / "her" / "seed_0").mkdir(parents=True)
        (folder / "tiny" / "her" / "seed_0" / "checkpoint.pt").write_bytes(b"x")
        if mark is not None:
            (folder / ATTEMPT_MARK).write_text(json.dumps(mark))
        return folder

    dead = attempt("101-1", {"run": "fig3@2026-12-16", "session": "101@a"})
    mine = attempt("202-1", {"run": "fig3@2026-12-16", "session": "202@b"})
    other_run = attempt("303-1", {"run": "fig3@2026-12-17", "session": "303@c"})
    unmarked = attempt("404-1", None)
    assert remove_stale_attempts(run, "fig3@2026-12-16", "202@b") == [dead]
    assert not dead.exists()
    assert mine.exists() and other_run.exists() and unmarked.exists()
    assert remove_stale_attempts(tmp_path / "nothing", "fig3@2026-12-16", "202@b") == []
