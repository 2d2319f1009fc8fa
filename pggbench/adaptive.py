"""Adaptive seeding: decide each claim with as few seeds as its data allow, with error control.

Seeds arrive in stages of n per method, up to K stages. After each stage:

  compare_sequential    every comparison between two methods (a relative rule: 'A better than B',
                        'A faster than B', with a margin) is judged by a group-sequential
                        permutation test, AdaStop's, and the family-wise error rate (FWER) over
                        all the comparisons and all the stages is kept at alpha: exactly by
                        Holm's step-down (the default), asymptotically by AdaStop's joint test
  sequential_interval   a rule on one method's own mean (an absolute rule: 'the mean is at most
                        x', 'does not learn') gets a repeated confidence interval of its own
  seeds_needed          how many seeds each method needs for the next stage: none once every
                        comparison and bound that reads it is decided
  cannot_judge,         which of `pggbench check`'s rules the adaptive test can judge, and a
  comparison_for        relative rule as a Comparison
  guarantee_text,       a verdict and its error guarantee, in words
  verdict_text

AdaStop is the procedure of T. Mathieu, R. Della Vecchia, A. Shilova, M. Medeiros Centa,
H. Kohler, O.-A. Maillard and P. Preux, "AdaStop: adaptive statistical testing for sound
comparisons of Deep RL agents", Transactions on Machine Learning Research, 2024
(arXiv:2306.10882), written here from the paper and the package's source (none of its code is
copied); the `adastop` package (0.1.3) is not used (benchmarks/LOG.md says why: its two-sided
test rejects a true null about twice as often as alpha, and its loops are too slow to resample
thousands of times).

One comparison's test, for a pair of methods a, b with a margin m, at stage k (1-based) with n
seeds a stage, at a level l:

  statistic     T(k) = | sum over stages s <= k of (mean(a_s - m) - mean(b_s)) |, a_s and b_s
                the n values of stage s; equal to k times the difference of the means so far
  permutations  B paths, each one random split per stage: within stage s the 2n values of
                (a_s - m, b_s) are split into two halves of n at random (the paper's sigma in
                S_2n^k); path 0 is the identity, so the observed statistic is one of the B.
                Each comparison draws its own paths, as the package does once the permutations
                are too many to list
  spending      l is spent linearly: at most l * k / K by the end of stage k
  boundary      over the paths still alive (not past a boundary at an earlier stage), the least
                value b_k such that spent + #(alive paths with |T| > b_k) / B <= l * k / K; the
                comparison is decided at the first stage its observed |T| exceeds b_k (larger or
                smaller, by the sign of the difference); else the alive paths past b_k die and
                their level is spent
  at stage K    a comparison still undecided stays undecided: no difference was found with
                K * n seeds (AdaStop's word for it is "equal"; no power is promised, so pggbench
                does not call it equal)

Exact: under the hypothesis that a and b have the same distribution of values (shifted by the
margin), the B paths are exchangeable with the observed one and at most l * B of them ever
cross a boundary, so the chance that the observed one does is at most l, for any distribution,
any n and any B.

The family, two procedures (Design.procedure):

  'holm'        (the default) Holm's step-down over the comparisons' own tests: with r
                comparisons undecided, each is tested at l = alpha / r on all its stages so far;
                those decided free their level to the rest, which are tested again at
                alpha / (r - decided), until none is decided. This is the closed test of
                Bonferroni group-sequential tests (W. Maurer and F. Bretz, "Multiple testing in
                group sequential trials using graphical approaches", Statistics in
                Biopharmaceutical Research 5, 2013): the FWER is at most alpha for any
                dependence between the comparisons, so also where comparisons share a method.
                The price of exactness with few seeds: 5 seeds against 5 have C(10, 5) = 252
                splits, so no test of one stage goes below p = 2/252 = 0.0079, and with 3
                comparisons and 3 stages the first look has alpha / 9 = 0.0056 at alpha 0.05:
                nothing is decided at stage 1. Six seeds a stage (924 splits) can be.
  'adastop'     the paper's joint test: path j of every comparison together make the joint
                path j; the boundary is that of M = max over the undecided comparisons of |T_c|
                over the alive joint paths at level alpha * k / K, the comparison with the
                largest observed |T| past it is decided and the boundary computed again over the
                rest (step-down), then the alive paths past the last boundary die. Exact for
                comparisons on disjoint pairs of methods (the joint paths then act on the data
                as one permutation group); where comparisons share a method the argument is the
                Gaussian correlation inequality's, asymptotic, and with 5 seeds a stage it
                measured an FWER of 0.0586 (s.e. 0.0015) at alpha 0.05 on three copies of one
                method's seeds (benchmarks/LOG.md). It decides sooner: the joint maximum spends
                the family's level where the largest differences are.

The test reads the values' means: it judges rules on the mean of a metric, with finite values.

The interval for a bound on one method's mean is the repeated confidence interval of the
group-sequential literature with Bonferroni spending (Jennison and Turnbull, "Group Sequential
Methods with Applications to Clinical Trials", 2000, ch. 9): at each stage a two-sided Student t
interval at level 1 - alpha / K on all the seeds so far. The chance that any of the K intervals
misses the true mean is at most alpha (a union bound, whatever the dependence between stages),
when the seeds' values are close to normal. A rule is decided once the interval lies on one side
of its bound. Seeds that all have the same value give an interval of no width: the rule is
decided on them at once, which is right when the metric cannot vary (a method that never
reaches the goal) and over-confident otherwise.

Plain numpy and scipy on per-seed numbers; nothing here reads files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import stats as scipy_stats

DEFAULT_PERMUTATIONS = 10_000
Direction = Literal["larger", "smaller", "equal"]
Status = Literal["decided", "undecided", "continue"]
Procedure = Literal["holm", "adastop"]
PROCEDURES: tuple[Procedure, ...] = ("holm", "adastop")


def validate_design(
    alpha: float, stage_size: int, stages: int, permutations: int, procedure: str = "holm"
) -> None:
    """ValueError, one line naming the valid choices, for a design AdaStop cannot run."""
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0 < alpha < 1:
        raise ValueError(f"alpha must be a number strictly between 0 and 1 (got {alpha!r})")
    if procedure not in PROCEDURES:
        raise ValueError(
            f"unknown procedure {procedure!r}; valid procedures: {', '.join(PROCEDURES)}"
        )
    for name, value, least in (
        ("stage size", stage_size, 2),
        ("number of stages", stages, 1),
        ("number of permutations", permutations, 100),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be a whole number, {least} or more (got {value!r})")


@dataclass(frozen=True)
class Design:
    """The adaptive design: FWER alpha, n seeds a stage (stage_size), at most K stages (stages),
    B permutation paths, the seed of their random generator, and how the comparisons share
    alpha (procedure): 'holm', each comparison's own group-sequential test under Holm's
    step-down (exact), or 'adastop', the paper's joint maximum (asymptotic)."""

    alpha: float = 0.05
    stage_size: int = 5
    stages: int = 4
    permutations: int = DEFAULT_PERMUTATIONS
    seed: int = 0
    procedure: Procedure = "holm"

    def __post_init__(self) -> None:
        validate_design(self.alpha, self.stage_size, self.stages, self.permutations, self.procedure)

    @property
    def max_seeds(self) -> int:
        """Seeds a method gets at most: K * n."""
        return self.stages * self.stage_size


@dataclass(frozen=True)
class Comparison:
    """Is `first` (less its margin) larger or smaller than `second` on average? A rule 'A beats
    B by m' where higher is better is Comparison(A, B, m) decided 'larger'; where lower is
    better, Comparison(B, A, m) decided 'larger'."""

    first: str
    second: str
    margin: float = 0.0

    def __post_init__(self) -> None:
        if self.first == self.second:
            raise ValueError(f"a comparison needs two methods (got '{self.first}' twice)")
        if not math.isfinite(self.margin):
            raise ValueError(f"the margin must be a finite number (got {self.margin!r})")


@dataclass(frozen=True)
class ComparisonResult:
    """One comparison after the stages seen so far.

    status     'decided' (a difference was found), 'undecided' (none was, after all K stages) or
               'continue' (fewer than K stages seen and no difference found yet)
    direction  'larger' / 'smaller' (mean of first less margin, against second's) where decided,
               'equal' where undecided at K, None while it continues
    stage      the stage (1-based) it was decided at, or K where undecided; None while it goes on
    seeds      seeds of each method behind the verdict (stage * n), or seen so far
    difference mean(first) - margin - mean(second) over those seeds
    boundary   the least |difference of means| that would have decided it at its last stage
               (the boundary b_k / k); inf where the level left could decide nothing
    """

    comparison: Comparison
    status: Status
    direction: Direction | None
    stage: int | None
    seeds: int
    difference: float
    boundary: float


@dataclass(frozen=True)
class SequentialResult:
    """compare_sequential's answer: one ComparisonResult per comparison, in their order, and
    the stages judged."""

    design: Design
    comparisons: list[ComparisonResult]
    stages_done: int

    @property
    def finished(self) -> bool:
        """No comparison continues: each is decided, or undecided at K."""
        return all(r.status != "continue" for r in self.comparisons)


JUDGED_KINDS = ("absolute", "relative")


def cannot_judge(kind: str, statistic: str = "mean") -> str | None:
    """Why the adaptive test cannot judge a rule of this kind (a `pggbench check` rules table:
    absolute, relative, baseline) on this statistic over seeds, or None where it can."""
    if kind not in JUDGED_KINDS:
        return (
            f"a [[{kind}]] rule cannot be judged adaptively: the test judges "
            f"{' and '.join(f'[[{k}]]' for k in JUDGED_KINDS)} rules (a baseline run's seeds "
            "do not grow with the stages)"
            if kind == "baseline"
            else f"a [[{kind}]] rule cannot be judged adaptively: the test judges "
            f"{' and '.join(f'[[{k}]]' for k in JUDGED_KINDS)} rules"
        )
    if statistic != "mean":
        return (
            f"a rule on the {statistic} over seeds cannot be judged adaptively: the test reads "
            'the mean (statistic = "mean")'
        )
    return None


def comparison_for(method: str, beats: str, margin: float, higher_is_better: bool) -> Comparison:
    """The comparison whose 'larger' verdict means `method` beats `beats` by at least `margin`
    on average (a relative rule), and whose 'smaller' verdict means it does not."""
    if higher_is_better:
        return Comparison(method, beats, margin)
    return Comparison(beats, method, margin)


def _finite_values(method: str, values: Sequence[float] | np.ndarray) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{method}: the values must be one number per seed")
    if not np.all(np.isfinite(array)):
        raise ValueError(
            f"{method}: every value must be finite (a seed that never learned has no finite "
            "epochs_to_learned: give it a number, e.g. the epochs run plus one)"
        )
    return array


def _stage_splits(design: Design, stage: int, comparison: int) -> np.ndarray:
    """The B random splits of one comparison's values in stage `stage` (0-based) as weights
    (B, 2n): +1/n on the n values that play the first method, -1/n on the others; row 0 is the
    identity. A function of the design's seed, the stage and the comparison's place in the
    list only, so that a replay after an interruption sees the same."""
    n, paths = design.stage_size, design.permutations
    rng = np.random.default_rng([design.seed, stage, comparison])
    order = np.argsort(rng.random((paths, 2 * n)), axis=1)
    weights = np.where(order < n, 1.0 / n, -1.0 / n)
    weights[0] = np.r_[np.full(n, 1.0 / n), np.full(n, -1.0 / n)]
    return weights


def _boundary(maxima: np.ndarray, alive: np.ndarray, budget: float, paths: int) -> float:
    """The least value b such that the alive paths above b are at most budget * paths: the
    (m+1)-th largest alive maximum, m = floor(budget * paths); inf where m is below 0."""
    allowed = math.floor(budget * paths + 1e-9)
    if allowed < 0:
        return math.inf
    alive_maxima = np.sort(maxima[alive])[::-1]
    if allowed >= len(alive_maxima):  # cannot happen for alpha < 1; kept for safety
        return -math.inf
    return float(alive_maxima[allowed])


def compare_sequential(
    values: Mapping[str, Sequence[float] | np.ndarray],
    comparisons: Sequence[Comparison],
    design: Design,
) -> SequentialResult:
    """The comparisons judged by the design's procedure (Holm's step-down over AdaStop's tests,
    or AdaStop's joint test) on the values seen so far (per method, in the order the seeds came:
    the first n are stage 1, the next n stage 2, ...). Stages are judged in order while every
    comparison still undecided has the stage's values on both sides; values beyond what a stage
    needs are not read. The answer is a function of the values and the design only, so calling
    it again after each stage (or after an interruption) replays the same decisions."""
    if not comparisons:
        raise ValueError("give at least one comparison")
    if len(set(comparisons)) != len(comparisons):
        raise ValueError("each comparison must be given once")
    arrays = {}
    for c in comparisons:
        for method in (c.first, c.second):
            if method not in values:
                raise ValueError(f"no values for method '{method}' (have: {', '.join(values)})")
            if method not in arrays:
                arrays[method] = _finite_values(method, values[method])
    n, stages = design.stage_size, design.stages
    count = len(comparisons)
    # per comparison, per stage judged: the B paths' |T_c| (row 0 the observed); a stage is
    # judged while every comparison still open has its values on both sides
    paths_by_stage: list[list[np.ndarray]] = [[] for _ in comparisons]
    sums = np.zeros((design.permutations, count))
    outcome: dict[int, tuple[int, float]] = {}  # decided: (stage, signed T at that stage)
    last_bound = dict.fromkeys(range(count), math.inf)
    judge = _judge_holm if design.procedure == "holm" else _judge_adastop
    state: dict = {}
    stage = 0
    while stage < stages and len(outcome) < count:
        needed = (stage + 1) * n
        open_ids = [i for i in range(count) if i not in outcome]
        if any(
            len(arrays[comparisons[i].first]) < needed
            or len(arrays[comparisons[i].second]) < needed
            for i in open_ids
        ):
            break
        for i in open_ids:
            c = comparisons[i]
            block = np.r_[
                arrays[c.first][stage * n : needed] - c.margin,
                arrays[c.second][stage * n : needed],
            ]
            sums[:, i] += _stage_splits(design, stage, i) @ block
            paths_by_stage[i].append(np.abs(sums[:, i]))
        for i, (at, bound) in judge(design, stage, open_ids, paths_by_stage, state).items():
            if at is not None:
                outcome[i] = (at, float(np.sign(sums[0, i])))
            last_bound[i] = bound / (stage + 1)
        stage += 1
    results = []
    for i, c in enumerate(comparisons):
        if i in outcome:
            decided_at, sign = outcome[i]
            status: Status = "decided"
            direction_or_none: Direction | None = "larger" if sign > 0 else "smaller"
            at, seeds = decided_at + 1, (decided_at + 1) * n
        elif stage == stages:
            status, direction_or_none, at, seeds = "undecided", "equal", stages, stages * n
        else:
            status, direction_or_none, at, seeds = "continue", None, None, stage * n
        difference = (
            float(np.mean(arrays[c.first][:seeds]) - c.margin - np.mean(arrays[c.second][:seeds]))
            if seeds
            else math.nan
        )
        results.append(
            ComparisonResult(c, status, direction_or_none, at, seeds, difference, last_bound[i])
        )
    return SequentialResult(design, results, stage)


def _crossing(
    paths_by_stage: Sequence[np.ndarray], level: float, stages: int
) -> tuple[int | None, float]:
    """One comparison's group-sequential permutation test at `level`, spent linearly over
    `stages`, on the stages so far (|T| per path, row 0 observed): the first stage (0-based)
    at which the observed |T| is past the boundary, or None, and the boundary of the last
    stage looked at."""
    paths = len(paths_by_stage[0])
    alive = np.ones(paths, dtype=bool)
    spent = 0.0
    bound = math.inf
    for k, t in enumerate(paths_by_stage):
        bound = _boundary(t, alive, level * (k + 1) / stages - spent, paths)
        if t[0] > bound:
            return k, bound
        past = alive & (t > bound)
        spent += float(past.sum()) / paths
        alive &= ~past
    return None, bound


def _judge_holm(
    design: Design, stage: int, open_ids: list[int], paths_by_stage, state: dict
) -> dict[int, tuple[int | None, float]]:
    """Holm's step-down over each comparison's own test: with r comparisons not yet decided,
    each is tested at alpha / r on all its stages so far; those past their boundary are
    decided, the rest tested again at alpha / (r - decided), until none is. The closed test
    of Bonferroni group-sequential tests (Maurer and Bretz 2013): the family-wise error is at
    most alpha for any dependence between the comparisons, each test being exact."""
    verdicts: dict[int, tuple[int | None, float]] = {}
    remaining = list(open_ids)
    while remaining:
        level = design.alpha / len(remaining)
        crossed = []
        for i in remaining:
            at, bound = _crossing(paths_by_stage[i], level, design.stages)
            verdicts[i] = (stage if at is not None else None, bound)
            if at is not None:
                crossed.append(i)
        if not crossed:
            break
        remaining = [i for i in remaining if i not in crossed]
    return verdicts


def _judge_adastop(
    design: Design, stage: int, open_ids: list[int], paths_by_stage, state: dict
) -> dict[int, tuple[int | None, float]]:
    """AdaStop's joint step: the boundary of M = max over the open comparisons of |T_c| over
    the alive paths; the comparison with the largest observed |T| past it is decided and the
    boundary computed again over the rest, until none is past; then the alive paths past the
    last boundary die. `state` carries the alive paths and the level spent between stages."""
    paths = design.permutations
    alive = state.setdefault("alive", np.ones(paths, dtype=bool))
    spent = state.get("spent", 0.0)
    level = design.alpha * (stage + 1) / design.stages
    current = {i: paths_by_stage[i][-1] for i in open_ids}
    verdicts: dict[int, tuple[int | None, float]] = {}
    remaining = list(open_ids)
    while True:
        maxima = np.max(np.stack([current[i] for i in remaining], axis=1), axis=1)
        bound = _boundary(maxima, alive, level - spent, paths)
        for i in remaining:
            verdicts[i] = (None, bound)
        top = max(remaining, key=lambda i: current[i][0])
        if current[top][0] <= bound:
            break
        verdicts[top] = (stage, bound)
        remaining.remove(top)
        if not remaining:
            break
    if remaining:
        past = alive & (maxima > bound)
        state["spent"] = spent + float(past.sum()) / paths
        alive &= ~past
    return verdicts


@dataclass(frozen=True)
class IntervalResult:
    """A bound on one method's mean after the stages seen so far.

    status  'decided' (the interval lies on one side of the bound), 'undecided' (it did not by
            stage K) or 'continue'
    holds   whether the mean is within the bound, where decided; None otherwise
    stage   the stage (1-based) decided at, or K where undecided; None while it goes on
    seeds   seeds behind the verdict
    mean, low, high  the mean and the interval at that stage, of level 1 - alpha / K
    """

    status: Status
    holds: bool | None
    stage: int | None
    seeds: int
    mean: float
    low: float
    high: float


def repeated_interval(values: np.ndarray, design: Design) -> tuple[float, float, float]:
    """The mean of the values and its two-sided Student t interval at level 1 - alpha / K (one
    look's share of alpha under Bonferroni spending)."""
    count = len(values)
    mean = float(np.mean(values))
    spread = float(np.std(values, ddof=1)) if count > 1 else math.inf
    quantile = float(scipy_stats.t.ppf(1 - design.alpha / design.stages / 2, count - 1))
    half = quantile * spread / math.sqrt(count) if spread > 0 else 0.0
    return mean, mean - half, mean + half


def sequential_interval(
    values: Sequence[float] | np.ndarray,
    design: Design,
    at_most: float | None = None,
    at_least: float | None = None,
) -> IntervalResult:
    """Judge 'the mean is at most `at_most`' and/or 'at least `at_least`' on one method's values
    (in seed order, n a stage), stage by stage, with the repeated t interval: decided 'holds' once
    the interval lies inside the bounds, 'fails' once it lies wholly outside one of them."""
    if at_most is None and at_least is None:
        raise ValueError("give a bound: at_most, at_least or both")
    for name, bound in (("at_most", at_most), ("at_least", at_least)):
        if bound is not None and not math.isfinite(bound):
            raise ValueError(f"{name} must be a finite number (got {bound!r})")
    if at_most is not None and at_least is not None and at_least > at_most:
        raise ValueError(f"at_least ({at_least:g}) is above at_most ({at_most:g})")
    array = _finite_values("the method", values)
    n, stages = design.stage_size, design.stages
    mean = low = high = math.nan
    for stage in range(1, stages + 1):
        seeds = stage * n
        if len(array) < seeds:
            return IntervalResult("continue", None, None, (stage - 1) * n, mean, low, high)
        mean, low, high = repeated_interval(array[:seeds], design)
        inside = (at_most is None or high <= at_most) and (at_least is None or low >= at_least)
        outside = (at_most is not None and low > at_most) or (
            at_least is not None and high < at_least
        )
        if inside or outside:
            return IntervalResult("decided", inside, stage, seeds, mean, low, high)
    return IntervalResult("undecided", None, stages, stages * n, mean, low, high)


def seeds_needed(
    design: Design,
    comparisons: SequentialResult | None = None,
    intervals: Mapping[str, Sequence[IntervalResult]] | None = None,
) -> dict[str, int]:
    """Per method still read by a rule that continues: the seeds it should have after the next
    stage ((stages judged + 1) * n). A method absent from the answer needs no more seeds."""
    needed: dict[str, int] = {}
    if comparisons is not None:
        target = (comparisons.stages_done + 1) * design.stage_size
        for r in comparisons.comparisons:
            if r.status == "continue":
                needed[r.comparison.first] = target
                needed[r.comparison.second] = target
    for method, results in (intervals or {}).items():
        for bound in results:
            if bound.status == "continue":
                needed[method] = max(needed.get(method, 0), bound.seeds + design.stage_size)
    return needed


def guarantee_text(design: Design, kind: Literal["comparison", "bound"]) -> str:
    """The error guarantee behind a verdict, in words, for the report and `check`."""
    alpha = f"{design.alpha:g}"
    plan = f"{design.stages} stages of {design.stage_size} seeds"
    if kind == "comparison" and design.procedure == "adastop":
        return (
            f"AdaStop's joint test ({plan}): the chance that any comparison of the suite is "
            f"decided while its two methods perform the same is at most {alpha} asymptotically "
            "(measured up to 0.059 at 0.05 with 5 seeds a stage: docs/adaptive.md)"
        )
    if kind == "comparison":
        return (
            f"permutation tests under Holm's step-down ({plan}): the chance that any comparison "
            f"of the suite is decided while its two methods perform the same is at most {alpha}"
        )
    return (
        f"repeated {1 - design.alpha / design.stages:.4g} t intervals ({plan}): the chance that "
        f"any stage's interval misses the true mean is at most {alpha}, for near-normal values"
    )


def verdict_text(result: ComparisonResult | IntervalResult, design: Design) -> str:
    """One rule's verdict in words: decided or not, at which stage, with how many seeds."""
    if result.status == "continue":
        return f"undecided so far ({result.seeds} seeds a method); more seeds are needed"
    if result.status == "undecided":
        return (
            f"undecided at stage {design.stages} of {design.stages} "
            f"({result.seeds} seeds a method): no difference found"
            if isinstance(result, ComparisonResult)
            else f"undecided at stage {design.stages} of {design.stages} ({result.seeds} seeds)"
        )
    if isinstance(result, ComparisonResult):
        c = result.comparison
        margin = f" {'-' if c.margin >= 0 else '+'} {abs(c.margin):g}" if c.margin else ""
        return (
            f"decided at stage {result.stage} of {design.stages} ({result.seeds} seeds a "
            f"method): {c.first}{margin} is {result.direction} than {c.second}"
        )
    return (
        f"decided at stage {result.stage} of {design.stages} ({result.seeds} seeds): the bound "
        f"{'holds' if result.holds else 'fails'}"
    )
