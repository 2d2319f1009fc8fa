"""`pggbench check` on synthetic run directories written here with known numbers.

Every expected value is computed in this file from the numbers it writes (plain Python and
numpy, see per_seed and statistic below), never by pggbench's own functions.
"""

import json
import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from helpers import error_line, trained
from typer.testing import CliRunner

from pggbench import check, stats
from pggbench.cli import app

THRESHOLD = 0.1
REPO = Path(__file__).resolve().parent.parent
# four seeds, four epochs each. her seed 3 never gets below 0.1; pgg seed 2 dips below it at
# epoch 1 and comes back (the first epoch counts); ddpg never learns
DDPG = {
    0: [0.5, 0.45, 0.4, 0.4],
    1: [0.6, 0.5, 0.5, 0.45],
    2: [0.7, 0.6, 0.55, 0.5],
    3: [0.5, 0.5, 0.5, 0.5],
}
HER = {
    0: [0.5, 0.3, 0.08, 0.05],
    1: [0.6, 0.4, 0.2, 0.09],
    2: [0.4, 0.09, 0.12, 0.07],
    3: [0.5, 0.4, 0.3, 0.2],
}
PGG = {
    0: [0.3, 0.08, 0.05, 0.04],
    1: [0.2, 0.15, 0.06, 0.03],
    2: [0.09, 0.2, 0.1, 0.02],
    3: [0.3, 0.2, 0.09, 0.06],
}
LABELS = {"ddpg": "DDPG", "her": "DDPG+HER", "pgg": "DDPG+HER+PGG"}


# -- synthetic runs and the expected numbers ------------------------------------------------------


def write_run(
    root: Path,
    run_id: str,
    series: dict,
    threshold: float = THRESHOLD,
    task: str = "reach",
    statuses: dict | None = None,
    epochs: int | None = None,
) -> Path:
    """A run directory by the contract (runs/README.md): series maps method -> {seed: distances};
    epochs: the task's budget in run.json's config, where given."""
    run_dir = root / run_id
    run_dir.mkdir(parents=True)
    cells = []
    for method, seeds in series.items():
        for seed, distances in seeds.items():
            folder = f"{task}/{method}/seed_{seed}"
            (run_dir / folder).mkdir(parents=True)
            (run_dir / folder / "config.json").write_text(
                json.dumps(
                    {
                        "task": task,
                        "method": method,
                        "seed": seed,
                        "method_label": LABELS[method],
                        "task_spec": {
                            "name": task,
                            "goal": {
                                "kind": "position",
                                "distance": "euclidean",
                                "threshold": threshold,
                            },
                        },
                    }
                )
            )
            rows = ["epoch,env_steps,final_distance,success_rate"]
            rows += [
                f"{e},{e * 100},{d},{float(d < threshold)}"
                for e, d in enumerate(distances, start=1)
            ]
            (run_dir / folder / "metrics.csv").write_text("\n".join(rows) + "\n")
            status = (statuses or {}).get((method, seed), "done")
            cells.append(
                {"task": task, "method": method, "seed": seed, "status": status, "folder": folder}
            )
    (run_dir / "run.json").write_text(
        json.dumps(
            {
                "format": 1,
                "id": run_id,
                "created": "2026-01-01T00:00:00+00:00",
                "config": {
                    "preset": "quick",
                    "methods": list(series),
                    "method_labels": {m: LABELS[m] for m in series},
                    **({"tasks": {task: {"epochs": epochs}}} if epochs else {}),
                },
                "cells": cells,
            }
        )
    )
    return run_dir


def per_seed(
    data: dict, metric: str, epoch: int | None = None, threshold: float = THRESHOLD
) -> np.ndarray:
    """The metric per seed at epoch (None: the last), over the seeds that reached it."""
    values = []
    for distances in data.values():
        e = len(distances) if epoch is None else epoch
        if len(distances) < e:
            continue
        curve = distances[:e]
        if metric == "final_distance":
            values.append(curve[-1])
        elif metric == "success_rate":
            values.append(1.0 if curve[-1] < threshold else 0.0)
        elif metric == "epochs_to_learned":
            values.append(next((i + 1 for i, d in enumerate(curve) if d < threshold), math.inf))
        else:  # auc: the mean distance over epochs 1..e
            values.append(sum(curve) / len(curve))
    return np.array(values, float)


def statistic(values: np.ndarray, name: str) -> float:
    if name == "iqm":  # cut floor(n/4) off each end
        ordered, cut = np.sort(values), len(values) // 4
        return float(ordered[cut : len(ordered) - cut].mean())
    return float({"mean": np.mean, "median": np.median, "max": np.max, "min": np.min}[name](values))


def invoke(*args):
    return CliRunner().invoke(app, ["check", *map(str, args)])


def rules_file(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def check_json(
    run_dir: Path, rules: Path, *args, reps: int = 2000, allowed=(0, 1)
) -> tuple[int, dict]:
    result = invoke(run_dir, "--rules", rules, "--json", "--reps", reps, *args)
    assert result.exit_code in allowed, result.output
    return result.exit_code, json.loads(result.stdout)


@pytest.fixture
def run_dir(tmp_path):
    return write_run(tmp_path / "runs", "main", {"ddpg": DDPG, "her": HER, "pgg": PGG})


# -- absolute rules -------------------------------------------------------------------------------

CASES = [
    (method, metric, stat, where)
    for method in ("her", "pgg")
    for metric in ("final_distance", "success_rate", "epochs_to_learned", "auc")
    for stat in ("mean", "median", "max", "min", "iqm")
    for where in ("last", 2)
]


@pytest.mark.slow
def test_absolute_rules_observe_the_statistic_and_judge_max_and_min(tmp_path, run_dir):
    data = {"her": HER, "pgg": PGG}
    expected = [
        statistic(per_seed(data[m], metric, None if where == "last" else where), s)
        for m, metric, s, where in CASES
    ]
    text = []
    for (method, metric, stat, where), value in zip(CASES, expected):
        where_text = '"last"' if where == "last" else where
        head = (
            f'[[absolute]]\ntask = "reach"\nmethod = "{method}"\nmetric = "{metric}"\n'
            f'statistic = "{stat}"\nwhere = {where_text}\n'
        )
        if math.isinf(value):
            text += [head + "max = 1000\n", head + "min = 1000\n"]  # never learned: fails a max
        else:
            text += [
                head + f"max = {value + 1e-9!r}\n",  # just above: pass
                head + f"max = {value - 1e-3!r}\n",  # just below: fail
                head + f"min = {value - 1e-9!r}\n",  # pass
                head + f"min = {value + 1e-3!r}\n",
            ]  # fail
    code, out = check_json(run_dir, rules_file(tmp_path / "rules.toml", "\n".join(text)))
    assert code == 1
    results = iter(out["results"])
    for (method, metric, stat, where), value in zip(CASES, expected):
        outcomes = ["FAIL", "PASS"] if math.isinf(value) else ["PASS", "FAIL", "PASS", "FAIL"]
        for outcome in outcomes:
            r = next(results)
            assert (r["method"], r["metric"], r["statistic"]) == (method, metric, stat)
            assert r["epoch"] == (4 if where == "last" else 2)
            assert r["status"] == outcome, r
            if math.isinf(value):
                assert r["observed"] == "inf"  # strict JSON: an infinity as a string
            else:
                assert r["observed"] == pytest.approx(value)
                low, high = (float(r[k]) for k in ("ci_low", "ci_high"))  # "inf" allowed
                assert low - 1e-12 <= r["observed"] <= high + 1e-12
    assert next(results, None) is None


def test_some_numbers_by_hand(tmp_path, run_dir):
    # her at epoch 4: 0.05, 0.09, 0.07, 0.2; first below 0.1 at epochs 3, 4, 2, never
    rules = rules_file(
        tmp_path / "r.toml",
        """
[[absolute]]
task = "reach"
method = "her"
statistic = "median"
max = 0.08
[[absolute]]
task = "reach"
method = "her"
metric = "epochs_to_learned"
statistic = "median"
max = 3.5
[[absolute]]
task = "reach"
method = "her"
statistic = "iqm"
max = 0.08
""",
    )
    code, out = check_json(run_dir, rules)
    assert code == 0
    median, epochs, iqm = out["results"]
    assert median["observed"] == pytest.approx(0.08) and median["n"] == 4
    assert epochs["observed"] == 3.5  # median of 2, 3, 4 and never
    assert iqm["observed"] == pytest.approx(0.08)  # mean of 0.07 and 0.09
    assert median["bound"] == "<= 0.08" and median["status"] == "PASS"


def test_the_interval_of_three_equal_seeds_is_a_point_and_of_two_values_their_range(tmp_path):
    run = write_run(
        tmp_path / "runs",
        "flat",
        {
            "her": {0: [0.3, 0.05], 1: [0.3, 0.05], 2: [0.3, 0.05]},
            "pgg": {0: [0.3, 0.02], 1: [0.3, 0.06], 2: [0.3, 0.04]},
        },
    )
    rules = rules_file(
        tmp_path / "r.toml",
        '[[absolute]]\ntask = "reach"\nmethod = "her"\n'
        'max = 0.1\n[[absolute]]\ntask = "reach"\nmethod = "pgg"\nmax = 0.1\n',
    )
    _, out = check_json(run, rules)
    flat, spread = out["results"]
    assert (flat["ci_low"], flat["ci_high"]) == pytest.approx((0.05, 0.05))
    # of 27 equally likely resamples of 3 seeds, 1 is all 0.02 and 1 all 0.06 (3.7% each, more
    # than the 2.5% in each tail): the 95% interval of the mean is the smallest and largest seed
    assert (spread["ci_low"], spread["ci_high"]) == pytest.approx((0.02, 0.06))


def test_epoch_n_uses_the_seeds_that_reached_it_and_says_so(tmp_path):
    her = {0: [0.3, 0.05, 0.04], 1: [0.3, 0.07, 0.05], 2: [0.3, 0.09]}  # seed 2 stopped
    run = write_run(tmp_path / "runs", "partial", {"her": her}, statuses={("her", 2): "failed"})
    rules = rules_file(
        tmp_path / "r.toml",
        '[[absolute]]\ntask = "reach"\nmethod = "her"\n'
        'max = 0.1\n[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 0.1\n'
        "where = 2\n",
    )
    _, out = check_json(run, rules)
    last, second = out["results"]
    assert (last["epoch"], last["n"]) == (3, 2)
    assert last["observed"] == pytest.approx(0.045)
    assert "only 2 of 3 her cells reached epoch 3" in last["detail"]
    assert (second["epoch"], second["n"]) == (2, 3)
    assert second["observed"] == pytest.approx(np.mean([0.05, 0.07, 0.09]))


def test_a_run_still_training_judges_what_it_can_and_leaves_the_rest_pending(tmp_path):
    """her is done; pgg seed 3 is running at epoch 2 of 4 and seed 2 has not started. A rule on
    her alone is judged; one on pgg's last epoch, or comparing with pgg, waits for both; one at
    epoch 1 waits for seed 2 only."""
    pgg = {0: PGG[0], 1: PGG[1], 2: [], 3: PGG[3][:2]}
    run = write_run(
        tmp_path / "runs",
        "live",
        {"her": HER, "pgg": pgg},
        statuses={("pgg", 2): "pending", ("pgg", 3): "running"},
    )
    (run / "reach/pgg/seed_2/metrics.csv").unlink()  # a pending cell has written nothing yet
    rules = rules_file(
        tmp_path / "r.toml",
        PASSING
        + """
[[absolute]]
task = "reach"
method = "pgg"
max = 0.2
name = "pgg learns"

[[relative]]
task = "reach"
method = "pgg"
beats = "her"
metric = "auc"

[[absolute]]
task = "reach"
method = "pgg"
max = 0.5
where = 1
""",
    )
    with trained(run):  # a live `pggbench run` holds the lock
        result = invoke(run, "--rules", rules, "--json", "--reps", 200)
        assert result.exit_code == 3, result.output
        out = json.loads(result.stdout)
        assert [r["status"] for r in out["results"]] == ["PASS", "PENDING", "PENDING", "PENDING"]
        assert out["counts"] == {"pass": 1, "fail": 0, "skip": 0, "pending": 3}
        assert out["passed"] is False and out["complete"] is False
        detail = {r["id"]: r["detail"] for r in out["results"]}
        waits = "run live is not finished: waits for 2 pgg cells (1 running, 1 pending) to finish"
        assert detail["absolute #2"] == detail["relative #1"] == waits
        # at epoch 1 only the cell that has not started holds the rule up
        assert detail["absolute #3"] == (
            "run live is not finished: waits for 1 pgg cell (1 pending) to reach epoch 1"
        )
        table = invoke(run, "--rules", rules, "--reps", 200)
        assert table.exit_code == 3
        assert "1 of 4 rules pass, 3 PENDING (the run is not finished)" in table.stdout
        # a failing rule beside pending ones: exit 1
        failing = rules_file(
            tmp_path / "f.toml",
            FAILING.replace('"ddpg"', '"her"').replace("0.2", "0.01")
            + '[[absolute]]\ntask = "reach"\nmethod = "pgg"\nmax = 0.2\n',
        )
        assert invoke(run, "--rules", failing, "--reps", 200).exit_code == 1
    # the process gone (killed, a reboot), its running and pending cells are interrupted
    _, out = check_json(run, rules, allowed=(3,))
    assert out["results"][1]["detail"] == (
        "run live is not finished: waits for 2 pgg cells (2 interrupted) to finish"
    )
    # once the cells have finished, the same rule is judged on the seeds that got there
    record = json.loads((run / "run.json").read_text())
    for cell in record["cells"]:
        cell["status"] = "done" if cell["seed"] != 2 or cell["method"] != "pgg" else "failed"
    (run / "run.json").write_text(json.dumps(record))
    _, out = check_json(run, rules)
    assert [r["status"] for r in out["results"]][:2] == ["PASS", "PASS"]
    assert out["results"][1]["n"] == 2  # seeds 0 and 1 reached epoch 4; seed 3 stopped at 2
    assert out["results"][1]["observed"] == pytest.approx(
        statistic(per_seed({0: PGG[0], 1: PGG[1], 3: PGG[3][:2]}, "final_distance", 4), "mean")
    )


def _live_run(tmp_path, epochs=None):
    """her done; pgg seed 3 running at epoch 2, seed 2 interrupted with nothing written."""
    pgg = {0: PGG[0], 1: PGG[1], 2: [], 3: PGG[3][:2]}
    run = write_run(
        tmp_path / "runs",
        "live",
        {"her": HER, "pgg": pgg},
        epochs=epochs,
        statuses={("pgg", 2): "interrupted", ("pgg", 3): "running"},
    )
    (run / "reach/pgg/seed_2/metrics.csv").unlink()
    return run


PGG_LEARNS = '[[absolute]]\ntask = "reach"\nmethod = "pgg"\nmax = 0.2\nname = "pgg learns"\n'


def test_partial_judges_an_unfinished_run_on_what_it_has(tmp_path):
    run = _live_run(tmp_path)
    rules = rules_file(tmp_path / "r.toml", PGG_LEARNS)
    result = invoke(run, "--rules", rules, "--json", "--reps", 200)
    assert result.exit_code == 3
    assert "2 pgg cells (2 interrupted) to finish" in result.stdout  # no process trains it
    code, out = check_json(run, rules, "--partial")
    assert code == 0 and out["complete"] is True
    (judged,) = out["results"]
    assert (judged["status"], judged["epoch"], judged["n"]) == ("PASS", 4, 2)
    assert judged["observed"] == pytest.approx(np.mean([PGG[0][-1], PGG[1][-1]]))
    assert "only 2 of 4 pgg cells reached epoch 4" in judged["detail"]


def test_an_epoch_beyond_the_budget_is_bad_input_at_once_and_a_baseline_is_taken_as_it_is(tmp_path):
    run = _live_run(tmp_path, epochs=4)
    far = rules_file(tmp_path / "far.toml", PGG_LEARNS + "where = 5\n")
    result = invoke(run, "--rules", far)
    assert result.exit_code == 2  # not PENDING: the run trains pgg for 4 epochs, never 5
    assert error_line(result).endswith(
        "asks for epoch 5, but pgg in task reach of run live "
        "reached epoch 4 at most, and it trains for 4"
    )
    # a baseline still training is compared as it stands: rules wait for the checked run only
    current = write_run(tmp_path / "runs", "current", {"pgg": PGG})
    rules = rules_file(
        tmp_path / "b.toml", '[[baseline]]\ntask = "reach"\nmethod = "pgg"\ntolerance = 0.05\n'
    )
    code, out = check_json(current, rules, "--baseline", run)
    assert out["results"][0]["status"] == "PASS" and out["complete"] is True


def test_a_suite_plan_holds_the_cells_to_its_budget(tmp_path):
    """Raising a suite's epochs or seeds leaves its rules waiting for the cells it would extend
    or start, instead of judging the run on its old budget."""
    run = write_run(tmp_path / "runs", "grid", {"her": HER, "pgg": PGG})  # 4 seeds x 4 epochs
    rules = rules_file(tmp_path / "r.toml", PASSING + PGG_LEARNS)

    def plan(**budget):
        return [check.SuiteRun(id="grid", task="reach", methods="her,pgg", **budget)]

    same = check.run_check(
        rules, str(run), tmp_path / "runs", reps=200, plan=plan(seeds=4, epochs=4)
    )
    assert [r.status for r in same.results] == ["PASS", "PASS"]
    longer = check.run_check(
        rules, str(run), tmp_path / "runs", reps=200, plan=plan(seeds=4, epochs=6)
    )
    assert [r.status for r in longer.results] == ["PENDING", "PENDING"]
    assert longer.results[0].detail == (
        "run grid is not finished: waits for 4 her cells (4 pending) to finish"
    )
    more = check.run_check(rules, str(run), tmp_path / "runs", reps=200, plan=plan(seeds=6))
    assert more.results[1].detail == (
        "run grid is not finished: waits for 2 pgg cells (2 pending) to finish"
    )
    xml = ET.fromstring(check.junit_xml(more))  # pending rules are skipped testcases
    assert xml.find("testsuite").get("skipped") == "2"


# -- relative rules -------------------------------------------------------------------------------


def test_relative_rules_are_direction_aware(tmp_path, run_dir):
    final = {m: per_seed(d, "final_distance") for m, d in (("ddpg", DDPG), ("her", HER))}
    success = {m: per_seed(d, "success_rate") for m, d in (("ddpg", DDPG), ("her", HER))}
    epochs = {m: per_seed(d, "epochs_to_learned") for m, d in (("her", HER), ("pgg", PGG))}
    gap_distance = final["ddpg"].mean() - final["her"].mean()  # lower is better: B - A
    gap_success = success["her"].mean() - success["ddpg"].mean()  # higher is better: A - B
    gap_epochs = np.median(epochs["her"]) - np.median(epochs["pgg"])  # 3.5 - 2.5
    assert gap_epochs == 1.0

    def rule(a, b, metric, margin, stat="mean"):
        return (
            f'[[relative]]\ntask = "reach"\nmethod = "{a}"\nbeats = "{b}"\n'
            f'metric = "{metric}"\nstatistic = "{stat}"\nmargin = {float(margin)!r}\n'
        )

    text = "\n".join(
        [
            rule("her", "ddpg", "final_distance", gap_distance - 1e-9),  # PASS
            rule("her", "ddpg", "final_distance", gap_distance + 1e-3),  # FAIL: margin too big
            rule("ddpg", "her", "final_distance", 0.0),  # FAIL: ddpg is worse
            rule("her", "ddpg", "success_rate", gap_success - 1e-9),  # PASS: higher is better
            rule("ddpg", "her", "success_rate", 0.0),  # FAIL
            rule("pgg", "her", "epochs_to_learned", 1, "median"),  # PASS: 2.5 against 3.5
            rule("pgg", "her", "epochs_to_learned", 1.5, "median"),  # FAIL
            rule("pgg", "ddpg", "epochs_to_learned", 10, "median"),  # PASS: ddpg never learns
            rule("her", "ddpg", "epochs_to_learned", 0, "max"),  # FAIL: both never
        ]
    )
    code, out = check_json(run_dir, rules_file(tmp_path / "r.toml", text))
    assert code == 1
    statuses = [r["status"] for r in out["results"]]
    assert statuses == ["PASS", "FAIL", "FAIL", "PASS", "FAIL", "PASS", "FAIL", "PASS", "FAIL"]
    observed = [r["observed"] for r in out["results"]]
    assert observed[0] == pytest.approx(gap_distance)
    assert observed[2] == pytest.approx(-gap_distance)
    assert observed[3] == pytest.approx(gap_success)
    assert observed[5] == pytest.approx(1.0)
    assert observed[7] == "inf" and observed[8] is None  # inf - inf: no difference, fails
    first = out["results"][0]
    assert first["ci_low"] <= first["observed"] <= first["ci_high"]


def test_a_statistic_registered_in_stats_is_a_rules_and_its_own_direction_counts(
    tmp_path, run_dir, registered
):
    """A spread registered with lower_is_better: less spread is better even of a success rate,
    whose mean is better higher. Nothing but the registration makes it a rule's statistic."""

    @registered("spread", lower_is_better=True)
    def spread(values):
        return np.std(values, axis=-1)

    # at epoch 4 every pgg seed is below 0.1 (success 1, 1, 1, 1), her seed 3 is not
    success = {m: per_seed(d, "success_rate") for m, d in (("her", HER), ("pgg", PGG))}
    assert list(success["her"]) == [1, 1, 1, 0] and list(success["pgg"]) == [1, 1, 1, 1]
    gap = math.sqrt(0.75 * 0.25) - 0.0  # her's spread (ddof 0) minus pgg's
    final_her = per_seed(HER, "final_distance")
    text = "\n".join(
        f'[[{kind}]]\ntask = "reach"\nmethod = "{a}"\n{extra}\nstatistic = "spread"\n'
        for kind, a, extra in [
            ("absolute", "her", f"max = {float(np.std(final_her)) + 1e-9!r}"),  # PASS
            ("relative", "pgg", 'beats = "her"\nmetric = "success_rate"'),  # PASS
            ("relative", "her", 'beats = "pgg"\nmetric = "success_rate"'),  # FAIL
        ]
    )
    code, out = check_json(run_dir, rules_file(tmp_path / "r.toml", text))
    assert code == 1
    absolute, better, worse = out["results"]
    assert [r["status"] for r in out["results"]] == ["PASS", "PASS", "FAIL"]
    assert [r["statistic"] for r in out["results"]] == ["spread"] * 3
    assert absolute["observed"] == pytest.approx(np.std(final_her))
    assert better["observed"] == pytest.approx(gap)
    assert better["bound"] == "her - pgg >= 0"  # lower is better: B - A
    assert worse["observed"] == pytest.approx(-gap)
    # and the one line of a name not registered lists it with the others
    bad = rules_file(
        tmp_path / "bad.toml",
        '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\nstatistic = "sd"\n',
    )
    result = invoke(run_dir, "--rules", bad)
    assert result.exit_code == 2
    assert error_line(result).endswith(
        "[[absolute]] #1, field 'statistic': Input should be 'mean', 'median', 'max', 'min', "
        "'iqm' or 'spread'"
    )


def test_a_significant_claim_needs_the_bootstrap_interval_of_the_difference_above_zero(tmp_path):
    """Two runs whose means differ the same way: with seeds far apart the 95% interval of the
    difference excludes 0 and the claim passes; with seeds that overlap it does not."""
    apart = {
        "her": {s: [0.5 + 0.01 * s] for s in range(5)},
        "pgg": {s: [0.1 + 0.01 * s] for s in range(5)},
    }
    mixed = {
        "her": {0: [0.9], 1: [0.1], 2: [0.5], 3: [0.2], 4: [0.8]},
        "pgg": {0: [0.8], 1: [0.05], 2: [0.4], 3: [0.1], 4: [0.6]},
    }
    rule = '[[relative]]\ntask = "reach"\nmethod = "pgg"\nbeats = "her"\nsignificant = true\n'
    rules = rules_file(tmp_path / "r.toml", rule)
    for name, series, status in (("apart", apart, "PASS"), ("mixed", mixed, "FAIL")):
        run = write_run(tmp_path / "runs", name, series)
        code, out = check_json(run, rules)
        result = out["results"][0]
        gap = np.mean([v[-1] for v in series["her"].values()]) - np.mean(
            [v[-1] for v in series["pgg"].values()]
        )
        assert result["observed"] == pytest.approx(gap) and gap > 0
        assert result["status"] == status and (result["ci_low"] > 0) == (status == "PASS")
        assert "its 95% CI above 0" in result["bound"]


def test_a_pinned_setting_refuses_a_run_trained_with_another_value(tmp_path, run_dir):
    def train_with(cell: Path, settings: dict | None) -> None:
        data = {k: v for k, v in json.loads(cell.read_text()).items() if k != "config"}
        cell.write_text(json.dumps({**data, **({"config": settings} if settings else {})}))

    cells = sorted(run_dir.glob("reach/*/seed_*/config.json"))
    for cell in cells:
        train_with(cell, {"pgg_exclude_drops": False})
    pinned = rules_file(
        tmp_path / "r.toml",
        "[pin]\npgg_exclude_drops = false\n"
        '[[absolute]]\ntask = "reach"\nmethod = "pgg"\nmax = 1.0\n',
    )
    assert invoke(run_dir, "--rules", pinned).exit_code == 0
    odd = run_dir / "reach" / "pgg" / "seed_2" / "config.json"
    train_with(odd, {"pgg_exclude_drops": True})
    result = invoke(run_dir, "--rules", pinned)
    assert result.exit_code == 2
    line = error_line(result)
    assert "reach pgg seed 2 was trained with pgg_exclude_drops = True" in line
    assert "pins pgg_exclude_drops = False" in line
    # a cell whose config.json predates the setting had its default (True): refused too
    train_with(odd, None)
    assert "pgg seed 2 was trained with pgg_exclude_drops = True" in error_line(
        invoke(run_dir, "--rules", pinned)
    )


def test_a_pinned_method_setting_refuses_that_methods_cells_trained_with_another(tmp_path, run_dir):
    """[pin.method.pgg] judges the pgg cells' own settings (config.json method_settings), and
    only theirs; a cell whose config.json predates them had the default."""

    def train_with(cell: Path, own: dict | None) -> None:
        data = {k: v for k, v in json.loads(cell.read_text()).items() if k != "method_settings"}
        cell.write_text(
            json.dumps({**data, **({"method_settings": own} if own is not None else {})})
        )

    for cell in sorted(run_dir.glob("reach/*/seed_*/config.json")):
        train_with(cell, {"distance": "normalized", "exclude_drops": True})
    her = sorted(run_dir.glob("reach/her/seed_*/config.json"))
    assert her  # their settings, whatever they are, are not pgg's
    train_with(her[0], {})
    pinned = rules_file(
        tmp_path / "r.toml",
        '[pin.method.pgg]\ndistance = "normalized"\n'
        '[[absolute]]\ntask = "reach"\nmethod = "pgg"\nmax = 1.0\n',
    )
    assert invoke(run_dir, "--rules", pinned).exit_code == 0
    odd = run_dir / "reach" / "pgg" / "seed_1" / "config.json"
    train_with(odd, None)  # the default: task
    result = invoke(run_dir, "--rules", pinned)
    assert result.exit_code == 2
    assert (
        "reach pgg seed 1 was trained with method.pgg.distance = 'task', but rules file "
        f"{pinned} pins method.pgg.distance = 'normalized'" in error_line(result)
    )
    # a cell that has not started (or a partial run committed without its unfinished cells'
    # files) has no config.json and trained nothing: nothing to pin, its rules wait for it
    train_with(odd, {"distance": "normalized"})
    record = json.loads((run_dir / "run.json").read_text())
    for cell in record["cells"]:
        if (cell["method"], cell["seed"]) == ("pgg", 2):
            cell["status"] = "running"
            shutil.rmtree(run_dir / cell["folder"])
    (run_dir / "run.json").write_text(json.dumps(record))
    assert invoke(run_dir, "--rules", pinned).exit_code == 3
    typo = rules_file(tmp_path / "t.toml", pinned.read_text().replace("distance =", "dist ="))
    assert (
        "pin.method.pgg.dist: unknown setting of pgg; valid: distance, exclude_drops"
        in error_line(invoke(run_dir, "--rules", typo))
    )


# -- baseline rules -------------------------------------------------------------------------------

BASE_HER = {0: [0.3, 0.05], 1: [0.3, 0.07], 2: [0.3, 0.09]}  # mean 0.07, 95% CI [0.05, 0.09]


@pytest.mark.parametrize(
    "current, rule, status",
    [
        (0.10, "tolerance = 0.05", "PASS"),  # worse by 0.03
        (0.10, "tolerance = 0.02", "FAIL"),
        (0.08, 'interval = "worse"', "PASS"),  # inside [0.05, 0.09]
        (0.10, 'interval = "worse"', "FAIL"),  # above it
        (0.04, 'interval = "worse"', "PASS"),  # better than the interval
        (0.04, 'interval = "outside"', "FAIL"),  # ... but outside it
        (0.06, 'interval = "outside"', "PASS"),
    ],
)
def test_baseline_final_distance_both_ways(tmp_path, current, rule, status):
    runs = tmp_path / "runs"
    write_run(runs, "base", {"her": BASE_HER})
    run = write_run(runs, "new", {"her": {s: [0.3, current] for s in range(3)}})
    rules = rules_file(
        tmp_path / "r.toml", f'[[baseline]]\ntask = "reach"\nmethod = "her"\n{rule}\n'
    )
    code, out = check_json(run, rules, "--baseline", "base", "--runs-dir", runs)
    (r,) = out["results"]
    assert (r["status"], code) == (status, 0 if status == "PASS" else 1)
    assert r["observed"] == pytest.approx(current)
    assert out["baseline"] == "base"
    if "tolerance = 0.05" in rule:
        assert r["bound"] == "<= 0.1200 (baseline + 0.05)"  # 0.07 + 0.05
    if rule == 'interval = "worse"':
        assert r["bound"] == "<= 0.0900 (baseline's 95% CI high)"


def test_baseline_success_rate_is_higher_is_better(tmp_path):
    runs = tmp_path / "runs"
    write_run(runs, "base", {"her": BASE_HER})  # every seed ends below 0.1: success 1
    run = write_run(runs, "new", {"her": {0: [0.3, 0.05], 1: [0.3, 0.05], 2: [0.3, 0.2]}})
    head = '[[baseline]]\ntask = "reach"\nmethod = "her"\nmetric = "success_rate"\n'
    rules = rules_file(
        tmp_path / "r.toml", head + "tolerance = 0.5\n\n" + head + "tolerance = 0.2\n"
    )
    code, out = check_json(run, rules, "--baseline", runs / "base")
    assert code == 1
    assert [r["status"] for r in out["results"]] == ["PASS", "FAIL"]  # worse by 1/3
    assert out["results"][0]["observed"] == pytest.approx(2 / 3)


# -- exit codes, table, JUnit --------------------------------------------------------------------

PASSING = '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 0.2\nname = "her learns"\n'
FAILING = '[[absolute]]\ntask = "reach"\nmethod = "ddpg"\nmax = 0.2\nname = "ddpg learns"\n'


def test_exit_codes_and_the_table(tmp_path, run_dir):
    ok = invoke(run_dir, "--rules", rules_file(tmp_path / "ok.toml", PASSING), "--reps", 200)
    assert ok.exit_code == 0, ok.output
    assert "her learns" in ok.stdout and "PASS" in ok.stdout and "1 of 1 rules pass" in ok.stdout
    # her at epoch 4: mean of 0.05, 0.09, 0.07, 0.2
    assert "0.1025" in ok.stdout and "<= 0.2" in ok.stdout
    bad = invoke(
        run_dir, "--rules", rules_file(tmp_path / "bad.toml", PASSING + FAILING), "--reps", 200
    )
    assert bad.exit_code == 1
    assert "FAIL" in bad.stdout and "1 of 2 rules pass, 1 FAIL (absolute #2)" in bad.stdout
    missing = invoke(tmp_path / "nowhere", "--rules", tmp_path / "ok.toml")
    assert missing.exit_code == 2 and "no run" in error_line(missing)


def test_junit_has_one_testcase_per_rule_and_a_failure_per_broken_one(tmp_path, run_dir):
    optional = '[[absolute]]\ntask = "reach"\nmethod = "pgg-noher"\nmax = 1\noptional = true\n'
    rules = rules_file(tmp_path / "r.toml", PASSING + FAILING + optional)
    junit = tmp_path / "ci" / "check.xml"
    result = invoke(run_dir, "--rules", rules, "--junit", junit, "--reps", 200)
    assert result.exit_code == 1
    root = ET.parse(junit).getroot()
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("skipped")) == ("3", "1", "1")
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == [
        "absolute #1: her learns",
        "absolute #2: ddpg learns",
        "absolute #3: reach: pgg-noher, mean final_distance at last epoch",
    ]
    assert [c.find("failure") is not None for c in cases] == [False, True, False]
    assert cases[2].find("skipped") is not None
    failure = cases[1].find("failure")
    assert "0.4625" in failure.get("message")  # ddpg's mean: (0.4 + 0.45 + 0.5 + 0.5) / 4
    assert "<= 0.2" in failure.get("message")


def test_json_is_strict_and_complete(tmp_path, run_dir):
    result = invoke(
        run_dir,
        "--rules",
        rules_file(tmp_path / "r.toml", PASSING + FAILING),
        "--json",
        "--reps",
        200,
    )
    assert result.exit_code == 1
    out = json.loads(result.stdout, parse_constant=lambda name: pytest.fail(name))
    assert out["passed"] is False and out["complete"] is True
    assert out["counts"] == {"pass": 1, "fail": 1, "skip": 0, "pending": 0}
    assert out["run"] == "main" and out["rules_file"].endswith("r.toml")
    assert [r["id"] for r in out["results"]] == ["absolute #1", "absolute #2"]


# -- bad input: one line, exit 2, nothing written -----------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmetric = "distance"\nmax = 1\n',
            "[[absolute]] #1, field 'metric': Input should be 'final_distance'",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\n\n[[absolute]]\ntask = "reach"\n'
            'method = "her"\nmaxx = 1\n',
            "[[absolute]] #2, field 'maxx': Extra inputs",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\n',
            "[[absolute]] #1: give a bound: max, min or both",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\nwhere = 0\n',
            "[[absolute]] #1, field 'where': must be 'last' or an epoch number",
        ),
        (
            '[[relative]]\ntask = "reach"\nmethod = "her"\nbeats = "her"\n',
            "[[relative]] #1: method and beats are both 'her'",
        ),
        (
            '[[baseline]]\ntask = "reach"\nmethod = "her"\n',
            "[[baseline]] #1: give exactly one of tolerance or interval",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\nstatistic = "mode"\n',
            "[[absolute]] #1, field 'statistic': Input should be 'mean', 'median', 'max', 'min' "
            "or 'iqm'",
        ),
        (
            '[[absolute]]\nmethod = "her"\nmax = 1\n',
            "[[absolute]] #1, field 'task': Field required",
        ),
        ("threshold = 1\n", "field 'threshold': Extra inputs are not permitted"),
        (
            '[[absolute]]\nname = "HER learns"\ntask = "reach"\nmethod = "her"\nmax = "low"\n',
            "rules file {rules}: [[absolute]] #1 \"HER learns\", field 'max': Input should be a valid "
            "number",
        ),
        ("", "no rules"),
        (
            '[[absolute]\ntask = "reach"\n',
            "not valid TOML: Expected ']]' at the end of an array "
            "declaration (at line 1, column 11)",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\n\n[[absolute]]\ntask = "nope"\n'
            'method = "her"\nmax = 1\n',
            "[[absolute]] #2 names task 'nope', which run main "
            "lacks (its tasks: reach); set optional = true",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "pgg-noher"\nmax = 1\n',
            "names method 'pgg-noher', which run main lacks in task reach (its methods there: ddpg, "
            "her, pgg)",
        ),
        (
            '[[relative]]\ntask = "reach"\nmethod = "her"\nbeats = "pgg-noher"\n',
            "names method 'pgg-noher', which run main lacks",
        ),
        (
            '[[absolute]]\ntask = "reach"\nmethod = "her"\nmax = 1\nwhere = 9\n',
            "asks for epoch 9, but her in task reach of run main reached epoch 4 at most",
        ),
        (
            '[[baseline]]\ntask = "reach"\nmethod = "her"\ntolerance = 0.1\n',
            "compares with a baseline run; give --baseline RUN",
        ),
    ],
)
def test_bad_rules_are_one_line_exit_2_and_write_nothing(tmp_path, run_dir, text, expected):
    rules = rules_file(tmp_path / "rules.toml", text)
    before = sorted(tmp_path.rglob("*"))
    result = invoke(run_dir, "--rules", rules, "--junit", tmp_path / "out.xml")
    assert result.exit_code == 2, result.output
    line = error_line(result)
    assert f"rules file {rules}" in line and expected.format(rules=rules) in line, line
    assert sorted(tmp_path.rglob("*")) == before  # no JUnit file
    assert result.stdout == ""


def test_optional_rules_are_skipped_when_absent(tmp_path, run_dir):
    rules = rules_file(
        tmp_path / "r.toml",
        PASSING
        + """
[[absolute]]
task = "grasp"
method = "her"
max = 1
optional = true

[[relative]]
task = "reach"
method = "pgg-noher"
beats = "ddpg"
optional = true

[[baseline]]
task = "reach"
method = "her"
tolerance = 0.1
optional = true
""",
    )
    code, out = check_json(run_dir, rules)
    assert code == 0
    assert [r["status"] for r in out["results"]] == ["PASS", "SKIP", "SKIP", "SKIP"]
    assert "task 'grasp'" in out["results"][1]["detail"]
    assert out["results"][3]["detail"] == "no --baseline run given"


def test_other_bad_input(tmp_path, run_dir):
    rules = rules_file(tmp_path / "r.toml", PASSING)
    assert "--rules FILE is required" in error_line(invoke(run_dir))
    assert "does not exist" in error_line(invoke(run_dir, "--rules", tmp_path / "none.toml"))
    one_seed = write_run(tmp_path / "runs", "one", {"her": {0: [0.3, 0.05]}})
    result = invoke(run_dir, "--rules", rules, "--baseline", one_seed)
    assert result.exit_code == 2
    assert "has no [[baseline]] rule" in error_line(result)
    assert "is the run being checked" in error_line(
        invoke(run_dir, "--rules", rules, "--baseline", run_dir)
    )
    rules = rules_file(
        tmp_path / "b.toml", '[[baseline]]\ntask = "reach"\nmethod = "her"\ninterval = "worse"\n'
    )
    result = invoke(run_dir, "--rules", rules, "--baseline", one_seed)
    assert result.exit_code == 2
    assert "the baseline interval needs 2 or more seeds" in error_line(result)


def test_top_level_task_is_every_rules_default(tmp_path, run_dir):
    rules = rules_file(
        tmp_path / "r.toml",
        'task = "reach"\n\n[[absolute]]\nmethod = "her"\n'
        'max = 0.2\n\n[[absolute]]\ntask = "other"\nmethod = "her"\nmax = 1\n'
        "optional = true\n",
    )
    _, out = check_json(run_dir, rules)
    assert [(r["task"], r["status"]) for r in out["results"]] == [
        ("reach", "PASS"),
        ("other", "SKIP"),
    ]


# -- the project's gate ---------------------------------------------------------------------------


def test_the_gate_passes_the_runs_its_bounds_were_set_from(tmp_path):
    """benchmarks/gate.toml against runs shaped like the measured ones (draw A in its comments):
    0.3 m until the first epoch below 0.05, the measured final distance from there on."""

    def curve(final, first):
        return [
            0.3 if first is None or e < first else (0.04 if e < 20 else final) for e in range(1, 21)
        ]

    measured = {
        "ddpg": [(0.311, None), (0.282, None), (0.304, None)],
        "her": [(0.019, 14), (0.042, 15), (0.032, 15)],
        "pgg": [(0.032, 12), (0.027, 10), (0.040, 9)],
    }
    series = {m: {s: curve(*v) for s, v in enumerate(values)} for m, values in measured.items()}
    run = write_run(tmp_path / "runs", "ci-gate", series, threshold=0.05, task="fetch-reach-far")
    code, out = check_json(run, REPO / "benchmarks" / "gate.toml", reps=200)
    assert code == 0, [r for r in out["results"] if r["status"] != "PASS"]
    assert len(out["results"]) == 8
    # and it fails when PGG learns no sooner than HER and HER stops learning
    series["pgg"] = {s: curve(0.04, 16) for s in range(3)}
    series["her"] = {s: curve(0.2, None) for s in range(3)}
    run = write_run(tmp_path / "runs", "worse", series, threshold=0.05, task="fetch-reach-far")
    code, out = check_json(run, REPO / "benchmarks" / "gate.toml", reps=200)
    failed = {r["rule"] for r in out["results"] if r["status"] == "FAIL"}
    assert code == 1 and failed == {
        "DDPG+HER ends near the target",
        "DDPG+HER learns by epoch 18",
        "DDPG+HER+PGG learns by epoch 14",
        "DDPG+HER beats DDPG",
    }


# -- statistics helpers ---------------------------------------------------------------------------


def test_percentiles_keep_infinities():
    assert list(stats.percentiles(np.array([1.0, 2.0, 3.0]), [0.0, 0.5, 1.0])) == [1.0, 2.0, 3.0]
    values = np.array([1.0, 2.0, math.inf, math.inf])
    low, mid, high = stats.percentiles(values, [0.0, 0.5, 0.99])
    assert (low, mid, high) == (1.0, math.inf, math.inf)  # np.quantile gives NaN for the last
    assert stats.percentiles(np.array([1.0, 3.0, math.inf]), [0.25])[0] == 2.0


def test_bootstrap_difference_of_constants_is_a_point():
    low, high = stats.bootstrap_difference_ci([3, 3, 3], [1, 1], lambda x: x.mean(axis=-1))
    assert (low, high) == (2.0, 2.0)
    assert math.isnan(stats.bootstrap_difference_ci([1], [1, 2], lambda x: x.mean(axis=-1))[0])


def test_rule_ids_count_each_kind_in_file_order_and_carry_the_rule_name():
    path = REPO / "benchmarks" / "paper-fig3.toml"
    rules = check.load_rules(path)
    # the tables and their names read from the text, independently of check
    tables: dict[str, list[str]] = {}
    kind = None
    for line in path.read_text().splitlines():
        if line.strip() in ("[[absolute]]", "[[relative]]", "[[baseline]]"):
            kind = line.strip()[2:-2]
            tables.setdefault(kind, [])
        elif kind and line.startswith("name = "):
            tables[kind].append(line.removeprefix("name = ").strip('"'))
    expected = [
        (f"{kind} #{i}", name)
        for kind in check.KINDS
        for i, name in enumerate(tables.get(kind, []), start=1)
    ]
    assert [(rule_id, rule.describe()) for rule_id, rule in rules.rules()] == expected
    second = dict(expected)["relative #2"]
    assert rules.where("relative #2") == f'rules file {path}: [[relative]] #2 "{second}"'
