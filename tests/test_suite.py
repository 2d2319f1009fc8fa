"""`pggbench suite`: one command makes a benchmark's runs, resumes or extends them, checks the
suite's rules and writes its report."""

import json
import os
import signal
from pathlib import Path

import pandas as pd
import pytest
from helpers import error_line, invoke, leftovers, session_members, start, wait_for_rows

import pggbench

# the command a suite's run records: as `python -m pggbench run ...` recorded it in a process
# of its own
RUN_COMMAND = [str(Path(pggbench.__file__).with_name("__main__.py")), "run"]


def write_suite(path, task, epochs):
    path.write_text(f"""
[[runs]]
id = "a"
task = "{task}"
methods = "her"
seeds = 1
preset = "quick"
epochs = {epochs}

[[absolute]]
task = "tiny"
method = "her"
max = 10.0
""")


@pytest.mark.slow
def test_a_suite_runs_then_extends_and_checks(tmp_path, tiny_task, monkeypatch):
    monkeypatch.chdir(tmp_path)
    suite = tmp_path / "suite.toml"
    task = tiny_task()
    write_suite(suite, task, 2)
    runs = tmp_path / "runs"
    first = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100)
    assert first.exit_code == 0, first.output
    made = ["--task", str(task), "--methods", "her", "--preset", "quick", "--runs-dir", str(runs)]
    made += ["--run-id", "a", "--yes", "--seeds", "1", "--epochs", "2", "--quiet"]
    assert json.loads((runs / "a" / "run.json").read_text())["command"] == RUN_COMMAND + made
    metrics = runs / "a" / "tiny" / "her" / "seed_0" / "metrics.csv"
    assert list(pd.read_csv(metrics)["epoch"]) == [1, 2]
    assert "PASS" in first.output and (tmp_path / "reports" / "suite" / "report.md").is_file()
    again = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100)
    assert again.exit_code == 0 and list(pd.read_csv(metrics)["epoch"]) == [1, 2]
    write_suite(suite, tiny_task(), 3)  # raise the budget: the run trains on
    # ... but checked before it does, its rule waits for the epoch the suite now asks for
    waiting = invoke("suite", suite, "--runs-dir", runs, "--check-only", "--reps", 100)
    assert waiting.exit_code == 3, waiting.output
    assert "PENDING" in waiting.output and list(pd.read_csv(metrics)["epoch"]) == [1, 2]
    extended = invoke(
        "suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100, "--seed-batch", 2
    )
    assert extended.exit_code == 0, extended.output
    assert "--seed-batch 2" in extended.output  # passed on to the run it resumes
    assert list(pd.read_csv(metrics)["epoch"]) == [1, 2, 3]
    config = json.loads((metrics.parent / "config.json").read_text())
    assert config["config"]["epochs"] == 3  # the cell's own record of its budget, extended
    record = json.loads((runs / "a" / "run.json").read_text())
    assert record["config"]["tasks"]["tiny"]["epochs"] == 3 and len(record["segments"]) == 2
    resumed = ["--resume", str(runs / "a"), "--yes", "--seeds", "1", "--epochs", "3", "--quiet"]
    assert record["segments"][1]["command"] == RUN_COMMAND + resumed + ["--seed-batch", "2"]


@pytest.mark.slow
def test_a_suite_with_drop_replay_leaves_its_done_cells_their_contract_files_only(
    tmp_path, tiny_task, monkeypatch
):
    """--drop-replay is passed on to every run the suite makes: a done cell keeps its contract
    files, no checkpoint and no replay, and the same numbers as a suite that keeps them."""
    monkeypatch.chdir(tmp_path)
    suite = tmp_path / "suite.toml"
    write_suite(suite, tiny_task(), 2)
    for runs, flags in (("kept", []), ("dropped", ["--drop-replay"])):
        made = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100, *flags)
        assert made.exit_code == 0, made.output
    kept, dropped = (tmp_path / r / "a" / "tiny" / "her" / "seed_0" for r in ("kept", "dropped"))
    assert (kept / "checkpoint.pt").is_file() and list((kept / "replay").glob("*.npz"))
    assert not (dropped / "checkpoint.pt").exists() and not (dropped / "replay").exists()
    assert "--drop-replay" in json.loads((dropped.parents[2] / "run.json").read_text())["command"]
    for name in ("eval_episodes.csv", "cycles.csv"):
        assert (kept / name).read_bytes() == (dropped / name).read_bytes()


@pytest.mark.slow
def test_a_suite_run_from_a_first_seed_and_a_run_from_another_refused(
    tmp_path, tiny_task, monkeypatch
):
    """[[runs]] first_seed = 3: the run's seeds are 3..; a suite asking the same run id from
    another first seed is refused (growing it would add seeds the suite does not name)."""
    monkeypatch.chdir(tmp_path)
    suite, runs = tmp_path / "suite.toml", tmp_path / "runs"
    write_suite(suite, tiny_task(), 2)
    suite.write_text(suite.read_text().replace("seeds = 1\n", "seeds = 1\nfirst_seed = 3\n"))
    made = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100)
    assert made.exit_code == 0, made.output
    record = json.loads((runs / "a" / "run.json").read_text())
    command = record["command"]
    assert record["config"]["seeds"] == [3] and command[command.index("--first-seed") + 1] == "3"
    assert (runs / "a" / "tiny" / "her" / "seed_3" / "metrics.csv").is_file()
    suite.write_text(suite.read_text().replace("first_seed = 3", "first_seed = 0"))
    refused = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100)
    assert refused.exit_code == 2, refused.output
    assert "it has first seed 3, the suite's [[runs]] table asks for 0" in error_line(refused)


def test_a_rules_file_without_runs_is_not_a_suite(tmp_path):
    rules = tmp_path / "rules.toml"
    rules.write_text('[[absolute]]\ntask = "t"\nmethod = "her"\nmax = 1\n')
    result = invoke("suite", rules, "--runs-dir", tmp_path)
    assert result.exit_code == 2 and "names no runs" in error_line(result)


def test_the_paper_suite_file_is_valid():
    from pathlib import Path

    from pggbench.check import load_rules

    rules = load_rules(Path(__file__).resolve().parent.parent / "benchmarks" / "paper-fig3.toml")
    assert [r.id for r in rules.model.runs] == ["fig3-easy", "fig3-hard", "fig3-hard-signed"]
    claims = {(rule.task, rule.method) for _, rule in rules.rules()}
    for task in ("hand-egg-spin-z-easy", "hand-egg-spin-z-hard"):
        assert {(task, "ddpg"), (task, "her"), (task, "pgg")} <= claims


@pytest.mark.slow
def test_a_suite_refuses_a_foreign_run_of_its_id_and_writes_nothing(
    tmp_path, tiny_task, monkeypatch
):
    """A runs folder whose run 'a' trains other methods: resuming it never makes the suite's
    cells (the suite waited PENDING for ever, exit 3)."""
    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "runs"
    task = tiny_task()
    made = invoke(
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
        runs,
        "--run-id",
        "a",
        "--quiet",
    )
    assert made.exit_code == 0, made.output
    before = {p: p.read_bytes() for p in sorted((runs / "a").rglob("*")) if p.is_file()}
    suite = tmp_path / "suite.toml"
    write_suite(suite, task, 2)
    result = invoke("suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100)
    assert result.exit_code == 2, result.output
    assert (
        f"{runs / 'a'} is not the suite's run a: it has methods ddpg, the suite's [[runs]] "
        "table asks for her"
    ) in error_line(result)
    assert {p: p.read_bytes() for p in sorted((runs / "a").rglob("*")) if p.is_file()} == before
    assert not (tmp_path / "reports").exists()


@pytest.mark.slow
def test_sigterm_to_a_suite_ends_its_run_as_run_does_and_the_suite_with_143(tmp_path, tiny_task):
    """A suite trains its runs in its own process: SIGTERM (kill, `timeout`, scancel) stops the
    run in training as it stops `run` (its worker stopped, checkpoints kept, the run marked
    interrupted, one message), then the suite, with the run's exit code."""
    suite = tmp_path / "suite.toml"
    write_suite(suite, tiny_task(epochs=12, cycles=4), 12)
    runs = tmp_path / "runs"
    process = start(
        "suite", suite, "--runs-dir", runs, "--quiet", "--reps", 100, "--workers", 1, cwd=tmp_path
    )
    cell = runs / "a" / "tiny" / "her" / "seed_0"
    try:
        wait_for_rows(cell / "metrics.csv", 1, process)
        os.kill(process.pid, signal.SIGTERM)
        output, _ = process.communicate(timeout=120)
        left = leftovers(process.pid)  # the suite has exited: its worker must be gone
    finally:
        for pid in session_members(process.pid):
            os.kill(pid, signal.SIGKILL)
    assert process.returncode == 143, output
    assert left == {} and "Traceback" not in output
    assert "terminated (SIGTERM): finished cells and checkpoints are kept; resume with" in output
    assert "run a ended with exit code 143; run" in output, output
    [row] = json.loads((runs / "a" / "run.json").read_text())["cells"]
    assert row["status"] == "interrupted" and (cell / "checkpoint.pt").is_file()
    assert not (tmp_path / "reports").exists()


ADAPTIVE = """
task = "tiny"

[adaptive]
alpha = 0.1
stage_size = 2
stages = 2
permutations = 200

[[runs]]
id = "a"
task = "{task}"
methods = "ddpg,her,pgg"
seeds = 4
preset = "quick"

# every DDPG seed succeeds in no evaluation episode on this tiny budget: a zero-width interval,
# decided at stage 1, so DDPG, read by no other rule, gets no second stage
[[absolute]]
name = "DDPG never succeeds"
method = "ddpg"
metric = "success_rate"
statistic = "mean"
where = 2
max = 0.5

# two methods alike at 2 epochs: undecided after both stages, so both get the second stage
[[relative]]
name = "PGG beats HER"
method = "pgg"
beats = "her"
metric = "final_distance"
statistic = "mean"
where = 2
margin = 0
{extra}"""


@pytest.mark.parametrize(
    "extra, flags, expected",
    [
        ("", ["--alpha", "1.5"], "alpha must be a number strictly between 0 and 1 (got 1.5)"),
        ("", ["--stage-size", "1"], "stage size must be a whole number, 2 or more (got 1)"),
        ("", ["--stages", "0"], "number of stages must be a whole number, 1 or more (got 0)"),
        ("", ["--stages", "2", "--no-adaptive"], "--stages: for --adaptive only"),
        (
            '\n[[absolute]]\nmethod = "her"\nmetric = "final_distance"\nstatistic = "median"\n'
            "where = 2\nmax = 1\n",
            [],
            "statistic",
        ),
    ],
)
def test_an_adaptive_suite_refuses_a_bad_design_or_rule_and_writes_nothing(
    tmp_path, tiny_task, extra, flags, expected
):
    suite = tmp_path / "suite.toml"
    suite.write_text(ADAPTIVE.format(task=tiny_task(), extra=extra))
    adaptive = [] if "--no-adaptive" in flags else ["--adaptive"]
    flags = [f for f in flags if f != "--no-adaptive"]
    result = invoke("suite", suite, *adaptive, *flags, "--runs-dir", tmp_path / "runs")
    assert result.exit_code == 2, result.output
    assert expected in error_line(result)
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_an_adaptive_suite_gives_seeds_only_to_the_pairs_an_undecided_rule_reads(
    tmp_path, tiny_task, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    suite = tmp_path / "suite.toml"
    suite.write_text(ADAPTIVE.format(task=tiny_task(epochs=2, cycles=1), extra=""))
    runs = tmp_path / "runs"
    args = ["suite", suite, "--adaptive", "--runs-dir", runs, "--quiet", "--reps", 100]
    result = invoke(*args)
    assert result.exit_code == 1, result.output  # one rule undecided after the last stage
    record = json.loads((runs / "a" / "run.json").read_text())
    seeds = {
        m: sorted(c["seed"] for c in record["cells"] if c["method"] == m)
        for m in record["config"]["methods"]
    }
    assert seeds == {"ddpg": [0, 1], "her": [0, 1, 2, 3], "pgg": [0, 1, 2, 3]}
    assert all(c["status"] == "done" for c in record["cells"])
    grown = ["--method-seeds", "tiny/her=4", "--method-seeds", "tiny/pgg=4"]
    stage_2 = ["--resume", str(runs / "a"), *grown, "--yes", "--quiet"]
    assert record["segments"][-1]["command"] == RUN_COMMAND + stage_2  # pggbench run can redo it
    out = " ".join(result.output.split())
    assert "tiny: 4 cells (her, pgg x seeds 2,3)" in out  # the plan names the grown ones only
    assert "1 of 2 rules decided (0 fail), 1 undecided" in out
    assert "decided at stage 1 of 2" in out and "undecided at stage 2 of 2" in out
    # the report shows the same verdicts, a row a rule, with the seeds each rule read
    page = (tmp_path / "reports" / "suite" / "report.md").read_text()
    assert "## Adaptive seeding" in page and "| DDPG never succeeds | holds | 1 of 2 | 2 |" in page
    table = pd.read_csv(tmp_path / "reports" / "suite" / "adaptive.csv")
    assert table["verdict"].tolist() == ["holds", "undecided"]
    assert table["seeds a method"].tolist() == [2, 4]
    # run again: the verdicts are a function of the seeds on disk, nothing more is trained
    again = invoke(*args)
    assert again.exit_code == 1 and "nothing to resume" in again.output
    assert json.loads((runs / "a" / "run.json").read_text())["cells"] == record["cells"]


def test_a_suite_checked_before_all_its_runs_are_made_leaves_their_rules_pending(tmp_path):
    """Figure 3 on the authors' tasks trained in parts: `--check-only` with the Easy run
    made (its committed cells) and the Hard run not yet judges what it can; every rule on the
    Hard task waits for its 5 seeds of each method (a run not made has all its cells pending).
    With no run of the suite made, the first missing one is named."""
    import shutil

    from pggbench import check

    repo = Path(__file__).resolve().parent.parent
    suite = repo / "benchmarks" / "authors-fig3.toml"
    runs = tmp_path / "runs"
    missing = invoke("suite", suite, "--runs-dir", runs, "--check-only", "--reps", 100)
    assert missing.exit_code == 2
    assert f"no run '{runs / 'authors-easy'}'" in error_line(missing)
    shutil.copytree(
        repo / "benchmarks" / "results" / "authors-fig3" / "authors-easy", runs / "authors-easy"
    )
    rules = check.load_rules(suite)
    checked = check.run_check(
        suite, [str(runs / "authors-easy")], runs, reps=100, plan=rules.model.runs
    )
    hard = [r for r in checked.results if r.task == "hand-egg-rotate-fixed-hard"]
    assert len(hard) == 5 and {r.status for r in hard} == {"PENDING"}
    for r in hard:
        assert r.detail.startswith("run authors-hard is not finished: waits for 5 "), r.detail
    out = tmp_path / "report"
    result = invoke("suite", suite, "--runs-dir", runs, "--check-only", "--reps", 100, "--out", out)
    assert result.exit_code in (1, 3), result.output  # pending rules; a failed claim is 1
    assert (out / "report.md").is_file()
