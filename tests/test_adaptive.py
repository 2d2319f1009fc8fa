"""pggbench.adaptive: AdaStop's group-sequential permutation test (Mathieu et al., TMLR 2024,
arXiv:2306.10882) against the package's published tutorial, a null simulation, and by hand."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from pggbench.adaptive import (
    Comparison,
    Design,
    cannot_judge,
    compare_sequential,
    comparison_for,
    guarantee_text,
    repeated_interval,
    seeds_needed,
    sequential_interval,
    verdict_text,
)

WALKER = Path(__file__).parent / "data" / "adastop"
AGENTS = ["PPO", "DDPG", "SAC", "TRPO"]


def walker_values() -> dict[str, np.ndarray]:
    frames = [pd.read_csv(WALKER / f"walker{j}.csv", index_col=0) for j in range(1, 6)]
    return {a: np.concatenate([f[a].to_numpy(float) for f in frames if a in f]) for a in AGENTS}


def all_pairs(names: list[str]) -> list[Comparison]:
    return [Comparison(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]


def test_the_adastop_tutorial_at_its_effective_level():
    # The tutorial (tests/data/adastop/README.md) at alpha 0.05 with adastop 0.1.3, whose
    # two-sided test reads its boundary from the permutations' signed maximum: its level is
    # about twice alpha (benchmarks/LOG.md measures 0.100 and 0.110 for alpha 0.05). At alpha
    # 0.10 this test gives every published decision, with the published seed counts.
    result = compare_sequential(
        walker_values(),
        all_pairs(AGENTS),
        Design(alpha=0.10, stage_size=5, stages=5, procedure="adastop"),
    )
    published = {
        ("PPO", "DDPG"): "larger",
        ("PPO", "SAC"): "smaller",
        ("PPO", "TRPO"): "larger",
        ("DDPG", "SAC"): "smaller",
        ("DDPG", "TRPO"): "smaller",
        ("SAC", "TRPO"): "larger",
    }
    got = {(r.comparison.first, r.comparison.second): r.direction for r in result.comparisons}
    assert got == published
    assert all(r.status == "decided" for r in result.comparisons)
    seeds: dict[str, int] = {}
    for r in result.comparisons:
        for method in (r.comparison.first, r.comparison.second):
            seeds[method] = max(seeds.get(method, 0), r.seeds)
    assert seeds == {"PPO": 10, "DDPG": 25, "SAC": 10, "TRPO": 25}  # the tutorial's `status`
    last = result.comparisons[4]
    assert (last.stage, last.difference) == (5, pytest.approx(-331.297, abs=1e-3))
    assert result.finished
    # Holm's exact procedure, at the same level, decides the same six the same way, two of
    # them a stage later: DDPG - SAC and SAC - TRPO at stage 2. With 5 seeds against 5 no
    # permutation test goes below 2 / C(10, 5) = 0.0079, and Holm's first look at a
    # comparison has alpha / (6 comparisons x 5 stages) = 0.0033
    holm = compare_sequential(
        walker_values(), all_pairs(AGENTS), Design(alpha=0.10, stage_size=5, stages=5)
    )
    assert [r.direction for r in holm.comparisons] == [r.direction for r in result.comparisons]
    assert [r.stage for r in holm.comparisons] == [2, 2, 2, 2, 5, 2]
    assert [r.stage for r in result.comparisons] == [2, 2, 2, 1, 5, 1]


def test_the_adastop_tutorial_at_alpha_005():
    # At a true level of 0.05 the five clear comparisons are decided as published, at the same
    # stages; DDPG - TRPO (-331 on scores of spread about 530) is not decided in 25 seeds.
    result = compare_sequential(
        walker_values(),
        all_pairs(AGENTS),
        Design(alpha=0.05, stage_size=5, stages=5, procedure="adastop"),
    )
    by_pair = {(r.comparison.first, r.comparison.second): r for r in result.comparisons}
    assert [by_pair[p].stage for p in [("PPO", "DDPG"), ("PPO", "SAC"), ("PPO", "TRPO")]] == [2] * 3
    assert by_pair[("DDPG", "SAC")].direction == "smaller"
    assert by_pair[("SAC", "TRPO")].direction == "larger"
    undecided = by_pair[("DDPG", "TRPO")]
    assert (undecided.status, undecided.direction, undecided.stage, undecided.seeds) == (
        "undecided",
        "equal",
        5,
        25,
    )
    assert abs(undecided.difference) < undecided.boundary  # short of the last boundary
    assert "undecided at stage 5 of 5 (25 seeds a method)" in verdict_text(undecided, result.design)


def test_a_clear_difference_is_decided_at_the_first_stage():
    rng = np.random.default_rng(3)
    values = {"her": rng.normal(0.0, 0.01, 5), "pgg": rng.normal(1.0, 0.01, 5)}
    design = Design(alpha=0.05, stage_size=5, stages=4)
    (r,) = compare_sequential(values, [Comparison("pgg", "her")], design).comparisons
    assert (r.status, r.direction, r.stage, r.seeds) == ("decided", "larger", 1, 5)
    assert verdict_text(r, design) == (
        "decided at stage 1 of 4 (5 seeds a method): pgg is larger than her"
    )
    # a margin larger than the difference turns the verdict round
    (r,) = compare_sequential(values, [Comparison("pgg", "her", margin=2.0)], design).comparisons
    assert (r.direction, r.stage) == ("smaller", 1)


def test_the_family_wise_error_rate_of_a_null_simulation_is_at_most_alpha():
    # Three methods of one distribution, all three pairs, K = 3 stages of 5: any decision is a
    # false one. The rate over `reps` independent suites may exceed alpha by chance only; three
    # binomial standard errors above alpha, a correct test fails this one time in 700.
    alpha, reps = 0.10, 600
    rng = np.random.default_rng(2024)
    comparisons = all_pairs(["a", "b", "c"])
    errors = 0
    for rep in range(reps):
        values = {m: rng.standard_t(3, size=15) for m in "abc"}  # heavy tails
        design = Design(alpha=alpha, stage_size=5, stages=3, permutations=500, seed=rep)
        result = compare_sequential(values, comparisons, design)
        errors += any(r.status == "decided" for r in result.comparisons)
    margin = 3 * math.sqrt(alpha * (1 - alpha) / reps)
    assert errors / reps <= alpha + margin, f"FWER {errors / reps:.3f} > {alpha} + {margin:.3f}"
    assert errors > 0  # the test does spend its level: not vacuous


def test_holm_keeps_the_error_at_alpha_where_comparisons_share_a_method():
    # Three copies of one skewed distribution, all three pairs (each copy in two of them),
    # K = 2 stages of 5. Holm's procedure is exact: each comparison's permutation test is, and
    # the union bound holds whatever their dependence. 3 binomial s.e. of margin.
    alpha, reps = 0.10, 1500
    rng = np.random.default_rng(7)
    comparisons = all_pairs(["a", "b", "c"])
    errors = 0
    for rep in range(reps):
        values = {m: rng.lognormal(0.0, 1.0, size=10) for m in "abc"}
        design = Design(alpha=alpha, stage_size=5, stages=2, permutations=200, seed=rep)
        result = compare_sequential(values, comparisons, design)
        errors += any(r.status == "decided" for r in result.comparisons)
    margin = 3 * math.sqrt(alpha * (1 - alpha) / reps)
    assert errors / reps <= alpha + margin, f"FWER {errors / reps:.3f} > {alpha} + {margin:.3f}"
    assert errors > 0


def test_holm_steps_down_a_decided_comparisons_level_to_the_rest():
    # 'near' against 'b' beside a comparison that is decided (far against a) or one that is
    # not (a against a null copy), on the same permutation paths (a comparison's paths follow
    # its place in the list). Beside the decided one Holm tests 'near' at the whole alpha,
    # beside the other at alpha / 2: the first decides it whenever the second does, and on
    # some paths where the second does not. Without the step-down the two would always agree.
    rng = np.random.default_rng(11)
    a, b = rng.normal(0, 1, 10), rng.normal(0, 1, 10)
    values = {"a": a, "b": b, "null": a + 1e-9, "far": a + 100.0, "near": b + 0.8}
    stepped = only_half = 0
    for seed in range(40):
        design = Design(alpha=0.05, stage_size=5, stages=2, permutations=400, seed=seed)
        beside_decided = compare_sequential(
            values, [Comparison("far", "a"), Comparison("near", "b")], design
        ).comparisons
        beside_null = compare_sequential(
            values, [Comparison("a", "null"), Comparison("near", "b")], design
        ).comparisons
        assert beside_decided[0].status == "decided" and beside_null[0].status != "decided"
        full, half = beside_decided[1].status == "decided", beside_null[1].status == "decided"
        assert full or not half
        stepped += full and not half
        only_half += half
    assert stepped > 0, "the step-down never raised 'near' to the whole alpha"


def test_power_as_in_the_packages_own_test():
    # adastop's tests/test_compare_agents.py::test_type2: two agents N(0, 1) and N(2, 1), K = 3
    # stages of 5, alpha 0.05: it asks for a rejection rate above 0.3 over 10 runs.
    rng = np.random.RandomState(42)
    decided = 0
    for m in range(10):
        values = {"0": rng.normal(size=15), "1": rng.normal(size=15) + 2}
        design = Design(alpha=0.05, stage_size=5, stages=3, permutations=5000, seed=m)
        (r,) = compare_sequential(values, [Comparison("0", "1")], design).comparisons
        decided += r.direction == "smaller"
    assert decided / 10 > 0.3


def test_a_replay_on_fewer_stages_gives_the_same_early_decisions():
    # an interrupted suite resumes by calling again on the seeds it has: the stages it judged
    # come out the same, and seeds_needed asks for the next stage of the open comparisons only
    values = walker_values()
    design = Design(alpha=0.05, stage_size=5, stages=5)
    full = compare_sequential(values, all_pairs(AGENTS), design)
    two = {m: v[:10] for m, v in values.items()}
    partial = compare_sequential(two, all_pairs(AGENTS), design)
    assert partial.stages_done == 2 and not partial.finished
    for p, f in zip(partial.comparisons, full.comparisons):
        assert p.direction == f.direction or (p.status, f.status) == ("continue", "undecided")
        if p.status == "decided":  # decided within the two stages: the same verdict, in full
            assert p == f
    assert seeds_needed(design, partial) == {"DDPG": 15, "TRPO": 15}
    assert seeds_needed(design, full) == {}


def test_the_repeated_interval_is_students_at_alpha_over_k():
    values = np.array([0.31, 0.28, 0.30, 0.33, 0.29, 0.27])
    design = Design(alpha=0.05, stage_size=3, stages=2)
    mean, low, high = repeated_interval(values, design)
    expected = scipy_stats.t.interval(
        1 - 0.05 / 2, len(values) - 1, loc=values.mean(), scale=scipy_stats.sem(values)
    )
    assert (mean, low, high) == (pytest.approx(values.mean()), *map(pytest.approx, expected))


def test_a_bound_is_decided_when_the_interval_clears_it():
    design = Design(alpha=0.05, stage_size=5, stages=3)
    # DDPG does not learn: its final distance stays near 0.30 m, far above the 0.05 threshold
    far = [0.313, 0.282, 0.306, 0.30, 0.29]
    r = sequential_interval(far, design, at_least=0.05)
    assert (r.status, r.holds, r.stage, r.seeds) == ("decided", True, 1, 5)
    assert r.low > 0.05
    r = sequential_interval(far, design, at_most=0.05)
    assert (r.status, r.holds) == ("decided", False)
    # values that straddle the bound continue while seeds come, and stay undecided at K
    rng = np.random.default_rng(0)
    straddle = 0.05 + rng.normal(0, 0.05, 15)
    r = sequential_interval(straddle[:10], design, at_most=0.05)
    assert (r.status, r.seeds) == ("continue", 10)
    assert seeds_needed(design, intervals={"her": [r]}) == {"her": 15}
    r = sequential_interval(straddle, design, at_most=0.05)
    assert (r.status, r.stage, r.seeds) == ("undecided", 3, 15)
    assert "at most 0.05" in guarantee_text(design, "bound")
    assert "at most 0.05" in guarantee_text(design, "comparison")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": 0.0}, "alpha must be a number strictly between 0 and 1 (got 0.0)"),
        ({"alpha": 1.0}, "alpha must be a number strictly between 0 and 1 (got 1.0)"),
        ({"alpha": math.nan}, "alpha must be a number strictly between 0 and 1 (got nan)"),
        ({"stage_size": 1}, "stage size must be a whole number, 2 or more (got 1)"),
        ({"stages": 0}, "number of stages must be a whole number, 1 or more (got 0)"),
        ({"stages": 2.5}, "number of stages must be a whole number, 1 or more (got 2.5)"),
        ({"permutations": 10}, "number of permutations must be a whole number, 100 or more"),
        ({"procedure": "bonf"}, "unknown procedure 'bonf'; valid procedures: holm, adastop"),
    ],
)
def test_bad_designs_are_refused_in_one_line(kwargs, message):
    with pytest.raises(ValueError) as error:
        Design(**kwargs)
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test_bad_values_and_comparisons_are_refused():
    design = Design()
    with pytest.raises(ValueError, match="every value must be finite"):
        compare_sequential({"a": [1.0, math.inf], "b": [0.0, 1.0]}, [Comparison("a", "b")], design)
    with pytest.raises(ValueError, match="no values for method 'c'"):
        compare_sequential({"a": [1.0], "b": [0.0]}, [Comparison("a", "c")], design)
    with pytest.raises(ValueError, match="two methods"):
        Comparison("a", "a")
    with pytest.raises(ValueError, match="give a bound"):
        sequential_interval([1.0, 2.0], design)


def test_which_rules_the_test_judges_and_how_a_relative_rule_reads():
    assert cannot_judge("absolute") is None and cannot_judge("relative", "mean") is None
    assert "baseline run's seeds do not grow" in cannot_judge("baseline")
    assert 'reads the mean (statistic = "mean")' in cannot_judge("relative", "median")
    # lower is better (a distance): PGG beats HER by 0.01 when HER's mean less 0.01 is larger
    assert comparison_for("pgg", "her", 0.01, False) == Comparison("her", "pgg", 0.01)
    assert comparison_for("pgg", "her", 0.1, True) == Comparison("pgg", "her", 0.1)
    values = {"her": np.full(5, 0.30) + np.arange(5) * 1e-3, "pgg": np.full(5, 0.03)}
    design = Design(alpha=0.05, stage_size=5, stages=2)
    rule = comparison_for("pgg", "her", 0.01, higher_is_better=False)
    (r,) = compare_sequential(values, [rule], design).comparisons
    assert (r.direction, r.stage) == ("larger", 1)


# -- check's rules on a committed run (5 seeds a method of fetch-reach-farther) ---------------

FARTHER = Path(__file__).parent.parent / "benchmarks" / "results" / "methods" / "methods-farther"
RULES = """
task = "fetch-reach-farther"
[[absolute]]
name = "DDPG does not learn"
method = "ddpg"
min = 0.15
[[relative]]
name = "PGG beats HER"
method = "pgg"
beats = "her"
[[relative]]
name = "HGG beats MEGA"
method = "hgg"
beats = "mega"
"""


def test_check_rules_judged_stage_by_stage_on_a_run(tmp_path):
    from pggbench import report
    from pggbench.adaptive_rules import judge_rules, unjudgeable
    from pggbench.check import load_rules

    (tmp_path / "rules.toml").write_text(RULES)
    rules = load_rules(tmp_path / "rules.toml")
    assert unjudgeable(rules) is None
    run = report.load_run(FARTHER)
    # one stage of 5: DDPG (about 0.5 m) does not learn, PGG (0.02) beats HER (0.55) at once,
    # HGG and MEGA (0.006 apart) stay undecided; nothing more to train
    verdicts, needed = judge_rules(run, rules, Design(alpha=0.05, stage_size=5, stages=1))
    got = [(v.name, v.status, v.holds, v.stage, v.seeds) for v in verdicts]
    assert got == [
        ("DDPG does not learn", "decided", True, 1, 5),
        ("PGG beats HER", "decided", True, 1, 5),
        ("HGG beats MEGA", "undecided", None, 1, 5),
    ]
    assert needed == {}
    assert "decided at stage 1 of 1 (5 seeds a method)" in verdicts[1].verdict
    assert "at most 0.05" in verdicts[1].guarantee
    # stages of 2 up to 3: the run's 5 seeds carry two stages; the open rules ask for a third
    verdicts, needed = judge_rules(run, rules, Design(alpha=0.05, stage_size=2, stages=3))
    open_rules = {v.name for v in verdicts if v.status == "continue"}
    assert open_rules and all(
        needed[("fetch-reach-farther", m)] == 6
        for v in verdicts
        if v.name in open_rules
        for m in {"PGG beats HER": ["pgg", "her"], "HGG beats MEGA": ["hgg", "mega"]}.get(
            v.name, ["ddpg"]
        )
    )
    (tmp_path / "median.toml").write_text(
        RULES.replace('beats = "her"', 'beats = "her"\nstatistic = "median"')
    )
    why = unjudgeable(load_rules(tmp_path / "median.toml"))
    assert why is not None and "PGG beats HER" in why and "reads the mean" in why


def final_distances(method: str) -> np.ndarray:
    """A method's final distance at its last epoch per seed, read straight from metrics.csv."""
    cells = sorted((FARTHER / "fetch-reach-farther" / method).glob("seed_*/metrics.csv"))
    return np.array([pd.read_csv(c)["final_distance"].iloc[-1] for c in cells])


def test_check_adaptive_prints_writes_and_exits_with_the_verdicts(tmp_path):
    import json
    import xml.etree.ElementTree as ET

    from helpers import error_line, invoke

    (tmp_path / "rules.toml").write_text(RULES + "[adaptive]\nstage_size = 5\nstages = 1\n")
    pgg, her = final_distances("pgg"), final_distances("her")
    # every PGG seed ends below every HER seed: of the 252 ways to split the 10 values in two
    # halves, only the observed one and its mirror are as far apart (p = 2/252 < 0.05)
    assert len(pgg) == len(her) == 5 and pgg.max() < her.min()
    base = ["check", FARTHER, "--rules", tmp_path / "rules.toml", "--adaptive"]
    junit = tmp_path / "check.xml"
    result = invoke(*base, "--json", "--junit", junit)
    # HGG against MEGA stays undecided after the one stage: exit 1, as a failing rule
    assert result.exit_code == 1, result.output
    got = json.loads(result.stdout)
    assert got["design"]["stages"] == 1 and got["passed"] is False
    assert [(v["name"], v["verdict_word"], v["stage"], v["seeds"]) for v in got["verdicts"]] == [
        ("DDPG does not learn", "holds", 1, 5),
        ("PGG beats HER", "holds", 1, 5),
        ("HGG beats MEGA", "undecided", 1, 5),
    ]
    assert got["summary"] == "2 of 3 rules decided (0 fail), 1 undecided"
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "3" and suite.get("failures") == "1"
    # the table: each rule's stage, seeds and guarantee in words; a second stage to come is 3
    table = invoke(*base, "--stages", "2")
    out = " ".join(table.output.split())
    assert table.exit_code == 3, table.output
    assert "PGG beats HER" in out and "decided at stage 1 of 2 (5 seeds a method)" in out
    assert "undecided so far (5 seeds a method)" in out and "at most 0.05" in out
    refused = invoke(*base, "--partial")
    assert refused.exit_code == 2
    assert error_line(refused).endswith(
        "--partial: not with --adaptive (it judges the seeds the run has)"
    )
    bad = invoke(*base, "--alpha", "0")
    assert bad.exit_code == 2 and "alpha must be a number strictly between 0 and 1" in error_line(
        bad
    )


def test_the_strategies_suite_checked_on_its_first_stage_waits_for_the_second(tmp_path):
    """benchmarks/strategies-adaptive.toml's run starts as the committed methods-farther run:
    on its 5 seeds no pair is decided (HGG 0.027, MEGA 0.033, PGG 0.034 m), so --check-only
    exits 3, and the report says so, a row a rule."""
    import shutil

    from helpers import invoke

    shutil.copytree(FARTHER, tmp_path / "runs" / "methods-farther")
    suite = Path(__file__).parent.parent / "benchmarks" / "strategies-adaptive.toml"
    out = tmp_path / "report"
    args = ["suite", suite, "--adaptive", "--check-only", "--runs-dir", tmp_path / "runs"]
    result = invoke(*args, "--out", out, "--reps", 100)
    assert result.exit_code == 3, result.output
    table = pd.read_csv(out / "adaptive.csv")
    assert table["verdict"].tolist() == ["undecided"] * 3
    assert table["seeds a method"].tolist() == [5, 5, 5]
    assert table["decision"].str.startswith("undecided so far (5 seeds a method)").all()


GATE = Path(__file__).parent.parent / "benchmarks" / "results" / "adaptive" / "adaptive-gate"


def test_the_committed_adaptive_gate_judged_from_its_files():
    """benchmarks/adaptive-gate.toml on its committed run: DDPG got one stage of seeds, HER and
    PGG three; DDPG's bound is decided at stage 1 (its 5 seeds' 98.3% t interval, computed
    here with scipy, lies above 0.15 m), and the area rule stays undecided at 15 seeds."""
    import json

    from helpers import invoke

    seeds = {
        m: len(list((GATE / "fetch-reach-far" / m).glob("seed_*"))) for m in ("ddpg", "her", "pgg")
    }
    assert seeds == {"ddpg": 5, "her": 15, "pgg": 15}
    ddpg = [
        pd.read_csv(GATE / "fetch-reach-far" / "ddpg" / f"seed_{s}" / "metrics.csv")
        .set_index("epoch")
        .loc[20, "final_distance"]
        for s in range(5)
    ]
    half = scipy_stats.t.ppf(1 - 0.05 / 3 / 2, 4) * np.std(ddpg, ddof=1) / math.sqrt(5)
    assert np.mean(ddpg) - half > 0.15
    suite = Path(__file__).parent.parent / "benchmarks" / "adaptive-gate.toml"
    result = invoke("check", GATE, "--rules", suite, "--adaptive", "--json")
    assert result.exit_code == 1, result.output
    verdicts = json.loads(result.stdout)["verdicts"]
    assert [(v["verdict_word"], v["stage"], v["seeds"]) for v in verdicts] == [
        ("holds", 1, 5),
        ("holds", 1, 5),
        ("holds", 1, 5),
        ("holds", 1, 5),
        ("holds", 1, 5),
        ("undecided", 3, 15),
    ]


CONFIRM = Path(__file__).parent.parent / "benchmarks" / "results" / "adaptive" / "adaptive-confirm"


def test_the_committed_confirmation_decides_every_rule_on_fresh_seeds():
    """benchmarks/adaptive-confirm.toml (Holm, 5 stages of 6, seeds from 30) on its committed
    run: every rule decided, DDPG at 6 seeds, HER and PGG at 18, none of them a seed of the pool
    that fixed the design. Checked beside it with scipy: DDPG's bound from its own t interval,
    and a plain permutation test of HER against PGG on the 18 seeds' areas finds what the
    sequential test found, below the level Holm's procedure had by stage 3 (0.05 x 3 / 5)."""
    import json

    from helpers import invoke

    seeds = {
        m: sorted(int(p.name.split("_")[1]) for p in (CONFIRM / "fetch-reach-far" / m).iterdir())
        for m in ("ddpg", "her", "pgg")
    }
    assert seeds == {
        "ddpg": list(range(30, 36)),
        "her": list(range(30, 48)),
        "pgg": list(range(30, 48)),
    }

    def at_20(method: str, seed: int, column: str) -> float:
        cell = CONFIRM / "fetch-reach-far" / method / f"seed_{seed}" / "metrics.csv"
        return float(pd.read_csv(cell).set_index("epoch").loc[20, column])

    ddpg = [at_20("ddpg", s, "final_distance") for s in seeds["ddpg"]]
    half = scipy_stats.t.ppf(1 - 0.05 / 5 / 2, 5) * np.std(ddpg, ddof=1) / math.sqrt(6)
    assert np.mean(ddpg) - half > 0.15

    def area(method: str, seed: int) -> float:  # the mean final distance over epochs 1-20
        cell = CONFIRM / "fetch-reach-far" / method / f"seed_{seed}" / "metrics.csv"
        frame = pd.read_csv(cell).set_index("epoch")
        return float(frame.loc[1:20, "final_distance"].mean())

    her = [area("her", s) for s in seeds["her"]]
    pgg = [area("pgg", s) for s in seeds["pgg"]]
    plain = scipy_stats.permutation_test(
        (her, pgg), lambda x, y: np.mean(x) - np.mean(y), n_resamples=20_000, random_state=0
    )
    assert plain.statistic > 0 and plain.pvalue < 0.05 * 3 / 5
    suite = Path(__file__).parent.parent / "benchmarks" / "adaptive-confirm.toml"
    result = invoke("check", CONFIRM, "--rules", suite, "--adaptive", "--json")
    assert result.exit_code == 0, result.output
    verdicts = json.loads(result.stdout)["verdicts"]
    assert [(v["verdict_word"], v["stage"], v["seeds"]) for v in verdicts] == [
        ("holds", 1, 6)
    ] * 5 + [("holds", 3, 18)]


def test_the_committed_strategies_question_stops_undecided_at_stage_3():
    """benchmarks/strategies-adaptive.toml on its committed 15-seed run: no pair decided. Read
    from the files: one seed each of HGG and MEGA never reached the point (over 0.5 m) while
    every PGG seed ended within the 0.05 m threshold."""
    import json

    from helpers import invoke

    run = Path(__file__).parent.parent / "benchmarks" / "results" / "adaptive" / "methods-farther"

    def last(method: str, seed: int) -> float:
        cell = run / "fetch-reach-farther" / method / f"seed_{seed}" / "metrics.csv"
        return float(pd.read_csv(cell).set_index("epoch").loc[20, "final_distance"])

    assert last("hgg", 7) > 0.5 and last("mega", 10) > 0.5
    assert max(last("pgg", s) for s in range(15)) < 0.05
    suite = Path(__file__).parent.parent / "benchmarks" / "strategies-adaptive.toml"
    result = invoke("check", run, "--rules", suite, "--adaptive", "--json")
    assert result.exit_code == 1, result.output
    verdicts = json.loads(result.stdout)["verdicts"]
    assert [(v["status"], v["stage"], v["seeds"]) for v in verdicts] == [("undecided", 3, 15)] * 3


def test_check_adaptive_refuses_a_rule_the_run_cannot_answer_and_skips_an_optional_one(tmp_path):
    import json

    from helpers import error_line, invoke

    rules = tmp_path / "rules.toml"
    rule = '[[relative]]\nname = "HGG beats PGG"\nmethod = "hgg"\nbeats = "pgg"\n'
    absolute = '[[absolute]]\nname = "DDPG does not learn"\nmethod = "ddpg"\nmin = 0.15\n'
    rules.write_text(f'task = "fetch-reach-far"\n{absolute}{rule}')
    refused = invoke("check", GATE, "--rules", rules, "--adaptive")
    assert refused.exit_code == 2
    assert "names method 'hgg', which run adaptive-gate lacks in task fetch-reach-far" in (
        error_line(refused)
    )
    rules.write_text(f'task = "fetch-reach-far"\n{absolute}{rule}optional = true\n')
    result = invoke("check", GATE, "--rules", rules, "--adaptive", "--json")
    assert result.exit_code == 0, result.output
    got = json.loads(result.stdout)
    assert [v["verdict_word"] for v in got["verdicts"]] == ["holds", "skipped"]
    assert got["summary"].endswith("1 skipped (optional, the run lacks them)")
