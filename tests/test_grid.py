"""Runs at scale: workers, resume after SIGKILL, Ctrl-C, failing cells, concurrent runs."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from helpers import error_line, invoke, start, wait_for_rows

from pggbench.rundir import claim_run_dir
from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

CLOCK = ["wall_time_s"]  # the only column measured by a clock


def metrics(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "metrics.csv").drop(columns=CLOCK)


def start_tiny_run(tmp_path: Path, task_file: Path, method: str) -> subprocess.Popen:
    """A real `pggbench run` of one cell in run 'r', in its own process group."""
    return start(
        "run",
        "--task",
        task_file,
        "--methods",
        method,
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


@pytest.mark.slow
def test_results_do_not_depend_on_workers(tmp_path, tiny_task):
    task = tiny_task()
    for workers in (1, 2):
        result = invoke(
            "run",
            "--task",
            task,
            "--methods",
            "her,pgg",
            "--seeds",
            2,
            "--preset",
            "quick",
            "--workers",
            workers,
            "--runs-dir",
            tmp_path,
            "--run-id",
            f"w{workers}",
            "--quiet",
        )
        assert result.exit_code == 0, result.output
    for method in ("her", "pgg"):
        for seed in (0, 1):
            folder = f"tiny/{method}/seed_{seed}"
            pd.testing.assert_frame_equal(
                metrics(tmp_path / "w1" / folder), metrics(tmp_path / "w2" / folder)
            )
            for name in ("cycles.csv", "eval_episodes.csv"):
                assert (tmp_path / "w1" / folder / name).read_bytes() == (
                    tmp_path / "w2" / folder / name
                ).read_bytes()


@pytest.mark.slow
def test_sigkill_mid_epoch_then_resume_equals_an_uninterrupted_cell(tmp_path, tiny_task):
    task_file = tiny_task(epochs=6, cycles=6)
    process = start_tiny_run(tmp_path, task_file, "pgg")
    cell = tmp_path / "r" / "tiny" / "pgg" / "seed_0"
    wait_for_rows(cell / "metrics.csv", 2, process)
    time.sleep(0.3)  # into the third epoch
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    killed_at = len(pd.read_csv(cell / "metrics.csv"))
    assert 2 <= killed_at < 6
    record = json.loads((tmp_path / "r" / "run.json").read_text())
    assert record["cells"][0]["status"] == "running"  # what a killed driver leaves behind

    result = invoke("run", "--resume", "r", "--runs-dir", tmp_path, "--quiet", "--workers", 1)
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "r" / "run.json").read_text())["cells"][0]["status"] == "done"

    task = load_task(task_file)
    train_cell(task, "pgg", 0, resolve_config(task, "quick"), tmp_path / "straight")
    resumed, straight = metrics(cell), metrics(tmp_path / "straight")
    assert list(resumed["epoch"]) == [1, 2, 3, 4, 5, 6]  # no row lost, none doubled
    pd.testing.assert_frame_equal(resumed, straight)
    for name in ("cycles.csv", "eval_episodes.csv", "eval_paths.csv"):
        assert (cell / name).read_bytes() == (tmp_path / "straight" / name).read_bytes(), name


@pytest.mark.slow
def test_resume_with_more_seeds_runs_only_the_new_ones(tmp_path, tiny_task):
    task = tiny_task()
    assert (
        invoke(
            "run",
            "--task",
            task,
            "--methods",
            "ddpg",
            "--seeds",
            1,
            "--preset",
            "quick",
            "--runs-dir",
            tmp_path,
            "--run-id",
            "r",
            "--quiet",
        ).exit_code
        == 0
    )
    first = tmp_path / "r" / "tiny" / "ddpg" / "seed_0" / "metrics.csv"
    before = (first.stat().st_mtime_ns, first.read_bytes())
    result = invoke("run", "--resume", "r", "--seeds", 3, "--runs-dir", tmp_path, "--quiet")
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "r" / "run.json").read_text())
    assert [(c["seed"], c["status"]) for c in record["cells"]] == [
        (0, "done"),
        (1, "done"),
        (2, "done"),
    ]
    assert record["config"]["seeds"] == [0, 1, 2]
    assert (first.stat().st_mtime_ns, first.read_bytes()) == before
    again = invoke("run", "--resume", "r", "--runs-dir", tmp_path)
    assert again.exit_code == 0 and "nothing to resume" in again.output
    bad = invoke("run", "--resume", "r", "--method-seeds", "ddpg", "--runs-dir", tmp_path)
    assert bad.exit_code == 2 and "--method-seeds ddpg: not [TASK/]METHOD=N" in error_line(bad)
    assert json.loads((tmp_path / "r" / "run.json").read_text())["cells"] == record["cells"]
    moved = invoke("run", "--resume", "r", "--first-seed", 5, "--runs-dir", tmp_path)
    assert moved.exit_code == 2 and "--first-seed cannot change it" in error_line(moved)
    # a seed is a seed: seed 2 of a run made from --first-seed 2 is seed 2 of run r
    fresh = ["--methods", "ddpg", "--preset", "quick", "--runs-dir", tmp_path, "--quiet"]
    made = invoke("run", "--task", task, *fresh, "--run-id", "s", "--seeds", 1, "--first-seed", 2)
    assert made.exit_code == 0, made.output
    assert json.loads((tmp_path / "s" / "run.json").read_text())["config"]["seeds"] == [2]
    cell = "tiny/ddpg/seed_2"
    assert metrics(tmp_path / "s" / cell).equals(metrics(tmp_path / "r" / cell))


@pytest.mark.slow
def test_a_failing_cell_is_recorded_and_the_others_go_on(tmp_path, tiny_task):
    good = tiny_task(name="good")
    # a learning rate this large makes the losses overflow in the first cycle: the first
    # critic steps give inf Q values in an actor step whose update's critic loss was finite
    bad = tiny_task(name="bad", learner="lr_critic = 1e12\nlr_actor = 1e12")
    result = invoke(
        "run",
        "--task",
        f"{bad},{good}",
        "--methods",
        "her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--runs-dir",
        tmp_path,
        "--run-id",
        "r",
        "--quiet",
    )
    assert result.exit_code == 1
    assert "actor loss is inf at epoch 1, cycle 0" in result.output
    assert "--resume" in result.output
    cells = {c["task"]: c for c in json.loads((tmp_path / "r" / "run.json").read_text())["cells"]}
    assert cells["bad"]["status"] == "failed" and cells["good"]["status"] == "done"
    assert "FloatingPointError" in cells["bad"]["error"]
    assert "Traceback" in cells["bad"]["traceback"]
    assert "failed" in (tmp_path / "r" / cells["bad"]["folder"] / "log.txt").read_text()


@pytest.mark.slow
def test_ctrl_c_keeps_checkpoints_prints_the_resume_command_and_exits_130(tmp_path, tiny_task):
    task_file = tiny_task(epochs=50, cycles=4)
    process = start_tiny_run(tmp_path, task_file, "her")
    cell = tmp_path / "r" / "tiny" / "her" / "seed_0"
    wait_for_rows(cell / "metrics.csv", 1, process)
    os.killpg(process.pid, signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output
    # the command as it was invoked (here python -m pggbench.cli), so it can be pasted
    assert f"{sys.executable} -m pggbench.cli run --resume {tmp_path / 'r'}" in output
    record = json.loads((tmp_path / "r" / "run.json").read_text())
    assert record["cells"][0]["status"] == "interrupted"
    assert (cell / "checkpoint.pt").exists()


def test_concurrent_claims_never_share_a_run_directory(tmp_path):
    claimed, errors = [], []

    def claim(i: int) -> None:
        try:
            claimed.append(claim_run_dir(tmp_path, None))
            claim_run_dir(tmp_path, "same")
            claimed.append("same")
        except FileExistsError:
            errors.append(i)

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert claimed.count("same") == 1 and len(errors) == 15
    fresh = [p for p in claimed if p != "same"]
    assert len(set(fresh)) == len(fresh) == 16


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--resume", "missing"], "no run at"),
        (["--resume", "r", "--preset", "quick"], "--preset cannot change it"),
        (
            ["--resume", "r", "--method-option", "pgg.distance=task"],
            "--method-option cannot change it",
        ),
        (["--resume", "r"], "run.json is corrupt: no 'cells' list"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--backend", "slurm"], "unknown backend 'slurm'; valid backends: local, ray"),
    ],
)
def test_bad_run_arguments(tmp_path, args, expected):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "run.json").write_text("{}")
    before = sorted(tmp_path.rglob("*"))
    result = invoke("run", "--runs-dir", tmp_path, *args)
    assert result.exit_code == 2 and expected in result.stderr
    assert len([line for line in result.stderr.splitlines() if line.strip()]) == 1
    assert sorted(tmp_path.rglob("*")) == before


def test_corrupt_run_json_is_refused(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "run.json").write_text('{"config": ')
    result = invoke("run", "--resume", "r", "--runs-dir", tmp_path)
    assert result.exit_code == 2 and "run.json is corrupt: " in error_line(result)


@pytest.mark.slow
def test_ls_and_show(tmp_path, tiny_task):
    assert (
        invoke(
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
            "--run-id",
            "r",
            "--quiet",
        ).exit_code
        == 0
    )
    listed = invoke("ls", "--runs-dir", tmp_path)
    rows = [line for line in listed.output.splitlines() if line.strip("│ ").startswith("r ")]
    assert listed.exit_code == 0 and len(rows) == 1 and "1 done" in rows[0], listed.output
    shown = invoke("show", "r", "--runs-dir", tmp_path)
    final = pd.read_csv(tmp_path / "r" / "tiny" / "ddpg" / "seed_0" / "metrics.csv")
    assert shown.exit_code == 0 and f"{final['final_distance'].iloc[-1]:.4f}" in shown.output
    assert invoke("show", "nope", "--runs-dir", tmp_path).exit_code == 2


def test_makespan_of_cells_on_workers():
    from pggbench.grid import makespan

    assert makespan([5.0, 5.0, 5.0], 2) == 10.0  # two rounds, not 7.5
    assert makespan([8.0, 3.0, 3.0, 2.0], 2) == 8.0
    assert makespan([1.0, 2.0], 8) == 2.0


def test_the_plan_calibrates_on_the_cells_torch_threads(monkeypatch, tiny_task):
    """The estimate times the learner as a cell runs it, on config.torch_threads, and gives
    the caller its own thread count back. (Timed on torch's default of a thread a core, an
    update on a busy 2-core machine took 0.40 s against a cell's 0.003 s, and the plan said
    40 min for a 100 s cell.)"""
    import torch

    import pggbench.train
    from pggbench.grid import estimate_cell_seconds

    seen: list[int] = []
    make_agent = pggbench.train.make_agent

    def recording_make_agent(*args, **kwargs):
        agent = make_agent(*args, **kwargs)
        update = agent.update

        def recorded_update(batch):
            seen.append(torch.get_num_threads())
            return update(batch)

        agent.update = recorded_update
        return agent

    monkeypatch.setattr(pggbench.train, "make_agent", recording_make_agent)
    task = load_task(tiny_task())
    before = torch.get_num_threads()
    config = dataclasses.replace(resolve_config(task, "quick"), torch_threads=before + 1)
    assert estimate_cell_seconds(task, config) > 0
    assert seen and set(seen) == {before + 1}
    assert torch.get_num_threads() == before


def test_grow_gives_single_pairs_more_seeds_and_seeds_fills_the_rest(tmp_path, tiny_task):
    from pggbench import grid

    plan, _ = grid.plan_run([str(tiny_task())], ["her", "pgg"], 2, "quick", {})
    run_dir = grid.new_run(plan, tmp_path, "r")

    def pairs(record):
        return sorted((c["method"], c["seed"]) for c in record["cells"])

    record = grid.load_for_resume(run_dir, grow={("tiny", "her"): 4})
    assert pairs(record) == [("her", 0), ("her", 1), ("her", 2), ("her", 3), ("pgg", 0), ("pgg", 1)]
    assert record["config"]["seeds"] == [0, 1, 2, 3]
    grid.write_json(run_dir / "run.json", record)
    # --seeds 4 afterwards fills every pair up to 4 seeds, the grown one untouched
    record = grid.load_for_resume(run_dir, seeds=4)
    assert pairs(record) == [(m, s) for m in ("her", "pgg") for s in range(4)]
    with pytest.raises(grid.RunError, match="no cells of task tiny and method ddpg; it has tasks"):
        grid.load_for_resume(run_dir, grow={("tiny", "ddpg"): 3})


def test_a_run_from_a_first_seed_grows_from_that_seed(tmp_path, tiny_task):
    """--first-seed 30 makes seeds 30..; growing it (--seeds, --method-seeds) counts from 30."""
    from pggbench import grid

    plan, _ = grid.plan_run([str(tiny_task())], ["her", "pgg"], 2, "quick", {}, first_seed=30)
    assert plan.seeds == [30, 31]
    run_dir = grid.new_run(plan, tmp_path, "r")
    record = grid.load_for_resume(run_dir, grow={("tiny", "her"): 3})
    assert sorted((c["method"], c["seed"]) for c in record["cells"]) == [
        ("her", 30),
        ("her", 31),
        ("her", 32),
        ("pgg", 30),
        ("pgg", 31),
    ]
    assert record["config"]["seeds"] == [30, 31, 32]
    grid.write_json(run_dir / "run.json", record)
    assert grid.load_for_resume(run_dir, seeds=4)["config"]["seeds"] == [30, 31, 32, 33]
    with pytest.raises(grid.RunError, match=r"has 3 seeds \(30\.\.32\); --seeds can add"):
        grid.load_for_resume(run_dir, seeds=2)
