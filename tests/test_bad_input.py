"""Bad input refused before anything is written (docs/faults.md, Validation): one line on
stderr naming the problem and what is valid, exit 2, and no run folder."""

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import error_line, in_a_terminal, invoke

from pggbench import methods as registry

TASKS = Path(__file__).resolve().parent.parent / "tasks"


# -- a task's numbers are finite ----------------------------------------------------------------


@pytest.mark.parametrize(
    "base, edit, field",
    [
        ("fetch-reach-far", ("threshold = 0.05", "threshold = inf"), "goal.threshold"),
        ("fetch-reach-far", ("threshold = 0.05", "threshold = nan"), "goal.threshold"),
        (
            "fetch-reach-far",
            ("goal = [1.162, 0.929, 0.685]", "goal = [1.162, nan, 0.685]"),
            "target.goal.1",
        ),
        (
            "fetch-reach-far",
            ("goal = [1.162, 0.929, 0.685]", "goal = [1.162, 0.929, -inf]"),
            "target.goal.2",
        ),
        (
            "fetch-reach-far",
            ('unit = "m"', 'unit = "m"\nreward = "dense"\nmax_distance = inf'),
            "goal.max_distance",
        ),
        ("hand-egg-spin-z-easy", ("angle = 1.5707963267948966", "angle = nan"), "target.angle"),
        (
            "hand-egg-spin-z-easy",
            ("axis = [0.0, 0.0, 1.0]", "axis = [0.0, inf, 1.0]"),
            "target.axis.1",
        ),
    ],
)
def test_a_task_with_nan_or_inf_is_refused_and_writes_nothing(tmp_path, base, edit, field):
    text = (TASKS / f"{base}.toml").read_text()
    assert edit[0] in text
    task_file = tmp_path / "bad.toml"
    task_file.write_text(text.replace(edit[0], edit[1], 1))
    runs = tmp_path / "runs"
    result = invoke("run", "--task", task_file, "--preset", "quick", "--runs-dir", runs)
    assert result.exit_code == 2, result.output
    assert (
        error_line(result)
        == f"error: task file {task_file}: field '{field}': Input should be a finite number"
    )
    assert not runs.exists()


# -- a file nested too deeply for the TOML parser -----------------------------------------------

DEEP = "[" * 5000 + "]" * 5000  # tomllib parses nesting recursively: a RecursionError


def test_a_task_file_nested_5000_deep_is_one_line(tmp_path):
    task_file = tmp_path / "deep.toml"
    task_file.write_text(
        (TASKS / "fetch-reach-far.toml")
        .read_text()
        .replace('id = "FetchReach-v4"', f'id = "FetchReach-v4"\nkwargs = {{ a = {DEEP} }}', 1)
    )
    runs = tmp_path / "runs"
    expected = (
        f"error: task file {task_file}: its arrays or inline tables are nested too "
        "deeply to read (a task file needs a few levels)"
    )
    result = invoke("run", "--task", task_file, "--preset", "quick", "--runs-dir", runs)
    assert result.exit_code == 2 and error_line(result) == expected
    assert not runs.exists()
    result = invoke("tasks", task_file, "--no-measure")
    assert result.exit_code == 2 and error_line(result) == expected


@pytest.mark.parametrize("command", ["check", "suite"])
def test_a_rules_or_suite_file_nested_5000_deep_is_one_line(tmp_path, command):
    rules = tmp_path / "deep.toml"
    rules.write_text(
        f'task = "tiny"\npin = {{ a = {DEEP} }}\n[[absolute]]\nmethod = "her"\nmax = 1.0\n'
    )
    runs = tmp_path / "runs"
    args = ["--rules", rules] if command == "check" else [rules]
    result = invoke(command, *args, "--runs-dir", runs)
    assert result.exit_code == 2, result.output
    assert error_line(result) == (
        f"error: rules file {rules}: its arrays or inline tables are "
        "nested too deeply to read (a rules file needs a few levels)"
    )
    assert not runs.exists()


# -- a rule's bounds are finite -----------------------------------------------------------------


@pytest.mark.parametrize(
    "kind, bound, field",
    [
        ("absolute", "max = nan", "max"),
        ("absolute", "min = -inf", "min"),
        ("relative", 'beats = "ddpg"\nmargin = inf', "margin"),
        ("baseline", "tolerance = nan", "tolerance"),
    ],
)
def test_a_rule_bound_of_nan_or_inf_is_refused(tmp_path, kind, bound, field):
    rules = tmp_path / "rules.toml"
    rules.write_text(f'task = "tiny"\n[[{kind}]]\nmethod = "her"\n{bound}\n')
    result = invoke("check", tmp_path / "no-run", "--rules", rules)
    assert result.exit_code == 2, result.output
    assert error_line(result) == (
        f"error: rules file {rules}: [[{kind}]] #1, field '{field}': "
        "Input should be a finite number"
    )


# -- a run's numbers out of the contract's range -----------------------------------------------


def write_run(root: Path, rows: list[str]) -> Path:
    """A run of one done cell whose metrics.csv holds rows (epoch,env_steps,final_distance,
    success_rate), by the contract (runs/README.md)."""
    run_dir, folder = root / "r", "reach/her/seed_0"
    (run_dir / folder).mkdir(parents=True)
    (run_dir / folder / "config.json").write_text(
        json.dumps(
            {
                "task": "reach",
                "method": "her",
                "seed": 0,
                "task_spec": {
                    "name": "reach",
                    "goal": {"kind": "position", "distance": "euclidean", "threshold": 0.1},
                },
            }
        )
    )
    (run_dir / folder / "metrics.csv").write_text(
        "\n".join(["epoch,env_steps,final_distance,success_rate", *rows]) + "\n"
    )
    (run_dir / "run.json").write_text(
        json.dumps(
            {
                "format": 1,
                "id": "r",
                "created": "2026-01-01T00:00:00+00:00",
                "config": {"preset": "quick", "methods": ["her"]},
                "cells": [
                    {
                        "task": "reach",
                        "method": "her",
                        "seed": 0,
                        "status": "done",
                        "folder": folder,
                    }
                ],
            }
        )
    )
    return run_dir


@pytest.mark.parametrize(
    "row, problem",
    [
        ("2,200,-5,0.0", "line 3: final_distance -5 is out of range (a distance is at least 0)"),
        ("2,200,0.05,7", "line 3: success_rate 7 is out of range (a rate is in [0, 1])"),
        ("2,200,0.05,-0.5", "line 3: success_rate -0.5 is out of range (a rate is in [0, 1])"),
    ],
)
def test_out_of_range_metrics_are_a_corrupt_file_for_report_and_check(tmp_path, row, problem):
    run_dir = write_run(tmp_path, ["1,100,0.2,0.0", row])
    metrics = run_dir / "reach/her/seed_0/metrics.csv"
    rules = tmp_path / "rules.toml"
    rules.write_text(
        'task = "reach"\n[[absolute]]\nmethod = "her"\nmetric = "success_rate"\nmin = 0.5\n'
    )
    out = tmp_path / "report"
    for args in (
        ["report", run_dir, "--out", out, "--reps", 100],
        ["check", run_dir, "--rules", rules, "--reps", 100],
    ):
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        assert error_line(result) == f"error: {metrics} is corrupt: {problem}"
    assert not out.exists()


# -- a broken method plug-in ---------------------------------------------------------------------


@pytest.fixture
def broken_plugin(tmp_path, monkeypatch):
    """A real installed plug-in (a dist-info on sys.path, found by importlib.metadata as pip's
    would be) whose module raises on import."""
    site = tmp_path / "site"
    (site / "flaky_method").mkdir(parents=True)
    (site / "flaky_method" / "__init__.py").write_text(
        'raise ImportError("flaky_method needs libflaky.so")\n'
    )
    dist = site / "flaky_method-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: flaky-method\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pggbench.methods]\nflaky = flaky_method:METHOD\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(registry, "_REGISTRY", None)
    yield (
        "method plug-in 'flaky' (flaky_method:METHOD) cannot be loaded: ImportError: "
        "flaky_method needs libflaky.so"
    )
    monkeypatch.setattr(registry, "_REGISTRY", None)


def test_a_broken_plugin_blocks_only_the_runs_that_ask_for_it(tmp_path, tiny_task, broken_plugin):
    runs = tmp_path / "runs"
    result = invoke("run", "--task", tiny_task(), "--methods", "her,flaky", "--runs-dir", runs)
    assert result.exit_code == 2 and error_line(result) == f"error: {broken_plugin}"
    # --methods her goes past the methods: the next check (the preset) is what stops it here
    result = invoke(
        "run", "--task", tiny_task(), "--methods", "her", "--preset", "huge", "--runs-dir", runs
    )
    assert result.exit_code == 2
    assert error_line(result).startswith("error: task tiny has no preset 'huge'")
    assert not runs.exists()
    listed = invoke("methods")
    assert listed.exit_code == 0, listed.output
    assert "flaky" in listed.output and "broken" in listed.output
    assert f"broken: {broken_plugin}" in listed.output.splitlines()
    assert "pgg-noher" in listed.output  # the others are listed as ever


# -- count flags and names within bounds --------------------------------------------------------


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["report", "--reps", 10**12],
            "--reps must be at most 1,000,000 (got 1,000,000,000,000): a 95% interval needs about "
            "10,000",
        ),
        (
            ["check", "--rules", "r.toml", "--reps", 10**12],
            "--reps must be at most 1,000,000 (got 1,000,000,000,000): a 95% interval needs about "
            "10,000",
        ),
        (
            ["suite", "s.toml", "--reps", 10**9],
            "--reps must be at most 1,000,000 (got 1,000,000,000): a 95% interval needs about 10,000",
        ),
        (["run", "--seeds", 10**12], "--seeds must be at most 10,000 (got 1,000,000,000,000)"),
        (
            ["run", "--workers", 10**12],
            "--workers must be at most 1,024 (got 1,000,000,000,000): worker processes on this machine",
        ),
        (
            ["run", "--seed-batch", 10**12],
            "--seed-batch must be at most 10,000 (got 1,000,000,000,000)",
        ),
        (
            ["run", "--env-threads", 10**12, "--task", "fetch-reach-far"],
            "--env-threads 1000000000000: Input should be less than or equal to 1024",
        ),
        (["bench", "--repeats", 10**12], "--repeats must be at most 1,000 (got 1,000,000,000,000)"),
        (
            ["run", "--run-id", "r" * 300],
            "--run-id is 300 bytes long; a run id is at most 200 (a "
            "folder name, and part of its report's)",
        ),
    ],
)
def test_huge_counts_and_a_long_run_id_are_one_line(tmp_path, monkeypatch, args, expected):
    monkeypatch.chdir(tmp_path)
    result = invoke(*args, *(["--runs-dir", tmp_path / "runs"] if args[0] != "bench" else []))
    assert result.exit_code == 2, result.output
    assert error_line(result) == f"error: {expected}"
    assert not (tmp_path / "runs").exists() and not (tmp_path / "reports").exists()


# -- replay buffers larger than the machine's memory -------------------------------------------


def test_buffer_bytes_is_what_a_replay_buffer_allocates():
    from pggbench.replay import ReplayBuffer, buffer_bytes
    from pggbench.task import load_task

    task = load_task("fetch-reach-far")
    buffer = ReplayBuffer(task, 10, 3, 4, 5_000, np.zeros(3))
    held = sum(
        a.nbytes
        for name, a in vars(buffer).items()
        if isinstance(a, np.ndarray) and name != "target"
    )  # the target is not per slot
    assert buffer_bytes(50, 10, 3, 4, 5_000) == held


def test_a_buffer_larger_than_the_available_memory_is_one_line_before_anything(tmp_path, tiny_task):
    task_file = tiny_task(learner="buffer_size = 1_000_000_000_000")
    runs = tmp_path / "runs"
    result = invoke(
        "run",
        "--task",
        task_file,
        "--methods",
        "ddpg",
        "--seeds",
        3,
        "--preset",
        "quick",
        "--workers",
        2,
        "--runs-dir",
        runs,
    )
    assert result.exit_code == 2, result.output
    # 2 cells at once x 2e10 slots x (51 x 10 x 4 + 51 x 3 x 8 + 50 x 4 x 4 + 3 x 8 + 51 + 51 x 8
    # + 8) bytes
    needed = 2 * 20_000_000_000 * (2040 + 1224 + 800 + 24 + 51 + 408 + 8) / 2**30
    line = error_line(result)
    match = re.fullmatch(
        r"error: the replay buffers need ([\d,.]+) GiB \(2 cells at once; task tiny: "
        r"buffer_size 1,000,000,000,000\), but this machine has [\d,.]+ GiB available "
        r"\(MemAvailable\); lower buffer_size in the task file's \[learner\] or its preset, or "
        r"run fewer cells at once with --workers",
        line,
    )
    assert match, line
    assert float(match.group(1).replace(",", "")) == pytest.approx(needed, abs=0.1)
    assert not runs.exists()


# -- a long suite asks once on a terminal -------------------------------------------------------


@pytest.mark.slow
def test_a_long_suite_asks_once_on_a_terminal_and_no_writes_nothing(tmp_path, tiny_task):
    suite = tmp_path / "long.toml"
    suite.write_text(f"""
[[runs]]
id = "a"
task = "{tiny_task()}"
methods = "her"
seeds = 2
preset = "quick"
epochs = 200000

[[runs]]
id = "b"
task = "{tiny_task()}"
methods = "ddpg"
seeds = 1
preset = "quick"

[[absolute]]
task = "tiny"
method = "her"
max = 10.0
""")
    runs = tmp_path / "runs"
    code, output = in_a_terminal(
        ["suite", suite, "--runs-dir", runs, "--quiet"], b"n\n", b"Start it?", tmp_path
    )
    assert output.count("Start it? [y/N]") == 1, output
    assert "suite long, run a:" in output and "suite long, run b:" in output
    assert re.search(r"suite long: 2 runs, one after another: about [\d.]+ h in all", output)
    assert code == 1 and "nothing was started" in output
    assert not runs.exists() and not (tmp_path / "reports").exists()


@pytest.mark.slow
def test_an_adaptive_suite_plans_its_first_stage_on_a_terminal(tmp_path, tiny_task):
    """suite --adaptive asks about its first stage (stage_size seeds a method, not the table's
    seeds), and says what later stages may add."""
    suite = tmp_path / "long.toml"
    suite.write_text(f"""
[adaptive]
stage_size = 2
stages = 3

[[runs]]
id = "a"
task = "{tiny_task()}"
methods = "her,pgg"
seeds = 7
preset = "quick"
epochs = 200000

[[relative]]
task = "tiny"
method = "pgg"
beats = "her"
""")
    runs = tmp_path / "runs"
    code, output = in_a_terminal(
        ["suite", suite, "--adaptive", "--runs-dir", runs, "--quiet"],
        b"n\n",
        b"Start it?",
        tmp_path,
    )
    text = " ".join(output.split())
    assert "4 cells (her, pgg x seeds 0,1)" in text, output
    assert re.search(
        r"suite long: 1 run, this stage about [\d.]+ h; each later stage \(up to 3 in all, 2 more seeds a method each\)",
        text,
    ), output
    assert code == 1 and "nothing was started" in output
    assert not runs.exists()


# -- bf16 on a CPU without bf16 instructions ----------------------------------------------------


@pytest.mark.slow
def test_bf16_on_a_cpu_that_emulates_it_warns_once_before_training(tmp_path, tiny_task):
    from pggbench.cpu import native_precisions

    runs = tmp_path / "runs"
    result = invoke(
        "run",
        "--task",
        tiny_task(epochs=1, cycles=1),
        "--methods",
        "ddpg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--precision",
        "bf16",
        "--runs-dir",
        runs,
        "--run-id",
        "r",
        "--quiet",
    )
    assert result.exit_code == 0, result.output  # a warning, never a refusal
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    if "bf16" in (native_precisions() or ["bf16"]):
        assert warnings == []
        return
    assert warnings == [
        "warning: --precision bf16 is emulated on this CPU (no avx512_bf16 or amx_bf16 in "
        "/proc/cpuinfo): its cells train about 10-16x slower than in fp32 (`pggbench bench "
        "--precision bf16` measures it here); --precision fp32 is the fast one on this machine"
    ]
    assert (runs / "r" / "tiny" / "ddpg" / "seed_0" / "metrics.csv").is_file()


# -- a refused checkpoint is one line, with no warning of torch's before it -----------------------


@pytest.mark.slow
def test_a_refused_plain_pickle_checkpoint_prints_no_torch_warning(tmp_path):
    import pickle
    import subprocess

    cell = tmp_path / "cell"
    cell.mkdir()
    # a plain pickle (not torch.save's zip): torch's weights-only unpickler warns about its
    # protocol, then refuses it
    (cell / "checkpoint.pt").write_bytes(pickle.dumps({"format": 2, "payload": {1, 2}}))
    code = (
        "from pathlib import Path\nfrom pggbench import checkpoint\n"
        f"try:\n    checkpoint.load(None, Path({str(cell)!r}))\n"
        "except checkpoint.CheckpointError as err:\n    print(err)\n"
    )
    done = subprocess.run(
        [sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, timeout=120
    )
    assert done.stdout.strip() == (
        f"{cell / 'checkpoint.pt'} is not a pggbench checkpoint of plain data (it holds other "
        "objects); refusing to load it. Delete it (and replay/) to retrain the cell from the "
        "start."
    )
    assert "Warning" not in done.stderr, done.stderr


# -- the terminal's summary: ± and one n/a -------------------------------------------------------


@pytest.mark.slow
def test_the_terminal_summary_prints_plus_minus_and_one_na_per_value(tmp_path):
    run_dir = write_run(tmp_path, ["1,100,0.2,0.0", "2,200,0.05,1.0"])
    record = json.loads((run_dir / "run.json").read_text())
    record["config"]["methods"] = ["her", "ddpg"]
    record["cells"].append(
        {
            "task": "reach",
            "method": "ddpg",
            "seed": 0,
            "status": "pending",
            "folder": "reach/ddpg/seed_0",
        }
    )  # no epoch yet
    (run_dir / "run.json").write_text(json.dumps(record))
    result = invoke("report", run_dir, "--out", tmp_path / "out", "--reps", 100)
    assert result.exit_code == 0, result.output
    rows = {
        line.split("│")[1].strip(): [c.strip() for c in line.split("│")[1:-1]]
        for line in result.stdout.splitlines()
        if line.count("│") > 5
    }
    assert "mean ± std (ddof=1)" in result.stdout and "+-" not in result.stdout
    assert rows["her"][3] == "0.050 (one seed)" and rows["her"][4] == "0.050 (one seed)"
    assert rows["ddpg"][3] == "n/a (no seed yet)" and rows["ddpg"][4] == "n/a"
    assert "n/a n/a" not in result.stdout and "(n<2)" not in result.stdout
