"""`pggbench check`: regression thresholds on a run, for CI.

A rules file (TOML, docs/ci.md) holds three kinds of rule, each on one task and method:
  [[absolute]]  a statistic over seeds of a per-seed metric stays within a bound (max, min)
  [[relative]]  method A beats method B on a metric by at least a margin
  [[baseline]]  a method is no worse than in a baseline run: by a tolerance, or within the
                baseline's bootstrap interval
A per-seed metric is taken at an epoch (`where`): the final distance or success rate there, the
first epoch up to there whose final distance is below the task threshold (epochs_to_learned,
infinite for a seed that never got there), or the mean final distance over the epochs up to
there (auc). Lower is better except for success_rate. A statistic over the seeds is one of
stats.STATISTICS, by name: registering one there makes it a rule's.

In the order the data flows:
  load_rules          the TOML file -> RulesFile (pydantic, unknown keys refused), or CheckError
  run_check           run (and baseline) directories -> one Result per rule
  results_table, junit_xml, results_json   the results for the terminal, CI systems, scripts

Runs are read with report.load_run, from their plain files only.
"""

from __future__ import annotations

import json
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pandas as pd
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from pggbench import report
from pggbench.rundir import IN_PROGRESS, MAX_FIRST_SEED, latest_run, read_json, resolve_run
from pggbench.stats import (
    DEFAULT_REPS,
    STATISTICS,
    bootstrap_difference_ci,
    seed_results,
    stratified_bootstrap_ci,
)

Metric = Literal["final_distance", "success_rate", "epochs_to_learned", "auc"]
HIGHER_IS_BETTER = {"success_rate"}
KINDS = ("absolute", "relative", "baseline")
PASS, FAIL, SKIP, PENDING = "PASS", "FAIL", "SKIP", "PENDING"
STATUSES = (PASS, FAIL, SKIP, PENDING)
# run.json's statuses of cells that have not finished: the rules that read them wait. A failed
# cell has ended (a resume would start it again, a new attempt): its rules are judged on the
# other seeds, and their detail says how many cells reached the epoch.


class CheckError(ValueError):
    """Bad input to `pggbench check`: a rules file, a rule that does not fit the run, a missing
    baseline. The message is one line."""


# -- the rules file -------------------------------------------------------------------------------


class _Rule(BaseModel):
    # a bound of NaN or infinity judges nothing (every comparison with NaN is false)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str | None = Field(
        None,
        description="shown in the table and as the JUnit test name; default: made from the fields",
    )
    task: str
    method: str
    metric: Metric = "final_distance"
    where: Literal["last"] | int = Field(
        "last", description="'last' (each series' last epoch) or epoch N"
    )
    statistic: str = Field(
        "mean", description="over the seeds that reached the epoch: a name in stats.STATISTICS"
    )
    optional: bool = Field(
        False,
        description="skip the rule, instead of stopping with bad "
        "input, when the run (or the baseline) lacks its task or method",
    )

    @field_validator("where", mode="before")
    @classmethod
    def _an_epoch(cls, value: object) -> object:
        # one message for both forms, instead of one per member of the union
        if value == "last" or (type(value) is int and value >= 1):
            return value
        raise ValueError(f"must be 'last' or an epoch number 1, 2, ... (got {value!r})")

    @field_validator("statistic", mode="before")
    @classmethod
    def _a_statistic(cls, value: object) -> object:
        # the registry's names, read when the rules are (a statistic registered later counts),
        # in the words pydantic gives a Literal's
        if isinstance(value, str) and value in STATISTICS:
            return value
        names = [repr(name) for name in STATISTICS]
        listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]
        raise ValueError(f"Input should be {listed}")

    needs_baseline: ClassVar[bool] = False  # compared with a --baseline run

    def methods(self) -> list[str]:
        """The methods the rule reads, in the checked run."""
        return [self.method]

    def describe(self) -> str:
        """The rule's name: its own, or one made from its fields."""
        return self.name or f"{self.task}: {self.method}, {self._what()}"

    def _what(self) -> str:
        return f"{self.statistic} {self.metric} at {_where_text(self.where)}"

    def judge(self, current: SeedValues, other: SeedValues | None, reps: int) -> Verdict:
        """The verdict on the method's values (current), against the other method's or the
        baseline's values where the rule compares (other)."""
        raise NotImplementedError


class Absolute(_Rule):
    max: float | None = Field(None, description="pass when the statistic is at most this")
    min: float | None = Field(None, description="pass when the statistic is at least this")

    @model_validator(mode="after")
    def _a_bound(self) -> Absolute:
        if self.max is None and self.min is None:
            raise ValueError("give a bound: max, min or both")
        if self.max is not None and self.min is not None and self.min > self.max:
            raise ValueError(f"min ({self.min:g}) is above max ({self.max:g})")
        return self

    def judge(self, current: SeedValues, other: SeedValues | None, reps: int) -> Verdict:
        value, low, high = _estimate(current, self.statistic, reps)
        ok = (self.max is None or value <= self.max) and (self.min is None or value >= self.min)
        if self.max is not None and self.min is not None:
            bound = f"in [{self.min:g}, {self.max:g}]"
        else:
            bound = f"<= {self.max:g}" if self.max is not None else f">= {self.min:g}"
        seeds = ", ".join(number(v, self.metric) for v in current.values)
        return Verdict(
            value, low, high, bound, ok, f"seeds {seeds}{_seeds_note(current, self.method)}"
        )


class Relative(_Rule):
    beats: str = Field(description="method B, which method (A) must beat")
    margin: float = Field(
        0.0,
        ge=0,
        description="A's statistic must be better than B's by at least this, in the metric's unit",
    )
    significant: bool = Field(
        False,
        description="also require the 95% bootstrap interval of "
        "the difference to lie above 0 (a claim of 'significantly' "
        "better or faster)",
    )

    @model_validator(mode="after")
    def _two_methods(self) -> Relative:
        if self.beats == self.method:
            raise ValueError(f"method and beats are both '{self.method}'")
        return self

    def methods(self) -> list[str]:
        return [self.method, self.beats]

    def describe(self) -> str:
        return self.name or f"{self.task}: {self.method} beats {self.beats}, {self._what()}"

    def judge(self, current: SeedValues, other: SeedValues | None, reps: int) -> Verdict:
        assert other is not None
        statistic, metric = STATISTICS[self.statistic].function, self.metric
        # how much better A is, in the metric's unit, positive when A is better: A - B where
        # higher is better, B - A where lower is
        higher = not lower_is_better(metric, self.statistic)
        first, second = (current.values, other.values) if higher else (other.values, current.values)
        with np.errstate(invalid="ignore"):
            gain = float(statistic(first) - statistic(second))
        low, high = bootstrap_difference_ci(first, second, statistic, reps)
        detail = (
            f"{self.method} {number(float(statistic(current.values)), metric)}, "
            f"{self.beats} {number(float(statistic(other.values)), metric)}"
            + (
                f", at epochs {current.epoch} and {other.epoch}"
                if current.epoch != other.epoch
                else ""
            )
            + _seeds_note(current, self.method)
            + _seeds_note(other, self.beats)
        )
        difference = f"{self.method} - {self.beats}" if higher else f"{self.beats} - {self.method}"
        bound = f"{difference} >= {self.margin:g}"
        ok = gain >= self.margin  # NaN (neither ever learned) fails
        if self.significant:
            bound += ", its 95% CI above 0"
            ok = ok and low > 0  # a CI of NaN (fewer than 2 seeds a side) fails too
        return Verdict(
            gain, low, high, bound, bool(ok), detail, min(len(current.seeds), len(other.seeds))
        )


class Baseline(_Rule):
    tolerance: float | None = Field(
        None,
        ge=0,
        description="fail when the statistic is worse than the baseline's by more than this",
    )
    interval: Literal["worse", "outside"] | None = Field(
        None,
        description="fail when the statistic is worse than the baseline's 95% bootstrap "
        "interval ('worse'), or outside it on either side ('outside')",
    )

    @model_validator(mode="after")
    def _one_way(self) -> Baseline:
        if (self.tolerance is None) == (self.interval is None):
            raise ValueError("give exactly one of tolerance or interval")
        return self

    needs_baseline: ClassVar[bool] = True

    def describe(self) -> str:
        return self.name or f"{self.task}: {self.method} against the baseline, {self._what()}"

    def judge(self, current: SeedValues, other: SeedValues | None, reps: int) -> Verdict:
        assert other is not None
        metric, lower = self.metric, lower_is_better(self.metric, self.statistic)
        value, low, high = _estimate(current, self.statistic, reps)
        value_base, base_low, base_high = _estimate(other, self.statistic, reps)
        detail = (
            f"baseline {other.run}: {number(value_base, metric)} "
            f"{_interval(base_low, base_high, metric)}, n={len(other.seeds)}"
            + (f", at its epoch {other.epoch}" if other.epoch != current.epoch else "")
            + _seeds_note(current, self.method)
        )
        if self.tolerance is not None:
            with np.errstate(invalid="ignore"):
                worse_by = value - value_base if lower else value_base - value
            ok = bool(worse_by <= self.tolerance) or value == value_base  # inf == inf: same
            edge = value_base + self.tolerance if lower else value_base - self.tolerance
            bound = (
                f"{'<=' if lower else '>='} {number(edge, metric)} "
                f"(baseline {'+' if lower else '-'} {self.tolerance:g})"
            )
        elif math.isnan(base_low):
            raise CheckError(
                f"the baseline interval needs 2 or more seeds, but {self.method} "
                f"in run {other.run} has {len(other.seeds)} at epoch "
                f"{other.epoch}; use tolerance instead"
            )
        elif self.interval == "outside":
            ok = base_low <= value <= base_high
            bound = f"in {_interval(base_low, base_high, metric)} (baseline's 95% CI)"
        elif lower:
            ok = value <= base_high
            bound = f"<= {number(base_high, metric)} (baseline's 95% CI high)"
        else:
            ok = value >= base_low
            bound = f">= {number(base_low, metric)} (baseline's 95% CI low)"
        return Verdict(value, low, high, bound, ok, detail)


class SuiteRun(BaseModel):
    """A run a suite makes (`pggbench suite`): the flags of `pggbench run`, by name."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", description="the run's folder name")
    task: str = Field(description="task name(s), comma-separated, as --task")
    methods: str = Field(description="as --methods")
    seeds: int = Field(ge=1, description="as --seeds")
    first_seed: int = Field(0, ge=0, le=MAX_FIRST_SEED, description="as --first-seed")
    preset: str = Field("paper", description="as --preset")
    epochs: int | None = Field(
        None, ge=1, description="as --epochs; raising it later extends the run from its checkpoints"
    )


class AdaptiveTable(BaseModel):
    """[adaptive]: how `pggbench suite --adaptive` spends seeds (pggbench/adaptive.py, AdaStop).
    Its flags (--alpha, --stage-size, --stages) override these."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alpha: float = Field(
        0.05, gt=0, lt=1, description="the error allowed: family-wise over the relative rules"
    )
    stage_size: int = Field(5, ge=2, le=10_000, description="seeds a method gets each stage")
    stages: int = Field(3, ge=1, le=1_000, description="stages at most")
    permutations: int = Field(
        10_000, ge=100, le=1_000_000, description="permutation paths of the test"
    )
    seed: int = Field(0, ge=0, description="the seed of the permutations' random generator")
    procedure: Literal["holm", "adastop"] = Field(
        "holm",
        description="how the relative rules share alpha: 'holm' (each comparison's own "
        "permutation test, Holm's step-down: exact) or 'adastop' (the paper's joint maximum)",
    )


class Rules(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    task: str | None = Field(None, description="the task of every rule that names none")
    runs: list[SuiteRun] = Field(
        [],
        description="the runs of a suite: what `pggbench suite` "
        "runs or resumes before it checks these rules",
    )
    pin: dict[str, Any] = Field(
        {},
        description="settings (pggbench/config.py's names) every "
        "checked cell must have been trained with, e.g. what defines a "
        "method (goal_sign), and a method's own as a table method.NAME "
        "([pin.method.pgg] exclude_drops = false), for its cells: a run made "
        "with other values is refused, not judged",
    )
    adaptive: AdaptiveTable | None = Field(
        None, description="the design of `pggbench suite --adaptive`"
    )
    absolute: list[Absolute] = []
    relative: list[Relative] = []
    baseline: list[Baseline] = []

    @model_validator(mode="after")
    def _some_rule(self) -> Rules:
        if not (self.absolute or self.relative or self.baseline):
            raise ValueError("no rules: add [[absolute]], [[relative]] or [[baseline]] tables")
        return self


@dataclass
class RulesFile:
    """A validated rules file and its path (for messages)."""

    model: Rules
    source: str

    def rules(self) -> list[tuple[str, _Rule]]:
        """(id, rule) in kind order, then file order; the id is e.g. 'absolute #2'."""
        return [
            (f"{kind} #{i}", rule)
            for kind in KINDS
            for i, rule in enumerate(getattr(self.model, kind), start=1)
        ]

    def where(self, rule_id: str) -> str:
        """'rules file F: [[absolute]] #2 "its name"', the start of a message about one rule."""
        kind, number = rule_id.split(" #")
        rule = getattr(self.model, kind)[int(number) - 1]
        return f"rules file {self.source}: {_rule_label(kind, int(number), rule)}"


def _validation_message(path: Path, data: dict, err: ValidationError) -> str:
    """One line naming the rule (its table, number and name) and the field. TOML parsers give
    no line numbers, so a rule is named as the file writes it: `[[absolute]] #2 "its name"`."""
    first = err.errors()[0]
    loc = list(first["loc"])
    message = first["msg"].removeprefix("Value error, ")
    if len(loc) >= 2 and loc[0] in KINDS and isinstance(loc[1], int):
        what = _rule_label(loc[0], loc[1] + 1, data[loc[0]][loc[1]])
        if len(loc) > 2:
            what += f", field '{'.'.join(str(part) for part in loc[2:])}'"
    elif loc:
        what = f"field '{'.'.join(str(part) for part in loc)}'"
    else:
        what = ""
    return f"rules file {path}: {what + ': ' if what else ''}{message}"


def _rule_label(kind: str, number: int, rule: object) -> str:
    name = rule.get("name") if isinstance(rule, dict) else getattr(rule, "name", None)
    return f"[[{kind}]] #{number}" + (f' "{name}"' if isinstance(name, str) and name else "")


def load_rules(path: Path) -> RulesFile:
    """Read and validate a rules file; CheckError (one line, naming file, line and field)."""
    if not path.is_file():
        raise CheckError(
            f"rules file {path} does not exist"
            if not path.exists()
            else f"rules file {path} is not a file"
        )
    try:
        text = path.read_text()
        data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError) as err:
        raise CheckError(f"rules file {path} cannot be read: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise CheckError(f"rules file {path}: not valid TOML: {err}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise CheckError(
            f"rules file {path}: its arrays or inline tables are nested too deeply "
            "to read (a rules file needs a few levels)"
        ) from None
    for kind in KINDS:  # the top-level task is each rule's default
        rules = data.get(kind)
        if isinstance(rules, list) and isinstance(data.get("task"), str):
            data[kind] = [{"task": data["task"], **r} if isinstance(r, dict) else r for r in rules]
    try:
        model = Rules.model_validate(data)
    except ValidationError as err:
        raise CheckError(_validation_message(path, data, err)) from None
    return RulesFile(model, str(path))


# -- per-seed values ------------------------------------------------------------------------------


@dataclass
class SeedValues:
    """One metric of one method of one task, per seed, at one epoch."""

    values: np.ndarray
    seeds: list[int]
    epoch: int
    cells: int  # cells of the series in the run, however far they got
    run: str  # the run's id


@dataclass
class Verdict:
    """What a rule concludes from the values: the observed value with its 95% bootstrap
    interval, the bound as text, and whether it holds."""

    observed: float
    ci_low: float
    ci_high: float
    bound: str
    ok: bool
    detail: str
    n: int | None = None  # seeds behind it, where not those of the checked method


def lower_is_better(metric: str, statistic: str) -> bool:
    """Whether a lower statistic over the seeds' metric is better: the statistic's own direction
    where it has one (a spread), else the metric's (lower, except a success rate)."""
    own = STATISTICS[statistic].lower_is_better
    return metric not in HIGHER_IS_BETTER if own is None else own


def _estimate(values: SeedValues, statistic: str, reps: int) -> tuple[float, float, float]:
    """The statistic over the seeds and its 95% bootstrap interval."""
    function = STATISTICS[statistic].function
    low, high = stratified_bootstrap_ci([values.values], function, reps)
    return float(function(values.values)), low, high


def seed_values(
    run: report.Run, task: str, method: str, metric: str, where: str | int
) -> SeedValues | None:
    """The metric per seed at epoch `where` ('last': the last epoch any seed of the series
    reached), over the seeds that reached it; None when no seed did. The per-seed figures are
    stats.seed_results', the report's own; a seed that never learned is infinitely late."""
    rows = run.metrics[(run.metrics["task"] == task) & (run.metrics["method"] == method)]
    cells = int(((run.cells["task"] == task) & (run.cells["method"] == method)).sum())
    if not len(rows):
        return None
    epoch = int(rows["epoch"].max()) if where == "last" else int(where)
    per_seed = seed_results(rows[rows["epoch"] <= epoch])
    per_seed = per_seed[per_seed["epochs"] == epoch].sort_values("seed", kind="stable")
    if not len(per_seed):
        return None
    values = per_seed[metric].astype(float)
    if metric == "epochs_to_learned":
        values = values.fillna(math.inf)
    return SeedValues(
        values.to_numpy(float), [int(s) for s in per_seed["seed"]], epoch, cells, run.id
    )


# -- evaluation -----------------------------------------------------------------------------------


@dataclass
class Result:
    """One rule's outcome: the observed value with its 95% bootstrap interval against a bound."""

    id: str
    kind: str
    rule: str  # the rule's name, or a description made from its fields
    task: str
    method: str
    metric: str
    statistic: str
    epoch: int | None  # the epoch the values are at (None for a skipped rule)
    n: int  # seeds behind the observed value
    observed: float  # absolute, baseline: the statistic; relative: how much better A is
    ci_low: float
    ci_high: float
    bound: str  # as text, e.g. '<= 0.08'
    status: str  # PASS, FAIL, SKIP or PENDING
    detail: str  # the numbers behind it, or why the rule was skipped


def _where_text(where: str | int) -> str:
    return "last epoch" if where == "last" else f"epoch {where}"


def number(value: float, metric: str) -> str:
    """A value of metric as text: epochs as counts, 'never' for a seed that never learned."""
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        if metric == "epochs_to_learned" and value > 0:
            return "never"
        return "inf" if value > 0 else "-inf"
    if metric == "epochs_to_learned":
        return f"{value:g}" if float(value).is_integer() else f"{value:.1f}"
    return f"{value:.4f}"  # one digit more than a report: a bound is often 0.001 from a value


def _interval(low: float, high: float, metric: str) -> str:
    return "n/a (n<2)" if math.isnan(low) else f"[{number(low, metric)}, {number(high, metric)}]"


def _seeds_note(values: SeedValues, method: str) -> str:
    if len(values.seeds) < values.cells:
        return (
            f"; only {len(values.seeds)} of {values.cells} {method} cells reached epoch "
            f"{values.epoch}"
        )
    return ""


def run_lacks(run: report.Run, rule: _Rule, methods: list[str], label: str = "run") -> str | None:
    """Why run cannot answer rule (its task or a method absent), or None."""
    tasks = list(dict.fromkeys(run.cells["task"]))
    if rule.task not in tasks:
        return (
            f"names task '{rule.task}', which {label} {run.id} lacks (its tasks: "
            f"{', '.join(tasks)})"
        )
    present = list(dict.fromkeys(run.cells.loc[run.cells["task"] == rule.task, "method"]))
    for method in methods:
        if method not in present:
            return (
                f"names method '{method}', which {label} {run.id} lacks in task "
                f"{rule.task} (its methods there: {', '.join(present)})"
            )
    return None


def _values(
    rules: RulesFile,
    rule_id: str,
    run: report.Run,
    rule: _Rule,
    method: str,
    budget: int | None = None,
) -> SeedValues:
    values = seed_values(run, rule.task, method, rule.metric, rule.where)
    if values is None:
        reached = run.metrics.loc[
            (run.metrics["task"] == rule.task) & (run.metrics["method"] == method), "epoch"
        ]
        got = f"epoch {int(reached.max())} at most" if len(reached) else "no epoch yet"
        if budget is not None:
            got += f", and it trains for {budget}"
        raise CheckError(
            f"{rules.where(rule_id)} asks for {_where_text(rule.where)}, but "
            f"{method} in task {rule.task} of run {run.id} reached {got}"
        )
    return values


def _evaluate(
    rules: RulesFile,
    rule_id: str,
    kind: str,
    rule: _Rule,
    run: report.Run,
    baseline: report.Run | None,
    reps: int,
    budget: int | None = None,
) -> Result:
    current = _values(rules, rule_id, run, rule, rule.method, budget)
    other = None
    if rule.needs_baseline:
        assert baseline is not None
        other = _values(rules, rule_id, baseline, rule, rule.method)
    elif len(rule.methods()) > 1:
        other = _values(rules, rule_id, run, rule, rule.methods()[1], budget)
    try:
        verdict = rule.judge(current, other, reps)
    except CheckError as err:
        raise CheckError(f"{rules.where(rule_id)}: {err}") from None
    return Result(
        rule_id,
        kind,
        rule.describe(),
        rule.task,
        rule.method,
        rule.metric,
        rule.statistic,
        current.epoch,
        verdict.n or len(current.seeds),
        verdict.observed,
        verdict.ci_low,
        verdict.ci_high,
        verdict.bound,
        PASS if verdict.ok else FAIL,
        verdict.detail,
    )


def _skipped(rule_id: str, kind: str, rule: _Rule, why: str, status: str = SKIP) -> Result:
    return Result(
        rule_id,
        kind,
        rule.describe(),
        rule.task,
        rule.method,
        rule.metric,
        rule.statistic,
        None,
        0,
        math.nan,
        math.nan,
        math.nan,
        "",
        status,
        why,
    )


def _waits_on(run: report.Run, rule: _Rule, budget: int | None) -> str | None:
    """What rule waits for in a run not finished: its cells (of its task and methods) that
    have not finished and have not reached its epoch ('last': not finished); None when the
    run can answer it now, or never will (an epoch beyond the task's budget of `budget`
    epochs: then it is judged now, which stops with bad input)."""
    cells = run.cells[
        (run.cells["task"] == rule.task)
        & run.cells["method"].isin(rule.methods())
        & run.cells["status"].isin(IN_PROGRESS)
    ]
    if rule.where != "last":
        if budget is not None and int(rule.where) > budget:
            return None
        cells = cells[cells["epochs"] < int(rule.where)]
    if not len(cells):
        return None
    parts = [
        f"{len(group)} {method} cell{'s' if len(group) > 1 else ''} "
        f"({report.status_counts(group['status'])})"
        for method, group in cells.groupby("method", sort=False)
    ]
    target = "to finish" if rule.where == "last" else f"to reach epoch {rule.where}"
    runs = ", ".join(dict.fromkeys(cells["run"]))  # of merged runs, the unfinished ones
    return f"run {runs} is not finished: waits for {', '.join(parts)} {target}"


def _pins(rules: RulesFile) -> tuple[list[tuple[str, str | None, str, Any]], str | None]:
    """The rules file's pins as (name as written, method or None, setting, value), or the one
    line saying what is wrong with one. [pin] takes the training config's settings
    (pggbench/config.py) and, as [pin.method.NAME], a method's own; PGG's old names
    (pgg_distance, pgg_exclude_drops) pin pgg's and pgg-noher's settings."""
    from pggbench import config as settings
    from pggbench.methods import methods
    from pggbench.rundir import OLD_PGG_METHODS, OLD_PGG_SETTINGS

    pins: list[tuple[str, str | None, str, Any]] = []
    for key, wanted in rules.model.pin.items():
        if key in OLD_PGG_SETTINGS:
            pins += [(key, m, OLD_PGG_SETTINGS[key], wanted) for m in OLD_PGG_METHODS]
        elif key == "method" and isinstance(wanted, dict):
            having = [m for m, method in methods().items() if method.settings is not None]
            for name, table in wanted.items():
                method = methods().get(name)
                if method is None or method.settings is None:
                    return [], (
                        f"rules file {rules.source}: pin.method.{name}: not a method with "
                        f"settings; valid: {', '.join(having)}"
                    )
                fields = list(method.settings.model_fields)
                for setting, value in (table if isinstance(table, dict) else {}).items():
                    if setting not in fields:
                        return [], (
                            f"rules file {rules.source}: pin.method.{name}.{setting}: unknown "
                            f"setting of {name}; valid: {', '.join(fields)}"
                        )
                    pins.append((f"method.{name}.{setting}", name, setting, value))
        elif key in settings.FIELDS:
            pins.append((key, None, key, wanted))
        else:
            return [], (
                f"rules file {rules.source}: pin.{key}: unknown setting; valid: "
                f"{', '.join(sorted(settings.FIELDS))}, or a table method.NAME"
            )
    return pins, None


def pin_problem(rules: RulesFile, run: report.Run) -> str | None:
    """The first cell of run trained with a setting other than the rules file pins (one line),
    or None. A cell whose config.json predates a setting had its default; a method's own
    setting is pinned for that method's cells. An unfinished cell without a config.json trained
    nothing yet (or was committed without its files) and has nothing to pin."""
    from pggbench import config as settings
    from pggbench.methods import methods, settings_dict
    from pggbench.rundir import cell_settings

    if not rules.model.pin:
        return None
    pins, problem = _pins(rules)
    if problem:
        return problem
    for cell in run.cells.itertuples():
        # merged runs (a suite's) are siblings in one runs folder
        base = run.path if cell.run == run.id else run.path.parent / str(cell.run)
        recorded = read_json(base / str(cell.folder) / "config.json")
        if recorded is None and cell.status != "done":
            continue  # not started, or its files not kept (a partial run committed): no settings
        trained, own = cell_settings(recorded or {})
        for name, method, key, wanted in pins:
            if method is None:
                value = trained.get(key, settings.default(key))
            elif method == cell.method:
                try:
                    value = settings_dict(methods()[method], own).get(key)
                except ValidationError as err:
                    return (
                        f"{base / str(cell.folder) / 'config.json'} is corrupt: method_settings: "
                        f"{err.errors()[0]['msg']}"
                    )
            else:
                continue
            if value != wanted:
                return (
                    f"run {cell.run}: {cell.task} {cell.method} seed {cell.seed} was "
                    f"trained with {name} = {value!r}, but rules file {rules.source} pins "
                    f"{name} = {wanted!r}: a run made with other settings is not judged"
                )
    return None


def evaluate(
    rules: RulesFile,
    run: report.Run,
    baseline: report.Run | None = None,
    reps: int = DEFAULT_REPS,
    budgets: dict[str, int] | None = None,
    partial: bool = False,
) -> list[Result]:
    """Every rule against run (and baseline); CheckError when a rule does not fit the runs.

    A rule whose task or method is absent is bad input unless it is optional, then skipped; so
    are [[baseline]] rules without a baseline run. A rule that reads cells of run not finished
    (running, pending or interrupted in run.json) short of its epoch is PENDING: judged once
    they get there, so a run in progress shows the claims it can already answer. `budgets`
    (task -> epochs the run trains it for) turns a rule asking for an epoch beyond its task's
    budget into bad input at once. With `partial`, nothing waits: every rule is judged on the
    epochs the cells have. A baseline run is a reference, taken as it is. Nothing is written.
    """
    budgets = budgets or {}
    problem = pin_problem(rules, run)
    if problem is not None:
        raise CheckError(problem)
    if baseline is not None and not rules.model.baseline:
        raise CheckError(
            f"--baseline {baseline.path} given, but rules file {rules.source} has "
            "no [[baseline]] rule"
        )
    results = []
    for rule_id, rule in rules.rules():
        kind = rule_id.split(" ")[0]
        if rule.needs_baseline and baseline is None:
            if rule.optional:
                results.append(_skipped(rule_id, kind, rule, "no --baseline run given"))
                continue
            raise CheckError(
                f"{rules.where(rule_id)} compares with a baseline run; give "
                "--baseline RUN (or set optional = true to skip it without one)"
            )
        why = run_lacks(run, rule, rule.methods())
        if why is None and rule.needs_baseline and baseline is not None:  # None: raised above
            why = run_lacks(baseline, rule, rule.methods(), "baseline run")
        if why is not None:
            if rule.optional:
                results.append(_skipped(rule_id, kind, rule, why))
                continue
            raise CheckError(
                f"{rules.where(rule_id)} {why}; set optional = true to skip it when absent"
            )
        budget = budgets.get(rule.task)
        waits = None if partial else _waits_on(run, rule, budget)
        if waits is not None:
            results.append(_skipped(rule_id, kind, rule, waits, PENDING))
            continue
        results.append(_evaluate(rules, rule_id, kind, rule, run, baseline, reps, budget))
    return results


@dataclass
class Checked:
    """A check's inputs and results, for the renderers."""

    rules: RulesFile
    run: report.Run
    baseline: report.Run | None
    results: list[Result]

    @property
    def failed(self) -> list[Result]:
        return [r for r in self.results if r.status == FAIL]

    @property
    def pending(self) -> list[Result]:
        return [r for r in self.results if r.status == PENDING]

    def counts(self) -> dict[str, int]:
        return {s.lower(): sum(r.status == s for r in self.results) for s in STATUSES}


def run_check(
    rules_path: Path,
    run_name: str | list[str] | None,
    runs_dir: Path,
    baseline_name: str | None = None,
    reps: int = DEFAULT_REPS,
    partial: bool = False,
    plan: list[SuiteRun] | None = None,
) -> Checked:
    """Load the rules and the run (run_name None: the latest run in runs_dir) and evaluate.
    Several runs of different tasks (Figure 3's Easy and Hard runs) are checked as one.
    `partial`: see evaluate. `plan`: a suite's runs, whose budgets the cells are held to
    (with_plan). CheckError or report.ReportError (one line) on bad input."""
    rules = load_rules(rules_path)
    names = [run_name] if isinstance(run_name, str) else list(run_name or [])
    paths = [resolve_run(name, runs_dir) for name in names] or [latest_run(runs_dir)]
    loaded = [report.load_run(p) for p in paths]
    budgets = {
        task: spec["epochs"]
        for r in loaded
        for task, spec in _task_configs(r.record).items()
        if type(spec.get("epochs")) is int
    }
    run = merge_runs(loaded)
    if plan:
        run = with_plan(run, plan)
        budgets.update(
            {
                task: entry.epochs
                for entry in plan
                if entry.epochs is not None
                for task in _tasks_of(run, entry.id)
            }
        )
    path = paths[0]
    baseline = None
    if baseline_name is not None:
        base_path = resolve_run(baseline_name, runs_dir)
        if base_path.resolve() == path.resolve():
            raise CheckError(f"--baseline {baseline_name} is the run being checked")
        baseline = report.load_run(base_path)
    return Checked(rules, run, baseline, evaluate(rules, run, baseline, reps, budgets, partial))


def _task_configs(record: dict) -> dict[str, dict]:
    """run.json's config.tasks: task -> its resolved settings (epochs among them)."""
    config = record.get("config")
    tasks = config.get("tasks") if isinstance(config, dict) else None
    return (
        {k: v for k, v in tasks.items() if isinstance(v, dict)} if isinstance(tasks, dict) else {}
    )


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def _tasks_of(run: report.Run, run_id: str) -> list[str]:
    """The tasks of one of the (merged) runs, by name: a suite may name a task by its file."""
    return list(dict.fromkeys(run.cells.loc[run.cells["run"] == run_id, "task"]))


def _planned_tasks(entry: SuiteRun) -> list[str]:
    """The task names a suite's run not made yet will have (its --task, each read)."""
    from pggbench.task import TaskError, load_task

    names = []
    for given in (part.strip() for part in entry.task.split(",") if part.strip()):
        try:
            names.append(load_task(given).name)
        except TaskError as err:
            raise CheckError(f"suite run {entry.id}: task {given!r}: {err}") from None
    return names


def with_plan(run: report.Run, plan: list[SuiteRun]) -> report.Run:
    """The run's cells held to a suite's budgets: a done cell short of its entry's epochs, and
    a (method, seed) its entry names that the run lacks, count as pending: running the suite
    extends or starts them. So a suite whose epochs or seeds were raised is not judged on the
    old budget. A run the suite names that is not made yet has every cell pending."""
    cells = run.cells.copy()
    planned = []
    for entry in plan:
        made = bool((cells["run"] == entry.id).any())
        for task in _tasks_of(run, entry.id) if made else _planned_tasks(entry):
            mine = (cells["run"] == entry.id) & (cells["task"] == task)
            if entry.epochs is not None:
                short = mine & (cells["status"] == "done") & (cells["epochs"] < entry.epochs)
                cells.loc[short, "status"] = "pending"
            have = set(zip(cells.loc[mine, "method"], cells.loc[mine, "seed"]))
            planned += [
                {
                    "run": entry.id,
                    "task": task,
                    "method": method,
                    "seed": seed,
                    "status": "pending",
                    "epochs": 0,
                }
                for method in _names(entry.methods)
                for seed in range(entry.first_seed, entry.first_seed + entry.seeds)
                if (method, seed) not in have
            ]
    if planned:
        cells = pd.concat([cells, pd.DataFrame(planned)], ignore_index=True)
    return replace(run, cells=cells)


def merge_runs(runs: list[report.Run]) -> report.Run:
    """Runs of disjoint tasks as one run (id a+b); a task in two runs is ambiguous."""
    if len(runs) == 1:
        return runs[0]
    seen: dict[str, str] = {}
    for run in runs:
        for task in dict.fromkeys(run.cells["task"]):
            if task in seen:
                raise CheckError(
                    f"task {task} is in both run {seen[task]} and run {run.id}; "
                    "check runs of different tasks together, or one at a time"
                )
            seen[task] = run.id
    return report.Run(
        "+".join(r.id for r in runs),
        runs[0].path,
        runs[0].record,
        pd.concat([r.cells for r in runs], ignore_index=True),
        pd.concat([r.metrics for r in runs], ignore_index=True),
        pd.concat([r.cycles for r in runs], ignore_index=True),
        [n for r in runs for n in r.notes],
    )


# -- output ---------------------------------------------------------------------------------------


def observed_text(r: Result) -> str:
    if r.status in (SKIP, PENDING):
        return ""
    return f"{number(r.observed, r.metric)} {_interval(r.ci_low, r.ci_high, r.metric)}"


def results_table(checked: Checked):
    """The results as a rich Table, one row per rule."""
    from rich.table import Table
    from rich.text import Text

    base = f", baseline {checked.baseline.id}" if checked.baseline is not None else ""
    table = Table(
        title=f"pggbench check: run {checked.run.id} ({checked.run.path}) against "
        f"{checked.rules.source}{base}",
        title_justify="left",
    )
    for column in ("#", "rule", "n", "observed [95% CI]", "bound", "result", "detail"):
        # Text, not str: '[0.01, 0.04]' must never be read as rich markup
        table.add_column(Text(column), no_wrap=column in ("#", "observed [95% CI]", "result"))
    style = {PASS: "bold green", FAIL: "bold red", SKIP: "yellow", PENDING: "cyan"}
    for r in checked.results:
        table.add_row(
            Text(r.id),
            Text(r.rule),
            Text(str(r.n) if r.status not in (SKIP, PENDING) else ""),
            Text(observed_text(r)),
            Text(r.bound),
            Text(r.status, style=style[r.status]),
            Text(r.detail),
        )
    return table


def verdict(checked: Checked) -> str:
    """One line: how many rules passed, failed, were skipped, are pending."""
    counts = checked.counts()
    text = f"{counts['pass']} of {len(checked.results)} rules pass"
    if counts["fail"]:
        text += f", {counts['fail']} FAIL ({', '.join(r.id for r in checked.failed)})"
    if counts["skip"]:
        text += f", {counts['skip']} skipped"
    if counts["pending"]:
        text += f", {counts['pending']} PENDING (the run is not finished)"
    return text


def junit_xml(checked: Checked) -> str:
    """JUnit XML: one testsuite, one testcase per rule, a failure element for each FAIL and a
    skipped element for each SKIP or PENDING rule (the format Jenkins, GitLab and GitHub test
    reporters read)."""
    counts = checked.counts()
    totals = {
        "tests": str(len(checked.results)),
        "failures": str(counts["fail"]),
        "errors": "0",
        "skipped": str(counts["skip"] + counts["pending"]),
    }
    suites = ET.Element(
        "testsuites",
        {"name": "pggbench check", **{k: v for k, v in totals.items() if k != "skipped"}},
    )
    suite = ET.SubElement(
        suites,
        "testsuite",
        {"name": f"pggbench check {checked.run.id}", **totals, "time": "0"},
    )
    properties = ET.SubElement(suite, "properties")
    for name, value in (
        ("run", str(checked.run.path)),
        ("rules", checked.rules.source),
        ("baseline", str(checked.baseline.path) if checked.baseline else ""),
    ):
        ET.SubElement(properties, "property", name=name, value=value)
    for r in checked.results:
        case = ET.SubElement(
            suite,
            "testcase",
            classname=f"pggbench.check.{r.task}",
            name=f"{r.id}: {r.rule}",
            time="0",
        )
        summary = f"observed {observed_text(r)} (n={r.n}), bound {r.bound}; {r.detail}"
        if r.status == FAIL:
            failure = ET.SubElement(
                case,
                "failure",
                type="threshold",
                message=f"{r.id}: observed {number(r.observed, r.metric)}, bound {r.bound}",
            )
            failure.text = summary
        elif r.status in (SKIP, PENDING):
            ET.SubElement(case, "skipped", message=r.detail)
        else:
            ET.SubElement(case, "system-out").text = summary
    ET.indent(suites)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suites, "unicode") + "\n"


def _json_number(value: float) -> float | str | None:
    # strict JSON has no NaN or infinity: NaN is null, an infinity the string "inf"/"-inf"
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def results_json(checked: Checked) -> str:
    """The results as one JSON object (strict JSON: NaN is null, infinity "inf")."""
    results = [{k: _json_number(v) for k, v in asdict(r).items()} for r in checked.results]
    return json.dumps(
        {
            "run": checked.run.id,
            "run_path": str(checked.run.path),
            "baseline": checked.baseline.id if checked.baseline else None,
            "rules_file": checked.rules.source,
            "passed": not checked.failed and not checked.pending,
            "complete": not checked.pending,
            "counts": checked.counts(),
            "results": results,
        },
        indent=2,
        allow_nan=False,
    )
