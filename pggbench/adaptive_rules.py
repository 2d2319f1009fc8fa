"""`pggbench check`'s rules judged adaptively (pggbench.adaptive) on a run's seeds so far.

  unjudgeable   the one-line reason a rules file cannot be judged adaptively, or None
  judge_rules   a run and its rules -> one RuleVerdict per rule (decided or not, at which stage,
                with how many seeds, the error guarantee in words) and the seeds each
                (task, method) needs for the next stage
  verdicts_frame, verdicts_line, verdicts_json, verdicts_junit, verdicts_exit
                the verdicts as the report's table, a summary line, JSON, JUnit XML and an
                exit code, for `check --adaptive` and `suite --adaptive`

Every relative rule of the file is one comparison of one family, whose family-wise error the
design's procedure keeps at its alpha (Holm's step-down over AdaStop's permutation tests, or
AdaStop's joint test); each absolute rule has its own repeated interval at alpha.
A rule's per-seed values are `check`'s own (check.seed_values), in seed order: the run's
first n seeds (0..n-1, or S..S+n-1 for a run made with --first-seed S) are stage 1, the next n
stage 2, and so on. A seed that never learned has no finite
epochs_to_learned; it counts as the epochs run plus one.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from pggbench import report
from pggbench.adaptive import (
    Comparison,
    Design,
    cannot_judge,
    compare_sequential,
    comparison_for,
    guarantee_text,
    seeds_needed,
    sequential_interval,
    verdict_text,
)
from pggbench.check import (
    HIGHER_IS_BETTER,
    Absolute,
    CheckError,
    Relative,
    RulesFile,
    run_lacks,
    seed_values,
)


@dataclass(frozen=True)
class RuleVerdict:
    """One rule, judged adaptively. holds: True / False where decided, None otherwise."""

    rule_id: str
    name: str
    status: str  # decided, undecided (at K), continue, or skipped (optional, the run lacks it)
    holds: bool | None
    stage: int | None
    seeds: int
    verdict: str
    guarantee: str


def _kind(rule_id: str) -> str:
    return rule_id.split(" #")[0]


def unjudgeable(rules: RulesFile) -> str | None:
    """Why the rules file cannot be judged adaptively (its first such rule), or None."""
    for rule_id, rule in rules.rules():
        why = cannot_judge(_kind(rule_id), getattr(rule, "statistic", "mean"))
        if why is not None:
            return f"{rules.where(rule_id)}: {why}"
    return None


def _where(rule: Relative | Absolute) -> str:
    return f"epoch {rule.where}" if isinstance(rule.where, int) else f"the {rule.where} epoch"


def _relative_text(rule: Relative, holds: bool | None, text: str) -> str:
    """A decided relative rule's verdict in the rule's words ('her beats ddpg by more than
    0.15 (mean final_distance at epoch 20)'), not the test's (a difference of two keys)."""
    if holds is None:
        return text
    by = f" by more than {rule.margin:g}" if rule.margin else ""
    claim = f"{rule.method} {'beats' if holds else 'does not beat'} {rule.beats}{by}"
    return f"{text.split(':')[0]}: {claim} (mean {rule.metric} at {_where(rule)})"


def _absolute_text(rule: Absolute, holds: bool | None, text: str) -> str:
    """A decided absolute rule's verdict in the rule's words ('the mean final_distance of ddpg
    at epoch 20 is at least 0.15')."""
    if holds is None:
        return text
    bounds = [f"at least {rule.min:g}" if rule.min is not None else ""]
    bounds += [f"at most {rule.max:g}" if rule.max is not None else ""]
    bound = " and ".join(b for b in bounds if b)
    return (
        f"{text.split(':')[0]}: the mean {rule.metric} of {rule.method} at {_where(rule)} is "
        f"{'' if holds else 'not '}{bound}"
    )


def _key(task: str, method: str, metric: str, where: str | int) -> str:
    return f"{task}/{method}/{metric}@{where}"


def _values(run: report.Run, task: str, method: str, metric: str, where: str | int) -> np.ndarray:
    got = seed_values(run, task, method, metric, where)
    if got is None:
        return np.zeros(0)
    values = got.values.copy()
    values[~np.isfinite(values)] = got.epoch + 1  # never learned
    return values


def judge_rules(
    run: report.Run, rules: RulesFile, design: Design
) -> tuple[list[RuleVerdict], dict[tuple[str, str], int]]:
    """Each rule's verdict on the run's seeds so far, in the file's order, and per (task,
    method) still read by an open rule the seeds it should have after the next stage. A rule
    whose task or method the run lacks is skipped where it is optional, else CheckError (one
    line), as `check` does."""
    why = unjudgeable(rules)
    if why is not None:
        raise ValueError(why)
    default_task = rules.model.task
    values: dict[str, np.ndarray] = {}
    owner: dict[str, tuple[str, str]] = {}
    comparisons: list[tuple[str, Relative, Comparison]] = []
    bounds: list[tuple[str, Absolute, str]] = []
    verdicts: dict[str, RuleVerdict] = {}
    for rule_id, rule in rules.rules():
        lacks = run_lacks(run, rule, rule.methods())
        if lacks is not None:
            if not rule.optional:
                raise CheckError(
                    f"{rules.where(rule_id)} {lacks}; set optional = true to skip it when absent"
                )
            verdicts[rule_id] = RuleVerdict(
                rule_id, rule.describe(), "skipped", None, None, 0, f"skipped: it {lacks}", ""
            )
            continue
        task = str(rule.task or default_task)
        for method in rule.methods():
            key = _key(task, method, rule.metric, rule.where)
            if key not in values:
                values[key] = _values(run, task, method, rule.metric, rule.where)
                owner[key] = (task, method)
        if isinstance(rule, Relative):
            higher = rule.metric in HIGHER_IS_BETTER
            first = _key(task, rule.method, rule.metric, rule.where)
            second = _key(task, rule.beats, rule.metric, rule.where)
            comparisons.append((rule_id, rule, comparison_for(first, second, rule.margin, higher)))
        elif isinstance(rule, Absolute):
            bounds.append((rule_id, rule, _key(task, rule.method, rule.metric, rule.where)))
    needed: dict[str, int] = {}
    if comparisons:
        result = compare_sequential(values, [c for _, _, c in comparisons], design)
        needed.update(seeds_needed(design, result))
        for (rule_id, relative, _), c in zip(comparisons, result.comparisons):
            holds = None if c.status != "decided" else c.direction == "larger"
            verdicts[rule_id] = RuleVerdict(
                rule_id,
                relative.describe(),
                c.status,
                holds,
                c.stage,
                c.seeds,
                _relative_text(relative, holds, verdict_text(c, design)),
                guarantee_text(design, "comparison"),
            )
    for rule_id, absolute, key in bounds:
        b = sequential_interval(values[key], design, at_most=absolute.max, at_least=absolute.min)
        for method, seeds in seeds_needed(design, intervals={key: [b]}).items():
            needed[method] = max(needed.get(method, 0), seeds)
        verdicts[rule_id] = RuleVerdict(
            rule_id,
            absolute.describe(),
            b.status,
            b.holds,
            b.stage,
            b.seeds,
            _absolute_text(absolute, b.holds, verdict_text(b, design)),
            guarantee_text(design, "bound"),
        )
    per_cell: dict[tuple[str, str], int] = {}
    for key, seeds in needed.items():
        cell = owner[key]
        per_cell[cell] = max(per_cell.get(cell, 0), seeds)
    return [verdicts[rule_id] for rule_id, _ in rules.rules()], per_cell


# -- the verdicts as the report, check and CI read them ------------------------------------------

CONTINUE_EXIT = 3  # check's PENDING: seeds are missing for a stage the design still has


def _mark(v: RuleVerdict) -> str:
    if v.status == "skipped":
        return "skipped"
    return {True: "holds", False: "fails", None: "undecided"}[v.holds]


def _open(v: RuleVerdict) -> bool:
    return v.holds is None and v.status != "skipped"


def verdicts_frame(verdicts: list[RuleVerdict], design: Design) -> pd.DataFrame:
    """One row a rule: its verdict, the stage it was decided at (of K), the seeds a method it
    read, the verdict in words and its error guarantee."""
    return pd.DataFrame(
        {
            "rule": [v.name for v in verdicts],
            "verdict": [_mark(v) for v in verdicts],
            "stage": [
                f"{v.stage} of {design.stages}" if v.stage is not None else "-" for v in verdicts
            ],
            "seeds a method": [v.seeds for v in verdicts],
            "decision": [v.verdict for v in verdicts],
            "guarantee": [v.guarantee for v in verdicts],
        }
    )


def verdicts_line(verdicts: list[RuleVerdict]) -> str:
    """'5 of 6 rules decided (0 fail), 1 undecided' (and ', 1 skipped' where one is)."""
    open_ = sum(_open(v) for v in verdicts)
    failed = sum(v.holds is False for v in verdicts)
    skipped = sum(v.status == "skipped" for v in verdicts)
    judged = len(verdicts) - skipped
    return (
        f"{judged - open_} of {judged} rules decided ({failed} "
        f"fail{'s' if failed == 1 else ''}), {open_} undecided"
        + (f", {skipped} skipped (optional, the run lacks them)" if skipped else "")
    )


def verdicts_exit(verdicts: list[RuleVerdict]) -> int:
    """0 when every rule is decided and holds; 1 when one fails or is undecided after the last
    stage; else 3 (CONTINUE_EXIT) when one waits for the seeds of a stage still to come."""
    if any(v.holds is False or v.status == "undecided" for v in verdicts):
        return 1
    return CONTINUE_EXIT if any(_open(v) for v in verdicts) else 0


def verdicts_json(verdicts: list[RuleVerdict], design: Design, run: str, rules: str) -> str:
    """The verdicts as one JSON object, with the design they were judged under."""
    return json.dumps(
        {
            "run": run,
            "rules_file": rules,
            "design": asdict(design),
            "passed": verdicts_exit(verdicts) == 0,
            "summary": verdicts_line(verdicts),
            "verdicts": [{**asdict(v), "verdict_word": _mark(v)} for v in verdicts],
        },
        indent=2,
    )


def verdicts_junit(verdicts: list[RuleVerdict], design: Design, run: str, rules: str) -> str:
    """JUnit XML as `check --junit` writes it: a testcase a rule, a failure where it fails or
    is undecided after the last stage, skipped where it waits for more seeds."""
    failures = sum(v.holds is False or v.status == "undecided" for v in verdicts)
    skipped = sum(v.status in ("continue", "skipped") for v in verdicts)
    totals = {"tests": str(len(verdicts)), "failures": str(failures), "errors": "0"}
    suites = ET.Element("testsuites", {"name": "pggbench check --adaptive", **totals})
    suite = ET.SubElement(
        suites,
        "testsuite",
        {"name": f"pggbench check --adaptive {run}", **totals, "skipped": str(skipped)},
    )
    properties = ET.SubElement(suite, "properties")
    for name, value in (("run", run), ("rules", rules), ("design", str(asdict(design)))):
        ET.SubElement(properties, "property", name=name, value=value)
    for v in verdicts:
        case = ET.SubElement(
            suite, "testcase", classname="pggbench.check.adaptive", name=f"{v.rule_id}: {v.name}"
        )
        text = f"{v.verdict}; {v.guarantee}"
        if v.holds is False or v.status == "undecided":
            ET.SubElement(case, "failure", type="adaptive", message=v.verdict).text = text
        elif v.status in ("continue", "skipped"):
            ET.SubElement(case, "skipped", message=v.verdict)
        else:
            ET.SubElement(case, "system-out").text = text
    ET.indent(suites)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suites, "unicode") + "\n"
