"""`pggbench report` on synthetic run directories written here with known numbers.

Every expected value below is worked out by hand (or with plain numpy) from the numbers the test
writes, never by the report's own functions.
"""

import io
import json
import math
import re
import shlex
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import error_line, trained
from rich.console import Console
from typer.testing import CliRunner

from pggbench import report, rundir, stats
from pggbench.cli import app
from pggbench.report.tables import across_tasks_display

THRESHOLD = 0.1
STEPS = 100  # env steps per epoch
# her: seed 2 first gets below 0.1 at epoch 2, then rises above it again (first epoch counts)
HER = {0: [0.5, 0.3, 0.08, 0.05], 1: [0.6, 0.4, 0.2, 0.09], 2: [0.4, 0.09, 0.12, 0.07]}
DDPG = {0: [0.5] * 4, 1: [0.6] * 4, 2: [0.7] * 4}
# per cycle, 2 cycles an epoch; 0 first: PGG pursues the target itself before any data
PGG_GOALS = {
    0: [0.0, 0.3, 0.2, 0.1, 0.1, 0.05, 0.0, 0.0],
    1: [0.0, 0.2, 0.2, 0.2, 0.1, 0.1, 0.05, 0.0],
}


def write_cell(
    run_dir: Path,
    task: str,
    method: str,
    seed: int,
    distances: list[float],
    pgg_goals: list[float] | None = None,
    threshold: float = THRESHOLD,
    config: bool = True,
    unit: str | None = None,
    distance: str = "euclidean",
    train: list[float] | None = None,
    spread: float = 0.0,
) -> None:
    """A cell as the oldest layout has it: config.json and metrics.csv, cycles.csv for PGG;
    with unit, its task_spec.goal records one, as task files with a unit do; with train, the
    training episodes' final distance an epoch (metrics.csv train_final_distance); spread: each
    evaluation's std over its episodes (final_distance_std)."""
    folder = run_dir / task / method / f"seed_{seed}"
    folder.mkdir(parents=True)
    if config:
        goal = {
            "kind": "position" if distance == "euclidean" else "orientation",
            "distance": distance,
            "threshold": threshold,
        }
        if unit:
            goal["unit"] = unit
        (folder / "config.json").write_text(
            json.dumps(
                {
                    "task": task,
                    "method": method,
                    "seed": seed,
                    "task_spec": {"name": task, "goal": goal},
                }
            )
        )
    lines = [
        "epoch,env_steps,updates,wall_time_s,final_distance,final_distance_std,success_rate"
        + (",pgg_goal_distance" if pgg_goals else "")
        + (",train_final_distance" if train else "")
    ]
    for e, d in enumerate(distances, start=1):
        line = f"{e},{e * STEPS},{e * 10},{e * 1.5},{d},{spread},{float(d < threshold)}"
        if pgg_goals:
            line += f",{pgg_goals[2 * e - 1]}"  # the epoch's last cycle
        if train:
            line += f",{train[e - 1]}"
        lines.append(line)
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    if pgg_goals:
        rows = ["epoch,cycle,env_steps,pursued_goal_distance"]
        rows += [
            f"{c // 2 + 1},{c % 2},{(c + 1) * STEPS // 2},{g}" for c, g in enumerate(pgg_goals)
        ]
        (folder / "cycles.csv").write_text("\n".join(rows) + "\n")


def write_run(
    root: Path,
    run_id: str,
    cells: list[dict],
    created: str = "2026-01-01T00:00:00+00:00",
    task: str = "reach",
    unit: str | None = None,
    distance: str = "euclidean",
    record: dict | None = None,
) -> Path:
    """A run: cells are dicts with method, seed, status and optionally distances, error, goals;
    record: more of run.json (command, segments, versions, config.tasks)."""
    run_dir = root / run_id
    run_dir.mkdir(parents=True)
    labels = {"ddpg": "DDPG", "her": "DDPG+HER", "pgg": "DDPG+HER+PGG"}
    methods = list(dict.fromkeys(c["method"] for c in cells))
    extra = dict(record or {})
    record = {
        "format": 1,
        "id": run_id,
        "created": created,
        "config": {
            "preset": "quick",
            "methods": methods,
            "method_labels": {m: labels[m] for m in methods},
            **extra.pop("config", {}),
        },
        "git": {"commit": "abc", "dirty": False},
        "cells": [],
        **extra,
    }
    for c in cells:
        entry = {
            "task": task,
            "method": c["method"],
            "seed": c["seed"],
            "status": c["status"],
            "folder": f"{task}/{c['method']}/seed_{c['seed']}",
        }
        if "error" in c:
            entry["error"] = c["error"]
        record["cells"].append(entry)
        if "distances" in c:
            write_cell(
                run_dir,
                task,
                c["method"],
                c["seed"],
                c["distances"],
                c.get("goals"),
                unit=unit,
                distance=distance,
                train=c.get("train"),
                spread=c.get("spread", 0.0),
            )
    (run_dir / "run.json").write_text(json.dumps(record))
    return run_dir


def full_run(
    root: Path, run_id: str = "full", created: str = "2026-01-01T00:00:00+00:00", **kwargs
) -> Path:
    cells = [
        {"method": "ddpg", "seed": s, "status": "done", "distances": d} for s, d in DDPG.items()
    ]
    cells += [
        {"method": "her", "seed": s, "status": "done", "distances": d} for s, d in HER.items()
    ]
    return write_run(root, run_id, cells, created, **kwargs)


def invoke(*args):
    return CliRunner().invoke(app, ["report", *map(str, args), "--reps", "200"])


# run.json as pggbench run writes it: the command, its training sessions, the resolved config
# of the task (2 cycles x 2 episodes x 25 steps = STEPS an epoch), versions and host
COMMAND = [
    "pggbench",
    "run",
    "--task",
    "reach",
    "--methods",
    "ddpg,her",
    "--seeds",
    "3",
    "--run-id",
    "full",
]
RESUME = ["pggbench", "run", "--resume", "full", "--epochs", "4"]
RECORD = {
    "command": COMMAND,
    "segments": [
        {
            "started": "2026-01-01T00:00:00+00:00",
            "git": {"commit": "abc1234567ff", "dirty": False},
            "command": COMMAND,
            "cells": ["reach/ddpg/seed_0"],
        },
        {
            "started": "2026-01-02T00:00:00+00:00",
            "git": {"commit": "def7654321aa", "dirty": True},
            "command": RESUME,
            "cells": ["reach/ddpg/seed_0"],
        },
    ],
    "config": {
        "tasks": {
            "reach": {
                "epochs": 4,
                "cycles": 2,
                "rollouts": 2,
                "batches": 5,
                "test_rollouts": 10,
                "hidden": [64, 64],
                "gamma": 0.98,
            }
        },
        "task_specs": {"reach": {"env": {"episode_length": 25}}},
    },
    "versions": {
        "python": "3.11.7",
        "pggbench": "0.1.0",
        "torch": "2.13.0+cpu",
        "mujoco": "3.11.0",
        "gymnasium-robotics": "1.4.2",
    },
    "host": {"machine": "x86_64", "cpus": 2},
}


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """One report of the full run (distances in metres, run.json with its command, config and
    versions), shared by the tests that only read it."""
    root = tmp_path_factory.mktemp("full")
    run_dir = full_run(root / "runs", unit="m", record=RECORD)
    result = invoke(run_dir, "--out", root / "out")
    assert result.exit_code == 0, result.output
    return root / "out", result


# -- the numbers -----------------------------------------------------------------------------------


@pytest.mark.slow
def test_curves_are_mean_sample_std_and_n_per_epoch(full):
    out, _ = full
    curves = pd.read_csv(out / "curves.csv")
    her = curves[curves["method"] == "her"].set_index("epoch")
    for epoch in range(1, 5):
        values = np.array([HER[s][epoch - 1] for s in HER])
        assert her.loc[epoch, "n"] == 3
        assert her.loc[epoch, "env_steps"] == epoch * STEPS
        assert her.loc[epoch, "final_distance_mean"] == pytest.approx(values.mean())
        assert her.loc[epoch, "final_distance_std"] == pytest.approx(values.std(ddof=1))
        assert her.loc[epoch, "success_rate_mean"] == pytest.approx(np.mean(values < THRESHOLD))
    # by hand: epoch 4 of her is 0.05, 0.09, 0.07: mean 0.07, sample std 0.02
    assert her.loc[4, "final_distance_mean"] == pytest.approx(0.07)
    assert her.loc[4, "final_distance_std"] == pytest.approx(0.02)


def test_summary_table_by_hand(full):
    out, result = full
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    her, ddpg = summary.loc["her"], summary.loc["ddpg"]
    assert her["n"] == 3 and her["final_epoch"] == 4 and her["status"] == "3 done"
    assert her["final_distance_mean"] == pytest.approx(0.07)
    assert her["final_distance_std"] == pytest.approx(0.02)
    assert bool(her["learned"]) and not bool(ddpg["learned"])
    assert her["epochs_to_learned"] == "3, 4, 2"  # seeds 0, 1, 2
    assert her["epochs_to_learned_median"] == 3
    assert her["env_steps_to_learned_median"] == 3 * STEPS
    assert her["n_learned"] == 3
    assert her["n_below_final"] == 3 and ddpg["n_below_final"] == 0  # 0.05, 0.09, 0.07 < 0.1
    assert her["unit"] == "m"
    # by hand: the seeds' AUCs (mean final distance over epochs 1-4) are 0.2325, 0.3225 and
    # 0.17; their mean 0.725 / 3, their sample std sqrt(0.011754 / 2)
    assert her["auc_mean"] == pytest.approx(0.241667, abs=1e-6)
    assert her["auc_std"] == pytest.approx(0.076662, abs=1e-6)
    assert ddpg["final_distance_mean"] == pytest.approx(0.6)
    assert ddpg["final_distance_std"] == pytest.approx(0.1)
    assert ddpg["n_learned"] == 0 and math.isinf(ddpg["epochs_to_learned_median"])
    assert her["final_distance_iqm"] == pytest.approx(0.07)  # 3 seeds: the IQM is the mean
    # a resample of three seeds is all one seed one time in nine, so the 2.5% and 97.5%
    # quantiles of the resampled means are the smallest and the largest seed
    assert (her["final_distance_ci_low"], her["final_distance_ci_high"]) == pytest.approx(
        (0.05, 0.09)
    )
    assert "0.070 ± 0.020" in result.stdout and "3, 4, 2 (3)" in result.stdout


def test_seed_table_by_hand(full):
    out, _ = full
    seeds = pd.read_csv(out / "seeds.csv")
    her = seeds[seeds["method"] == "her"].set_index("seed")
    assert list(her["epochs_to_learned"]) == [3, 4, 2]
    assert list(her["env_steps_to_learned"]) == [300, 400, 200]
    assert list(her["learned"]) == [True, True, True]
    assert list(her["auc"]) == pytest.approx([0.2325, 0.3225, 0.17])
    ddpg = seeds[seeds["method"] == "ddpg"]
    assert ddpg["epochs_to_learned"].isna().all()


def test_comparison_probability_of_improvement_and_exact_p(full):
    out, _ = full
    comparisons = pd.read_csv(out / "comparisons.csv")
    row = comparisons[comparisons["metric"] == "final_distance"].iloc[0]
    # A is the later method (her), B the earlier (ddpg); every her seed ends nearer
    assert (row["a"], row["b"], row["n_a"], row["n_b"]) == ("DDPG+HER", "DDPG", 3, 3)
    assert row["p_a_better"] == 1.0
    # exact two-sided Mann-Whitney p for 3 against 3, fully separated: 2 / C(6, 3) = 0.1
    assert row["p_value"] == pytest.approx(0.1)
    assert row["smallest_possible_p"] == pytest.approx(0.1)


def test_statistics_functions_by_hand():
    assert stats.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 8])) == pytest.approx(4.5)  # mean of 3..6
    assert stats.iqm(np.array([1, 2, 3, 4, 100])) == pytest.approx(3.0)  # cut one each end
    assert stats.iqm(np.array([1.0, 2.0, 6.0])) == pytest.approx(3.0)
    assert stats.probability_of_improvement([1, 2], [2, 3]) == pytest.approx(3.5 / 4)
    assert stats.first_learned([1, 2, 3], [0.3, 0.05, 0.2], 0.1) == 1
    assert stats.first_learned([1, 2], [0.3, 0.2], 0.1) is None
    assert stats.distance_auc([0.4, 0.2, 0.0]) == pytest.approx(0.2)
    # stratified: each task keeps its seed count, so with constant strata of 2 and 3 seeds
    # every resampled mean is (0 + 0 + 10 + 10 + 10) / 5 = 6
    assert stats.stratified_bootstrap_ci(
        [[0, 0], [10, 10, 10]], lambda x: x.mean(axis=1), reps=500
    ) == (6.0, 6.0)
    low, high = stats.stratified_bootstrap_ci([[0.0, 1.0]], lambda x: x.mean(axis=1), reps=2000)
    assert low == 0.0 and high == 1.0
    assert math.isnan(stats.stratified_bootstrap_ci([[0.3]], lambda x: x.mean(axis=1))[0])


# -- partial runs and unequal seed counts -------------------------------------------------------


@pytest.mark.slow
def test_partial_run_shows_status_and_n(tmp_path):
    cells = [{"method": "her", "seed": s, "status": "done", "distances": HER[s]} for s in (0, 1)]
    cells.append(
        {
            "method": "her",
            "seed": 2,
            "status": "failed",
            "distances": HER[2][:2],
            "error": "FloatingPointError: critic loss is nan",
        }
    )
    cells.append({"method": "her", "seed": 3, "status": "pending"})  # no folder yet
    run_dir = write_run(tmp_path / "runs", "partial", cells)
    with trained(run_dir):  # a live `pggbench run` holds the lock: seed 3 is pending
        result = invoke(run_dir, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    out = tmp_path / "out"
    curves = pd.read_csv(out / "curves.csv").set_index("epoch")
    assert list(curves["n"]) == [3, 3, 2, 2] and set(curves["n_series"]) == {3}
    assert curves.loc[2, "final_distance_mean"] == pytest.approx(np.mean([0.3, 0.4, 0.09]))
    summary = pd.read_csv(out / "summary.csv").iloc[0]
    assert summary["status"] == "2 done, 1 pending, 1 failed"
    assert (summary["seeds"], summary["n"], summary["final_epoch"]) == (4, 2, 4)
    assert summary["final_distance_mean"] == pytest.approx(0.07)  # seeds 0 and 1 at epoch 4
    assert summary["final_distance_std"] == pytest.approx(np.std([0.05, 0.09], ddof=1))
    seeds = pd.read_csv(out / "seeds.csv").set_index("seed")
    assert seeds.loc[2, "status"] == "failed" and seeds.loc[2, "epochs"] == 2
    assert seeds.loc[3, "status"] == "pending" and seeds.loc[3, "epochs"] == 0
    md = (out / "report.md").read_text()
    assert "## Cells not done" in md and "FloatingPointError: critic loss is nan" in md
    assert "n varies along the curve (2 to 3 seeds); epochs 3-4 average fewer seeds" in md
    assert "2 done, 1 pending, 1 failed" in result.stdout
    # no process trains it (killed, a reboot): seed 3 waits for a resume, as `show` says
    dead = invoke(run_dir, "--out", tmp_path / "dead")
    assert dead.exit_code == 0, dead.output
    assert pd.read_csv(tmp_path / "dead" / "summary.csv").iloc[0]["status"] == (
        "2 done, 1 interrupted, 1 failed"
    )


@pytest.mark.slow
def test_two_runs_side_by_side_with_unequal_seeds(tmp_path, monkeypatch):
    before = write_run(
        tmp_path / "runs",
        "before",
        [{"method": "her", "seed": s, "status": "done", "distances": HER[s]} for s in HER],
    )
    write_run(
        tmp_path / "runs",
        "after",
        [
            {"method": "her", "seed": s, "status": "done", "distances": [d - 0.01 for d in HER[s]]}
            for s in (0, 1)
        ],
    )
    monkeypatch.chdir(tmp_path)  # the default output goes to ./reports/<runA>+<runB>
    result = invoke(before, "after", "--runs-dir", tmp_path / "runs")  # a path and an id
    assert result.exit_code == 0, result.output
    out = tmp_path / "reports" / "before+after"
    summary = pd.read_csv(out / "summary.csv").set_index("series")
    assert summary.loc["DDPG+HER (before)", "n"] == 3
    assert summary.loc["DDPG+HER (after)", "n"] == 2
    assert summary.loc["DDPG+HER (after)", "final_distance_mean"] == pytest.approx(0.06)
    row = pd.read_csv(out / "comparisons.csv").iloc[0]
    assert (row["a"], row["b"], row["n_a"], row["n_b"]) == (
        "DDPG+HER (after)",
        "DDPG+HER (before)",
        2,
        3,
    )
    # after: 0.04, 0.08 against before: 0.05, 0.09, 0.07; pairs where after is lower: 0.04 < all
    # three, 0.08 < 0.09 only: 4 of 6
    assert row["p_a_better"] == pytest.approx(4 / 6)
    md = (out / "report.md").read_text()
    assert "| before |" in md and "| after |" in md


def test_latest_run_is_by_created_then_name(tmp_path):
    runs = tmp_path / "runs"
    full_run(runs, "b-older", created="2026-01-01T00:00:00+00:00")
    full_run(runs, "a-newer", created="2026-02-01T00:00:00+00:00")
    (runs / "z-corrupt").mkdir()
    (runs / "z-corrupt" / "run.json").write_text("{not json")
    assert rundir.latest_run(runs).name == "a-newer"
    full_run(runs, "c-same", created="2026-02-01T00:00:00+00:00")
    assert rundir.latest_run(runs).name == "c-same"


# -- the files ----------------------------------------------------------------------------------

FIGURES = ("distance_steps", "success", "intervals", "improvement")  # of the full run


def test_outputs_exist_and_html_is_self_contained(full):
    out, _ = full
    for name in (
        "report.md",
        "report.html",
        "summary.csv",
        "seeds.csv",
        "comparisons.csv",
        "curves.csv",
        "pursued_goals.csv",
    ):
        assert (out / name).is_file(), name
    for figure in FIGURES:
        assert (out / "figures" / f"{figure}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        svg = (out / "figures" / f"{figure}.svg").read_bytes()
        assert (
            svg.startswith(b"<?xml") and b"<svg" in svg[:2000] and svg.rstrip().endswith(b"</svg>")
        )
        pdf = (out / "figures" / f"{figure}.pdf").read_bytes()
        assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    # no PGG in this run; the curves against epochs are the top axis of distance_steps
    assert not (out / "figures" / "pursued_goals.png").exists()
    assert not (out / "figures" / "distance_epochs.png").exists()
    page = (out / "report.html").read_text()
    links = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", page, flags=re.IGNORECASE)
    assert links and all(link.startswith("data:") for link in links), links
    assert "<link" not in page and "url(" not in page
    assert page.count("data:image/svg+xml;base64,") == len(FIGURES)
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp left
    md = (out / "report.md").read_text()
    for figure in FIGURES:
        assert f"(figures/{figure}.png)" in md and f"(figures/{figure}.pdf)" in md


@pytest.mark.slow
def test_pgg_goal_progression_from_cycles(tmp_path):
    cells = [
        {"method": "pgg", "seed": s, "status": "done", "distances": HER[s], "goals": g}
        for s, g in PGG_GOALS.items()
    ]
    run_dir = write_run(tmp_path / "runs", "pgg", cells)
    result = invoke(run_dir, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    goals = pd.read_csv(tmp_path / "out" / "pursued_goals.csv")
    # the first cycle pursues the target itself (no achieved goals yet): not a point of the walk
    assert list(goals["source"].unique()) == ["cycles.csv"] and len(goals) == 7
    assert not ((goals["epoch"] == 1) & (goals["cycle"] == 0)).any()
    second = goals.iloc[0]  # epoch 1, cycle 1: 0.3 and 0.2
    assert (second["epoch"], second["cycle"], second["n"]) == (1, 1, 2)
    assert second["env_steps"] == STEPS
    assert second["pursued_goal_distance_mean"] == pytest.approx(0.25)
    assert second["pursued_goal_distance_std"] == pytest.approx(np.std([0.3, 0.2], ddof=1))
    assert goals.iloc[2]["pursued_goal_distance_mean"] == pytest.approx(0.15)  # 0.1 and 0.2
    assert goals.iloc[5]["pursued_goal_distance_mean"] == pytest.approx(0.025)  # a later 0 stays
    assert (tmp_path / "out" / "figures" / "pursued_goals.svg").is_file()


@pytest.mark.slow
def test_an_earlier_report_is_replaced_but_another_folder_is_not(tmp_path):
    run_dir = full_run(tmp_path / "runs")
    out = tmp_path / "out"
    assert invoke(run_dir, "--out", out).exit_code == 0
    (out / "notes.txt").write_text("added beside the report")  # not pggbench's: kept
    (out / "summary.csv").write_text("from an older report")  # pggbench's: replaced
    assert invoke(run_dir, "--out", out).exit_code == 0
    assert (out / "notes.txt").read_text() == "added beside the report"
    assert pd.read_csv(out / "summary.csv")["n"].tolist() == [3, 3]
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    result = invoke(run_dir, "--out", other)
    assert result.exit_code == 2 and "is not a pggbench report" in error_line(result)
    assert [p.name for p in other.iterdir()] == ["mine.txt"]


# -- bad input: one line, exit 2, nothing written ------------------------------------------------


def _corrupt_metrics(run_dir: Path) -> None:
    path = run_dir / "reach" / "her" / "seed_0" / "metrics.csv"
    path.write_text(path.read_text().replace("final_distance,", "distance,", 1))


def _non_numeric_metrics(run_dir: Path) -> None:
    path = run_dir / "reach" / "her" / "seed_1" / "metrics.csv"
    path.write_text(path.read_text().replace(",0.09,", ",oops,"))


def _lines(edit: Callable[[list[str]], list[str]]) -> Callable[[str], str]:
    return lambda text: "\n".join(edit(text.splitlines())) + "\n"


_BROKEN_METRICS = {  # the last row short, a row long, cut mid-line, ...
    "short-row": _lines(lambda lines: lines[:-1] + [lines[-1].rsplit(",", 1)[0]]),
    "long-row": _lines(lambda lines: lines[:2] + [lines[2] + ",9"] + lines[3:]),
    "truncated": lambda text: text[:-3],
    "text-value": _lines(lambda lines: [lines[0], "1,abc" + lines[1][len("1,100") :]] + lines[2:]),
    "empty-line": _lines(lambda lines: lines[:2] + [""] + lines[2:]),
    "twin-column": _lines(
        lambda lines: [lines[0].replace("final_distance_std", "success_rate")] + lines[1:]
    ),
}


@pytest.mark.parametrize(
    "setup, args, expected",
    [
        (
            "none",
            ["nope"],
            "no run 'nope' (neither a run id in {runs} nor a directory); valid runs "
            "in {runs}: good",
        ),
        ("empty-runs", [], "no runs in {runs}"),
        ("empty-dir", ["{runs}/empty"], "{runs}/empty is empty: not a run directory"),
        ("bad-json", ["broken"], "{runs}/broken/run.json is corrupt: Expecting property name"),
        ("no-cells", ["broken"], "{runs}/broken/run.json is corrupt: no 'cells' list"),
        (
            "bad-metrics",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: no column 'final_distance'",
        ),
        (
            "nan-metrics",
            ["good"],
            "metrics.csv is corrupt: a value in column 'final_distance' is not a number",
        ),
        (
            "pending",
            ["waiting"],
            # no process holds its lock: its pending cells wait for a resume, as `show` says
            "run waiting ({runs}/waiting) has no finished epoch yet (cells: 2 interrupted)",
        ),
        (
            "done-no-metrics",
            ["good"],
            "seed_2/metrics.csv is missing, but run.json says the cell is done",
        ),
        ("twice", ["good", "good"], "is given twice"),
        (
            "short-row",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: line 5 has 6 "
            "fields, the header has 7",
        ),
        (
            "long-row",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: line 3 has 8 "
            "fields, the header has 7",
        ),
        (
            "truncated",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: its last line "
            "is cut short (no newline at the end)",
        ),
        (
            "text-value",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: a value in "
            "column 'env_steps' is not a number (line 2: 'abc')",
        ),
        (
            "empty-line",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: line 3 is empty",
        ),
        (
            "twin-column",
            ["good"],
            "{runs}/good/reach/her/seed_0/metrics.csv is corrupt: the header "
            "names column 'success_rate' twice",
        ),
    ],
)
def test_bad_runs_are_one_line_exit_2_and_write_nothing(
    tmp_path, monkeypatch, setup, args, expected
):
    runs = tmp_path / "runs"
    runs.mkdir()
    if setup not in ("empty-runs", "empty-dir"):
        good = full_run(runs, "good")
        if setup == "bad-metrics":
            _corrupt_metrics(good)
        elif setup == "nan-metrics":
            _non_numeric_metrics(good)
        elif setup == "done-no-metrics":
            (good / "reach" / "her" / "seed_2" / "metrics.csv").unlink()
        elif setup in _BROKEN_METRICS:
            path = good / "reach" / "her" / "seed_0" / "metrics.csv"
            path.write_text(_BROKEN_METRICS[setup](path.read_text()))
    if setup == "empty-dir":
        (runs / "empty").mkdir()
    if setup in ("bad-json", "no-cells"):
        (runs / "broken").mkdir()
        (runs / "broken" / "run.json").write_text(
            "{'id': 1}" if setup == "bad-json" else '{"id": "broken"}'
        )
    if setup == "pending":
        write_run(
            runs, "waiting", [{"method": "her", "seed": s, "status": "pending"} for s in (0, 1)]
        )
    monkeypatch.chdir(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    result = invoke(*[a.format(runs=runs) for a in args], "--runs-dir", runs)
    assert result.exit_code == 2, result.output
    assert expected.format(runs=runs) in error_line(result)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert not (tmp_path / "reports").exists()


def test_across_tasks_pools_distances_over_thresholds():
    # two tasks in different units: distances over thresholds make them comparable
    seeds = pd.DataFrame(
        {
            "task": ["reach"] * 3 + ["rotate"] * 2,
            "series": ["PGG"] * 5,
            "seed": [0, 1, 2, 0, 1],
            "epochs": [4] * 5,
            "final_distance": [0.05, 0.1, 0.2, 0.5, 1.5],
            "threshold": [0.1] * 3 + [1.0] * 2,
        }
    )
    row = report.aggregate_across_tasks(seeds, reps=300).iloc[0]
    normalised = np.array([0.5, 1.0, 2.0, 0.5, 1.5])
    assert (row["tasks"], row["n"]) == (2, "3+2")
    assert row["normalised_distance_mean"] == pytest.approx(normalised.mean())
    assert row["normalised_distance_iqm"] == pytest.approx(np.mean([1.0, 1.5, 0.5]))  # cut 1 each
    assert row["normalised_distance_ci_low"] >= 0.5 and row["normalised_distance_ci_high"] <= 2.0


def test_a_statistic_registered_in_stats_is_in_every_interval_table_and_a_rules(
    tmp_path, registered
):
    """One function and its registration, no other edit: the report shows the statistic with
    its interval (summary.csv, the intervals table and figure, the terminal, across tasks, the
    words about them), and `pggbench check` takes it as a rule's statistic."""

    @registered(
        "p75",
        "75th percentile",
        "the final distance a quarter of the seeds end above",
        reported=True,
    )
    def p75(values):
        return np.quantile(values, 0.75, axis=-1)

    run_dir = full_run(tmp_path / "runs", unit="m")
    result = invoke(run_dir, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    # her ends at 0.05, 0.09, 0.07: sorted, the 75th percentile is 0.07 + 0.5 * (0.09 - 0.07)
    summary = pd.read_csv(tmp_path / "out" / "summary.csv").set_index("series")
    columns = list(summary.columns)
    at = columns.index("final_distance_iqm_ci_high") + 1
    assert columns[at : at + 3] == [
        "final_distance_p75",
        "final_distance_p75_ci_low",
        "final_distance_p75_ci_high",
    ]
    her = summary.loc["DDPG+HER"]
    assert her["final_distance_p75"] == pytest.approx(0.08)
    assert 0.05 <= her["final_distance_p75_ci_low"] <= 0.08 <= her["final_distance_p75_ci_high"]
    assert summary.loc["DDPG", "final_distance_p75"] == pytest.approx(0.65)
    md = (tmp_path / "out" / "report.md").read_text()
    statistics = _section(md, "Statistics")
    assert (
        "| method | n | mean [95% CI] | IQM [95% CI] | 75th percentile [95% CI] | note |"
        in statistics
    )
    assert re.search(
        r"\| DDPG\+HER \| 3 \| 0\.070 m \[0\.050, 0\.090\] \| 0\.070 m \[0\.050, 0\.090\] \| "
        r"0\.080 m \[0\.0[5-8]0, 0\.090\] \|",
        statistics,
    ), statistics
    words = " ".join(statistics.split())
    assert (
        "per method the mean, the IQM (interquartile mean, the mean of the middle half of the "
        "seeds) and the 75th percentile (the final distance a quarter of the seeds end above), "
        "each with its 95%" in words
    )
    assert "Final distance at the final epoch: mean, IQM and 75th percentile over seeds" in words
    data = report.load_runs([run_dir])
    built = report.build_report(data, reps=200)
    figure = report.figure_intervals(data, built.summary)
    assert [ax.get_title() for ax in figure.axes] == ["Mean", "IQM", "75th percentile"]
    console = Console(width=300, record=True, file=io.StringIO())
    console.print(report.summary_table(built.summary))
    terminal = console.export_text()
    assert "75th percentile [95% CI]" in terminal and "0.080 [0.0" in terminal
    # across tasks: distances over thresholds 0.5, 1, 2 and 0.5, 1.5, sorted 0.5 0.5 1 1.5 2
    seeds = pd.DataFrame(
        {
            "task": ["reach"] * 3 + ["rotate"] * 2,
            "series": ["PGG"] * 5,
            "seed": [0, 1, 2, 0, 1],
            "epochs": [4] * 5,
            "final_distance": [0.05, 0.1, 0.2, 0.5, 1.5],
            "threshold": [0.1] * 3 + [1.0] * 2,
        }
    )
    across = report.aggregate_across_tasks(seeds, reps=300)
    assert across.loc[0, "normalised_distance_p75"] == pytest.approx(1.5)
    shown = across_tasks_display(across)
    assert list(shown.columns)[-1] == "75th percentile [95% CI]"
    assert shown.iloc[0, -1].startswith("1.500 [")
    # and a rule's statistic, by its name
    rules = tmp_path / "rules.toml"
    rules.write_text(
        '[[absolute]]\ntask = "reach"\nmethod = "her"\nstatistic = "p75"\nmax = 0.0801\n'
    )
    checked = CliRunner().invoke(
        app, ["check", str(run_dir), "--rules", str(rules), "--json", "--reps", "200"]
    )
    assert checked.exit_code == 0, checked.output
    (rule,) = json.loads(checked.stdout)["results"]
    assert (rule["statistic"], rule["status"]) == ("p75", "PASS")
    assert rule["observed"] == pytest.approx(0.08)


# -- writing into a folder: never delete or overwrite what pggbench did not write ----------------


def _pgg_run(root: Path, run_id: str = "pgg") -> Path:
    return write_run(
        root,
        run_id,
        [
            {"method": "pgg", "seed": s, "status": "done", "distances": HER[s], "goals": g}
            for s, g in PGG_GOALS.items()
        ],
    )


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_folder_with_someone_elses_report_md_is_left_alone(tmp_path):
    run_dir = full_run(tmp_path / "runs")
    out = tmp_path / "d"
    out.mkdir()
    (out / "report.md").write_text("x\n")
    (out / "thesis.tex").write_text("y\n")
    result = invoke(run_dir, "--out", out)
    assert result.exit_code == 2, result.output
    assert f"{out} holds files that pggbench report did not write" in error_line(result)
    assert _listing(out) == {"report.md": b"x\n", "thesis.tex": b"y\n"}


@pytest.mark.slow
def test_a_rewritten_report_keeps_other_files_and_removes_only_its_own_stale_ones(tmp_path):
    out = tmp_path / "out"
    assert invoke(_pgg_run(tmp_path / "runs"), "--out", out).exit_code == 0
    assert (out / "figures" / "pursued_goals.svg").is_file()
    (out / "thesis.tex").write_text("mine")
    (out / "figures" / "mine.png").write_bytes(b"mine")
    (out / "figures" / ".success.png.tmp").write_bytes(b"mine too")  # a fixed temp name
    # no goal-choosing method: no pursued_goals figure
    result = invoke(full_run(tmp_path / "runs"), "--out", out)
    assert result.exit_code == 0, result.output
    assert (out / "thesis.tex").read_text() == "mine"
    assert (out / "figures" / "mine.png").read_bytes() == b"mine"
    assert (out / "figures" / ".success.png.tmp").read_bytes() == b"mine too"
    assert not (out / "figures" / "pursued_goals.svg").exists()  # an earlier report wrote it
    assert not (out / "figures" / "pursued_goals.png").exists()
    assert "pggbench report: full" in (out / "report.md").read_text()
    manifest = json.loads((out / report.MANIFEST).read_text())
    written = sorted(
        p
        for p in _listing(out)
        if p not in ("thesis.tex", "figures/mine.png", "figures/.success.png.tmp", report.MANIFEST)
    )
    assert manifest["files"] == written
    assert not [p for p in out.rglob(".*.tmp") if p.name != ".success.png.tmp"]


# the training episodes' final distance an epoch, for HER's seeds: exploration ahead of the
# deterministic policy in seed 0, behind it in seed 1 (DDPG's cells leave the column out)
HER_TRAIN = {0: [0.45, 0.25, 0.05, 0.04], 1: [0.7, 0.5, 0.3, 0.2], 2: [0.5, 0.2, 0.15, 0.1]}


@pytest.mark.slow
def test_the_exploration_figure_draws_the_training_episodes_beside_the_evaluation(tmp_path):
    cells = [
        {"method": "ddpg", "seed": s, "status": "done", "distances": d} for s, d in DDPG.items()
    ]
    cells += [
        {"method": "her", "seed": s, "status": "done", "distances": d, "train": HER_TRAIN[s]}
        for s, d in HER.items()
    ]
    out = tmp_path / "out"
    result = invoke(write_run(tmp_path / "runs", "explore", cells), "--out", out)
    assert result.exit_code == 0, result.output
    curves = pd.read_csv(out / "curves.csv")
    her = curves[curves["method"] == "her"].set_index("epoch")
    for epoch in range(1, 5):
        values = np.array([HER_TRAIN[s][epoch - 1] for s in HER_TRAIN])
        assert her.loc[epoch, "train_final_distance_mean"] == pytest.approx(values.mean())
        assert her.loc[epoch, "train_final_distance_std"] == pytest.approx(values.std(ddof=1))
    assert curves.loc[curves["method"] == "ddpg", "train_final_distance_mean"].isna().all()
    for kind in ("png", "svg", "pdf"):
        assert (out / "figures" / f"exploration.{kind}").is_file()
    md = (out / "report.md").read_text()
    assert "(figures/exploration.png)" in md and "training episodes" in md
    # a run that recorded no training distance: no figure, and this one's is removed
    result = invoke(full_run(tmp_path / "runs"), "--out", out)
    assert result.exit_code == 0, result.output
    assert not list((out / "figures").glob("exploration.*"))
    assert "(figures/exploration.png)" not in (out / "report.md").read_text()


def test_an_evaluation_that_repeats_one_trajectory_is_named(tmp_path):
    one_trajectory = "each evaluation's 10 episodes end at one distance"
    runs = tmp_path / "runs"
    # every evaluation of every cell: 10 episodes (RECORD's test_rollouts), std 0
    loaded = report.load_runs([full_run(runs, "same", record=RECORD)])
    (note,) = [n for n in report.build_report(loaded, reps=50).notes if one_trajectory in n]
    assert note.startswith("reach: ") and "success rate is 0 or 1" in note
    # one seed's evaluations spread: the episodes differ, no note
    cells = [{"method": "her", "seed": s, "status": "done", "distances": d} for s, d in HER.items()]
    cells[1]["spread"] = 0.02
    spread = report.load_runs([write_run(runs, "spread", cells, record=RECORD)])
    assert not [n for n in report.build_report(spread, reps=50).notes if one_trajectory[:20] in n]
    # the number of episodes unknown (no test_rollouts in run.json): no note either
    unknown = report.load_runs([full_run(runs, "unknown")])
    assert not [n for n in report.build_report(unknown, reps=50).notes if "one distance" in n]


@pytest.mark.slow
def test_a_report_never_overwrites_a_file_it_did_not_write(tmp_path):
    out = tmp_path / "out"
    assert invoke(full_run(tmp_path / "runs"), "--out", out).exit_code == 0
    (out / "figures" / "pursued_goals.png").write_bytes(b"a figure of mine")
    before = _listing(out)
    result = invoke(_pgg_run(tmp_path / "runs"), "--out", out)
    assert result.exit_code == 2, result.output
    assert (
        f"{out / 'figures' / 'pursued_goals.png'} was not written by pggbench report"
        in error_line(result)
    )
    assert _listing(out) == before


@pytest.mark.slow
def test_a_report_from_before_the_manifest_is_rewritten_in_place(tmp_path):
    out = tmp_path / "out"
    assert invoke(_pgg_run(tmp_path / "runs"), "--out", out).exit_code == 0
    (out / report.MANIFEST).unlink()  # as an older pggbench wrote it
    (out / "thesis.tex").write_text("mine")
    result = invoke(full_run(tmp_path / "runs"), "--out", out)
    assert result.exit_code == 0, result.output
    assert (out / "thesis.tex").read_text() == "mine"
    assert not (out / "figures" / "pursued_goals.png").exists()
    assert "pggbench report: full" in (out / "report.md").read_text()
    assert "thesis.tex" not in json.loads((out / report.MANIFEST).read_text())["files"]


@pytest.mark.slow
def test_a_corrupt_cycles_csv_is_left_out_with_a_note(tmp_path):
    run_dir = _pgg_run(tmp_path / "runs")
    path = run_dir / "reach" / "pgg" / "seed_1" / "cycles.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1] + [lines[-1].rsplit(",", 1)[0]]) + "\n")  # a short row
    result = invoke(run_dir, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    md = (tmp_path / "out" / "report.md").read_text()
    assert f"{path} left out: line 9 has 3 fields, the header has 4" in md
    goals = pd.read_csv(tmp_path / "out" / "pursued_goals.csv")
    assert set(goals["source"]) == {"cycles.csv", "metrics.csv"}  # seed 1 from metrics.csv


@pytest.mark.slow
def test_the_view_rrd_of_pggbench_view_may_share_the_report_folder(tmp_path, monkeypatch):
    run_dir = full_run(tmp_path / "runs")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "reports" / "full"
    out.mkdir(parents=True)
    (out / "view.rrd").write_bytes(b"rrd")  # `pggbench view`'s default output
    for _ in range(2):
        result = invoke(run_dir, "--runs-dir", tmp_path / "runs")
        assert result.exit_code == 0, result.output
    assert (out / "view.rrd").read_bytes() == b"rrd" and (out / "report.md").is_file()
    assert "view.rrd" not in json.loads((out / report.MANIFEST).read_text())["files"]


@pytest.mark.slow
def test_a_method_with_no_finished_epoch_says_no_seed_not_one_seed(tmp_path):
    cells = [{"method": "her", "seed": s, "status": "done", "distances": HER[s]} for s in (0, 1)]
    cells += [{"method": "ddpg", "seed": s, "status": "pending"} for s in (0, 1)]
    run_dir = write_run(tmp_path / "runs", "partial", cells)
    result = invoke(run_dir, "--out", tmp_path / "out", "--reps", 200)
    assert result.exit_code == 0, result.output
    md = (tmp_path / "out" / "report.md").read_text()
    results = md[md.index("## Results") : md.index("## Statistics")]
    row = [line for line in results.splitlines() if line.startswith("| DDPG | n/a | 0 of 2 |")]
    assert len(row) == 1 and "n/a (no seed yet)" in row[0] and "one seed" not in row[0]


# -- the page a reader sees: figure first, units, honest statistics, how to make it again -------


def _section(md: str, heading: str) -> str:
    """The text of the '## heading' section of report.md, up to the next '## '."""
    start = md.index(f"\n## {heading}\n")
    end = md.find("\n## ", start + 1)
    return md[start : end if end > 0 else None]


def test_the_page_opens_with_the_figure_and_results_then_the_statistics(full):
    out, _ = full
    page = (out / "report.html").read_text()
    body = page[page.index("<body>") :]
    figure = body.index('<img alt="Final distance to the original target against env steps')
    results_table = body.index("<table", figure)
    statistics = body.index("<h2>Statistics</h2>")
    intervals = body.index('<img alt="Final distance at the final epoch: mean and IQM')
    improvement = body.index('<img alt="P(X better than Y)')
    reproduce = body.index("<h2>Reproduce</h2>")
    assert (
        body.index("<h1>")
        < figure
        < results_table
        < statistics
        < intervals
        < improvement
        < reproduce
    )
    assert "<table" not in body[:figure]  # no table before the figure
    assert body.index("<h2>") == body.index("<h2>Results</h2>")
    # the intro's `pggbench report` is code, not literal backticks
    assert "<code>pggbench report</code>" in body[:figure] and "`" not in page
    # numbers never wrap; the figures sit in a CSS grid within a max width
    assert re.search(r"td \{[^}]*white-space: nowrap", page)
    assert "display: grid" in page and "max-width" in page
    md = (out / "report.md").read_text()
    assert (
        md.index("## Results")
        < md.index("(figures/distance_steps.png)")
        < md.index("| method |")
        < md.index("## Statistics")
        < md.index("## Reproduce")
    )


def test_the_results_table_has_units_and_the_numbers_by_hand(full):
    out, _ = full
    md = (out / "report.md").read_text()
    results = _section(md, "Results")
    assert "### reach: threshold 0.1 m" in results  # the task is the heading, not a column
    # the AUC by hand: seeds 0.2325, 0.3225, 0.17; mean 0.242, sample std 0.077
    assert (
        "| DDPG+HER | 4 | 3 | 0.070 ± 0.020 m | 3 of 3 below 0.1 m | 3 (3, 4, 2) | 0.242 ± 0.077 m |"
        in results
    )
    # ddpg: 0.5, 0.6, 0.7 at every epoch: mean 0.6, sample std 0.1, the AUC the same
    assert (
        "| DDPG | 4 | 3 | 0.600 ± 0.100 m | 0 of 3 below 0.1 m | never | 0.600 ± 0.100 m |"
        in results
    )
    assert "| reach |" not in results
    statistics = _section(md, "Statistics")
    # the 2.5% and 97.5% bootstrap quantiles of 3 seeds' mean are the smallest and largest seed
    assert "| DDPG+HER | 3 | 0.070 m [0.050, 0.090] | 0.070 m [0.050, 0.090] |" in statistics
    seeds = _section(md, "Seeds")
    assert "final distance (m)" in seeds and "| DDPG+HER | 2 | done | 4 | 400 | 0.070 |" in seeds
    page = (out / "report.html").read_text()
    assert "<td>0.070 ± 0.020 m</td>" in page


@pytest.mark.slow
@pytest.mark.parametrize(
    "distance, unit, shown",
    [
        ("euclidean", None, "0.070 ± 0.020 |"),  # a run from before task files had a unit
        ("rotation", None, "0.070 ± 0.020 rad |"),  # the rotation distance is an angle in radians
        ("euclidean", "mm", "0.070 ± 0.020 mm |"),  # whatever the task file says
    ],
)
def test_the_unit_is_the_recorded_one_and_an_old_run_still_reports(tmp_path, distance, unit, shown):
    run_dir = write_run(
        tmp_path / "runs",
        "old",
        [{"method": "her", "seed": s, "status": "done", "distances": HER[s]} for s in HER],
        unit=unit,
        distance=distance,
    )
    result = invoke(run_dir, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert shown in _section((tmp_path / "out" / "report.md").read_text(), "Results")


# two more seeds for the five-seed runs
HER5 = {**HER, 3: [0.5, 0.2, 0.1, 0.06], 4: [0.5, 0.3, 0.1, 0.08]}
DDPG5 = {**DDPG, 3: [0.8] * 4, 4: [0.9] * 4}


def _two_methods(root: Path, run_id: str, seeds: int) -> Path:
    cells = [
        {"method": "ddpg", "seed": s, "status": "done", "distances": DDPG5[s]} for s in range(seeds)
    ]
    cells += [
        {"method": "her", "seed": s, "status": "done", "distances": HER5[s]} for s in range(seeds)
    ]
    return write_run(root, run_id, cells)


@pytest.mark.slow
def test_two_seeds_say_in_words_what_their_statistics_cannot_and_five_do_not(tmp_path):
    out2, out5 = tmp_path / "out2", tmp_path / "out5"
    assert invoke(_two_methods(tmp_path / "runs", "two", 2), "--out", out2).exit_code == 0
    assert invoke(_two_methods(tmp_path / "runs", "five", 5), "--out", out5).exit_code == 0
    two = (out2 / "report.md").read_text()
    row = pd.read_csv(out2 / "comparisons.csv").iloc[0]
    # her 0.05, 0.09 against ddpg 0.5, 0.6: every pair and every resample favours her
    assert (row["p_a_better"], row["p_a_better_ci_low"], row["p_a_better_ci_high"]) == (1, 1, 1)
    statistics = _section(two, "Statistics")
    assert "1.00 [1.00, 1.00]" in statistics
    assert "DDPG has 2 seeds and DDPG+HER has 2 seeds: fewer than 3 seeds" in statistics
    assert "not that X is certainly better" in statistics
    assert "the interval is the two seeds' range, the IQM is the mean" in statistics
    assert "fewer than 3 seeds" in (out2 / "report.html").read_text()
    five = (out5 / "report.md").read_text()
    assert "fewer than 3 seeds" not in five
    assert "fewer than 3 seeds" not in (out5 / "report.html").read_text()
    assert "trims nothing" not in five  # 5 seeds: the IQM cuts one off each end
    # still P = 1 [1, 1] with 5 against 5: said to be no certainty, with the least p there is
    statistics = _section(five, "Statistics")
    assert "Zero-width intervals" in statistics
    assert f"no p below {2 / math.comb(10, 5):.2g}" in statistics  # 0.0079


def test_the_end_holds_the_commands_budget_wall_time_config_and_versions(full):
    out, _ = full
    md = (out / "report.md").read_text()
    assert md.index("## Statistics") < md.index("## Reproduce") < md.index("## Files")
    end = _section(md, "Reproduce")
    assert f"```\n{shlex.join(COMMAND)}\n```" in end
    assert f"```\n{shlex.join(RESUME)}\n```" in end
    assert "trained 2026-01-01T00:00:00+00:00 on commit abc1234567" in end
    assert "resumed 2026-01-02T00:00:00+00:00 on commit def7654321 (dirty)" in end
    for name, version in RECORD["versions"].items():
        assert f"| {name} | {version} |" in end
    assert "| git commit | abc |" in end and "| host | machine x86_64, cpus 2 |" in end
    # 2 cycles x 2 episodes x 25 steps = 100 env steps an epoch (as metrics.csv has them),
    # 4 epochs: 400 a cell; 2 cycles x 5 updates x 4 epochs = 40 updates
    assert (
        "| 4 | 2 cycles × 2 episodes × 25 steps, 5 updates a cycle | 100 | 400 | 40 | "
        "10 episodes an epoch | 6 done |" in end
    )
    # wall_time_s at the last epoch is 4 x 1.5 = 6 s in every cell: 3 cells, 18 s
    assert "| DDPG+HER | 3 | 6 s (6 s to 6 s) | 18 s |" in end
    assert "| hidden | 64, 64 |" in end and "| gamma | 0.98 |" in end
    page = (out / "report.html").read_text()
    assert f"<pre><code>{shlex.join(COMMAND)}</code></pre>" in page


def test_how_to_read_it_speaks_of_this_report(full):
    out, _ = full
    md = (out / "report.md").read_text()
    how = _section(md, "How to read it")
    assert "n: 3 for every method" in how and "threshold (0.1 m)" in how
    assert "metres (m)" in how and "10 evaluation episodes" in how
    assert "(100 an epoch)" in how
    # exact two-sided Mann-Whitney with 3 against 3: p >= 2 / C(6, 3) = 0.1
    assert (
        "with 3 seeds against 3 it can give no p below 0.1, so no difference here can "
        "reach p < 0.05" in how
    )
    page = (out / "report.html").read_text()
    for internal in ("pandas", "arch<8", "rliable was not used"):
        assert internal not in page and internal not in md


@pytest.mark.slow
def test_epochs_reports_every_cell_as_of_that_epoch(tmp_path):
    """--epochs 2 of the 4-epoch run and of a run of 2 epochs of the same cells read the same:
    the numbers are those of the first two epochs, by hand."""
    run_dir = full_run(tmp_path / "runs", unit="m")
    short = write_run(
        tmp_path / "runs",
        "short",
        [
            {"method": "her", "seed": s, "status": "done", "distances": d[:2]}
            for s, d in HER.items()
        ],
    )
    result = invoke(run_dir, "--epochs", "2", "--out", tmp_path / "at2")
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(tmp_path / "at2" / "summary.csv").set_index("method")
    her = summary.loc["her"]
    assert her["final_epoch"] == 2 and her["n"] == 3 and her["status"] == "3 done"
    assert her["final_distance_mean"] == pytest.approx(np.mean([d[1] for d in HER.values()]))
    # epochs 1-2 by hand: (0.5 + 0.3) / 2, (0.6 + 0.4) / 2, (0.4 + 0.09) / 2 -> 1.145 / 3
    assert her["auc_mean"] == pytest.approx(0.381667, abs=1e-6)
    assert her["epochs_to_learned"] == "never, never, 2"  # only seed 2 was below 0.1 by epoch 2
    curves = pd.read_csv(tmp_path / "at2" / "curves.csv")
    assert curves["epoch"].max() == 2
    report = (tmp_path / "at2" / "report.md").read_text()
    assert "every cell as of epoch 2" in report and "--epochs 2" in report
    assert invoke(short, "--out", tmp_path / "short").exit_code == 0
    alone = pd.read_csv(tmp_path / "short" / "summary.csv").set_index("method").loc["her"]
    for column in ("final_distance_mean", "final_distance_std", "auc_mean", "epochs_to_learned"):
        assert alone[column] == her[column]
    bad = invoke(run_dir, "--epochs", "0", "--out", tmp_path / "bad")
    assert bad.exit_code == 2 and "--epochs must be at least 1" in bad.output
    assert not (tmp_path / "bad").exists()


def test_goals_pursued_on_the_other_side_of_the_target_are_noted(tmp_path):
    """Orientation cells whose pursued quaternions have <goal, target> < 0 in most cycles get a
    note naming them (their evaluation tells +target, a goal they did not train for); the
    same cells trained with goal_sign 'target', or with goals on the target's side, do not."""
    target = [0.0, 0.0, 0.0, 1.0]
    cells = [
        {"method": "pgg", "seed": s, "status": "done", "distances": [3.0, 2.5]} for s in range(3)
    ]

    def run(run_id, sides, goal_sign=None):
        run_dir = write_run(tmp_path / "runs", run_id, cells, distance="rotation")
        for seed, side in enumerate(sides):
            folder = run_dir / "reach" / "pgg" / f"seed_{seed}"
            config = json.loads((folder / "config.json").read_text())
            config["target"] = target
            if goal_sign:
                config["config"] = {"goal_sign": goal_sign}
            (folder / "config.json").write_text(json.dumps(config))
            rows = [
                "epoch,cycle,env_steps,pursued_goal_distance,"
                + ",".join(f"pursued_goal_{i}" for i in range(4))
            ]
            for c, sign in enumerate(side):  # two cycles an epoch
                rows.append(
                    f"{c // 2 + 1},{c % 2},{(c + 1) * STEPS // 2},0.5,0.1,0.0,0.0,{sign * 0.995}"
                )
            (folder / "cycles.csv").write_text("\n".join(rows) + "\n")
        return run_dir

    # seed 0 on the target's side, seed 1 on the other in 3 of 4 cycles, seed 2 in all 4
    mixed = report.load_run(run("mixed", [[1, 1, 1, 1], [1, -1, -1, -1], [-1, -1, -1, -1]]))
    (note,) = [n for n in mixed.notes if "other side" in n]
    assert (
        note.startswith(
            "reach, DDPG+HER+PGG: seeds 1, 2 pursued goals on the other side of the target"
        )
        and "in 75%, 100% of their cycles" in note
    )
    assert not report.load_run(run("signed", [[-1] * 4] * 3, "target")).notes
    assert not report.load_run(run("same", [[1] * 4] * 3)).notes


@pytest.mark.slow
def test_a_manifest_naming_a_file_through_a_link_is_refused_and_nothing_outside_changes(tmp_path):
    out = tmp_path / "out"
    assert invoke(full_run(tmp_path / "runs"), "--out", out).exit_code == 0
    outside = tmp_path / "home"
    outside.mkdir()
    (outside / "x").write_text("the user's\n")
    (out / "sub").symlink_to(outside)
    manifest = json.loads((out / report.MANIFEST).read_text())
    (out / report.MANIFEST).write_text(
        json.dumps({**manifest, "files": manifest["files"] + ["sub/x"]})
    )
    before = _listing(out)
    result = invoke(full_run(tmp_path / "runs2"), "--out", out)
    assert result.exit_code == 2, result.output
    assert (
        f"lists sub/x, reached through a link: {out / 'sub'} is a symbolic link (to {outside})"
    ) in error_line(result)
    assert (outside / "x").read_text() == "the user's\n"
    assert _listing(out) == before
