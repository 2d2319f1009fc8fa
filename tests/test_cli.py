import json
from pathlib import Path

import pandas as pd
import pytest
from helpers import error_line, invoke

TASKS = Path(__file__).resolve().parent.parent / "tasks"


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["--methods", "ddpg,sac"],
            "unknown method 'sac'; valid methods: ddpg, her, pgg, pgg-noher",
        ),
        (["--methods", "her,her"], "lists a method twice"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--epochs", "0"], "--epochs must be at least 1"),
        (
            ["--method-seeds", "her=3"],
            "--method-seeds grows a run's cells: it goes with --resume RUN",
        ),
        (
            ["--task", "nope"],
            "unknown task 'nope'; valid tasks: fetch-pick-and-place-fixed, fetch-pick-and-place-fixed-task, fetch-push-fixed",
        ),
        (["--preset", "huge"], "no preset 'huge'; valid presets: authors, paper, quick"),
        (
            ["--pgg-distance", "cosine"],
            "--pgg-distance cosine: Input should be 'task' or 'normalized'",
        ),
        (
            ["--method-option", "pgg.distance=cosine"],
            "--method-option pgg.distance=cosine: Input should be 'task' or 'normalized'",
        ),
        (
            ["--method-option", "pgg.exclude_drops=maybe"],
            "--method-option pgg.exclude_drops=maybe: Input should be a valid boolean",
        ),
        (
            ["--method-option", "pgg.dist=task"],
            "--method-option pgg.dist=task: method pgg has no setting 'dist'; valid: distance, "
            "exclude_drops",
        ),
        (
            ["--method-option", "pgg-noher.distance=task"],
            "--method-option pgg-noher.distance=task: method pgg-noher is not in this run "
            "(ddpg, her, pgg); this run's methods with settings: pgg",
        ),
        (
            ["--method-option", "her.k=1"],
            "--method-option her.k=1: method her has no settings; methods with settings: pgg, "
            "pgg-noher",
        ),
        (
            ["--method-option", "sac.k=1"],
            "--method-option sac.k=1: unknown method 'sac'; valid methods: ddpg, her, pgg",
        ),
        (
            ["--method-option", "pgg"],
            "--method-option pgg: not NAME.KEY=VALUE (e.g. pgg.distance=normalized)",
        ),
        (["--device", "tpu"], "unknown device 'tpu'"),
        (["--seed-batch", "0"], "--seed-batch must be at least 1 (got 0)"),
        (["--first-seed", "-1"], "--first-seed must be at least 0 (got -1)"),
        (["--first-seed", "4294967295"], "--first-seed must be at most 4,294,957,295"),
        (
            ["--task", "benchmarks/fetch-reach.toml"],
            "so pgg (which need one fixed target) do not apply",
        ),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, expected):
    runs = tmp_path / "runs"
    result = invoke("run", "--runs-dir", runs, *args)
    assert result.exit_code == 2
    assert expected in error_line(result)
    assert not runs.exists()


def test_malformed_task_file_names_file_and_field(tmp_path):
    bad = tmp_path / "mine.toml"
    bad.write_text(
        (TASKS / "fetch-reach-far.toml").read_text().replace("threshold = 0.05", "threshold = 'x'")
    )
    result = invoke("run", "--runs-dir", tmp_path / "runs", "--task", bad)
    assert result.exit_code == 2
    line = error_line(result)
    assert str(bad) in line and "'goal.threshold'" in line


def test_existing_run_id_is_refused_and_untouched(tmp_path):
    existing = tmp_path / "runs" / "mine"
    existing.mkdir(parents=True)
    (existing / "run.json").write_text("{}")
    result = invoke("run", "--runs-dir", tmp_path / "runs", "--run-id", "mine")
    assert result.exit_code == 2 and "already exists" in error_line(result)
    assert (existing / "run.json").read_text() == "{}"


@pytest.mark.slow
def test_a_small_real_run_writes_the_documented_directory(tmp_path, tiny_task):
    result = invoke(
        "run",
        "--task",
        tiny_task(),
        "--methods",
        "ddpg,pgg-noher",
        "--seeds",
        "2",
        "--preset",
        "quick",
        "--runs-dir",
        tmp_path / "runs",
        "--run-id",
        "r1",
        "--quiet",
    )
    assert result.exit_code == 0, result.output
    run_dir = tmp_path / "runs" / "r1"
    record = json.loads((run_dir / "run.json").read_text())
    assert record["id"] == "r1"
    assert {"created", "command", "config", "git", "versions", "cells"} <= set(record)
    assert {"python", "torch", "mujoco", "gymnasium-robotics"} <= set(record["versions"])
    assert record["config"]["tasks"]["tiny"]["epochs"] == 2
    cells = {(c["method"], c["seed"]): c for c in record["cells"]}
    assert set(cells) == {("ddpg", 0), ("ddpg", 1), ("pgg-noher", 0), ("pgg-noher", 1)}
    for cell in record["cells"]:
        assert cell["status"] == "done"
        folder = run_dir / cell["folder"]
        assert folder == run_dir / "tiny" / cell["method"] / f"seed_{cell['seed']}"
        metrics = pd.read_csv(folder / "metrics.csv")
        assert list(metrics["epoch"]) == [1, 2]
        for name in ("eval_episodes.csv", "eval_paths.csv", "cycles.csv", "config.json"):
            assert (folder / name).exists(), name
    assert not list(run_dir.rglob("*.tmp"))


@pytest.mark.slow
def test_drop_replay_leaves_a_done_cell_its_contract_files_only(tmp_path, tiny_task):
    task = tiny_task()
    for run_id, flags in (("kept", []), ("dropped", ["--drop-replay"])):
        result = invoke(
            "run",
            "--task",
            task,
            "--methods",
            "her",
            "--seeds",
            "1",
            "--preset",
            "quick",
            "--runs-dir",
            tmp_path / "runs",
            "--run-id",
            run_id,
            "--quiet",
            *flags,
        )
        assert result.exit_code == 0, result.output
    kept, dropped = (tmp_path / "runs" / r / "tiny" / "her" / "seed_0" for r in ("kept", "dropped"))
    assert (kept / "checkpoint.pt").is_file() and list((kept / "replay").glob("*.npz"))
    assert not (dropped / "checkpoint.pt").exists() and not (dropped / "replay").exists()
    # the same numbers either way
    for name in ("eval_episodes.csv", "cycles.csv"):
        assert (kept / name).read_bytes() == (dropped / name).read_bytes()


def test_tasks_lists_every_task_with_initial_distance():
    result = invoke("tasks")
    assert result.exit_code == 0
    assert "hand-egg-spin-z-easy" in result.output and "1.571" in result.output
    assert "3.142" in result.output
