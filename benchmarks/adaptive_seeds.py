"""What adaptive seeding (pggbench.adaptive, AdaStop) costs and guarantees, measured on a pool.

    .venv/bin/python benchmarks/adaptive_seeds.py RUN [RUN ...] [--task T] [--methods a,b,c] \
        [--metric final_distance] [--where last] [--alpha 0.05] [--stage-size 5] [--stages 3] \
        [--resamples 2000] [--permutations 2000] [--with-replacement] \
        [--out benchmarks/measurements/X.json]

RUN is a run directory whose cells trained many seeds of each method (the pool: e.g.
`pggbench run --task fetch-reach-far --methods ddpg,her,pgg --seeds 30 --preset quick`); each
seed's value is `pggbench check`'s own (check.seed_values on report.load_run: the metric at
epoch --where, by default the last any seed reached, over the seeds that reached it; epochs_to_learned of a seed that
never learned counts as the epochs run plus one). Each resample draws seeds from the pool as if
they arrived in stages, without replacement and in random order, and runs the adaptive test:

  null family   each method against itself: 2 K n of its seeds, dealt alternately to two copies,
                all such pairs in one family. The copies are exchangeable by construction, so any
                decision is an error: the family-wise error rate (FWER) is the share of
                resamples with one or more
  shared null   per method, three copies of it (3 K n seeds) and all three pairs: a family whose
                comparisons share a method, as a suite's do; its FWER per method
  real family   every pair of distinct methods, K n seeds each at most: the power of a pair is
                the share of resamples that decide it in the direction of the pool's means;
                seeds used are what the test drew before it stopped, per method
  fixed design  the same real family judged once (K = 1) with N seeds a method, for N = 2 ..
                K n: the least N whose power reaches the adaptive power on every pair

Prints one table and writes the numbers as JSON. The pool's seeds are finite: with 30 seeds a
method, K n is at most 15 for the null family; resamples of a small pool repeat seeds across
resamples (not within one), so the rates describe this pool, not the method's distribution.

--with-replacement draws every resample's seeds with replacement (a bootstrap of the pool), so
K n may exceed the pool: the planning use, a pilot pool's power at a K it cannot cover without
replacement, to fix K before the seeds that are judged are trained. The power it gives is the
pilot's (its differences taken as the truth), not a guarantee.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pggbench import report
from pggbench.adaptive import Comparison, Design, compare_sequential
from pggbench.check import HIGHER_IS_BETTER, seed_values

REPO = Path(__file__).resolve().parent.parent


def pool_values(
    runs: list[Path], task: str | None, methods: list[str] | None, metric: str, where: str | int
):
    """Per method, the pool's per-seed values of the metric (the runs' seeds together)."""
    loaded = [report.load_run(path) for path in runs]
    tasks = sorted({t for run in loaded for t in run.cells["task"].unique()})
    if task is None:
        if len(tasks) != 1:
            sys.exit(f"the runs hold tasks {', '.join(tasks)}: name one with --task")
        task = tasks[0]
    if methods is None:
        methods = sorted(
            {
                m
                for run in loaded
                for m in run.cells.loc[run.cells["task"] == task, "method"].unique()
            }
        )
    pool: dict[str, np.ndarray] = {}
    epochs: dict[str, int] = {}
    for method in methods:
        parts = []
        for run in loaded:
            got = seed_values(run, task, method, metric, where)
            if got is not None:
                values = got.values.copy()
                values[~np.isfinite(values)] = got.epoch + 1  # never learned: censored
                parts.append(values)
                epochs[method] = got.epoch
        if not parts:
            sys.exit(f"no seed of {task} {method} has a {metric}")
        pool[method] = np.concatenate(parts)
    return task, pool, epochs


def oriented(first: str, second: str, metric: str) -> Comparison:
    """The comparison whose 'larger' means `first` is better."""
    return Comparison(first, second) if metric in HIGHER_IS_BETTER else Comparison(second, first)


def seeds_used(result, design: Design) -> dict[str, int]:
    """Seeds each method drew: n times the last stage any of its comparisons was judged."""
    used: dict[str, int] = {}
    for r in result.comparisons:
        for m in (r.comparison.first, r.comparison.second):
            used[m] = max(used.get(m, 0), r.seeds)
    return used


def measure(
    pool,
    metric: str,
    design: Design,
    resamples: int,
    seed: int,
    replace: bool = False,
    null_only: bool = False,
) -> dict:
    rng = np.random.default_rng(seed)
    n, stages = design.stage_size, design.stages
    per_method = n * stages
    methods = list(pool)
    smallest = min(len(v) for v in pool.values())
    if per_method > smallest and not replace:
        sys.exit(
            f"{stages} stages x {n} = {per_method} seeds a method; the pool has {smallest}: "
            "lower --stages or --stage-size, or draw --with-replacement"
        )

    def draw(values: np.ndarray, count: int) -> np.ndarray:
        if replace:
            return rng.choice(values, size=count, replace=True)
        return rng.permutation(values)[:count]

    # else the null family is left out, and said so
    null_fits = replace or 2 * per_method <= smallest
    # the null family: each method against a copy of itself
    null_comparisons = [Comparison(f"{m}/1", f"{m}/2") for m in methods]
    null_errors = 0
    null_seeds = []
    for r in range(resamples if null_fits else 0):
        values = {}
        for m in methods:
            drawn = draw(pool[m], 2 * per_method)
            values[f"{m}/1"], values[f"{m}/2"] = drawn[0::2], drawn[1::2]
        design_r = Design(design.alpha, n, stages, design.permutations, seed + r, design.procedure)
        result = compare_sequential(values, null_comparisons, design_r)
        null_errors += any(x.status == "decided" for x in result.comparisons)
        null_seeds.append(sum(seeds_used(result, design).values()))
    # the shared null family, per method: three copies of it, all three pairs, each copy in two
    # of them, as the real family's methods are (where the disjoint family is exact for both
    # procedures, this one is where AdaStop's joint maximum is only asymptotic)
    shared_fits = replace or 3 * per_method <= smallest
    copies = [Comparison(f"/{i}", f"/{j}") for i, j in itertools.combinations(range(3), 2)]
    shared_errors = dict.fromkeys(methods, 0)
    for m in methods if shared_fits else []:
        for r in range(resamples):
            drawn = draw(pool[m], 3 * per_method)
            values = {f"/{i}": drawn[i::3] for i in range(3)}
            design_r = Design(
                design.alpha,
                n,
                stages,
                design.permutations,
                seed + 2 * resamples + r,
                design.procedure,
            )
            result = compare_sequential(values, copies, design_r)
            shared_errors[m] += any(x.status == "decided" for x in result.comparisons)
    # the real family: every pair of methods, oriented so that 'larger' is 'better'
    name = {}
    for a, b in [] if null_only else itertools.combinations(methods, 2):
        name[oriented(a, b, metric)] = f"{a} better than {b}"
    pairs = list(name)
    truth = {c: float(np.mean(pool[c.first]) - np.mean(pool[c.second])) for c in pairs}
    want = {c: ("larger" if d > 0 else "smaller") for c, d in truth.items()}
    hits = dict.fromkeys(pairs, 0)
    wrong = dict.fromkeys(pairs, 0)
    stages_at = {c: [] for c in pairs}
    used_total = []
    for r in range(resamples if pairs else 0):
        values = {m: draw(pool[m], per_method) for m in methods}
        design_r = Design(
            design.alpha, n, stages, design.permutations, seed + resamples + r, design.procedure
        )
        result = compare_sequential(values, pairs, design_r)
        for x in result.comparisons:
            if x.status == "decided":
                stages_at[x.comparison].append(x.stage)
                if x.direction == want[x.comparison]:
                    hits[x.comparison] += 1
                else:
                    wrong[x.comparison] += 1
        used_total.append(sum(seeds_used(result, design).values()))
    power = {c: hits[c] / resamples for c in pairs}
    # the fixed design: one stage of N seeds a method, the same family and alpha
    fixed_power: dict[int, dict[Comparison, float]] = {}
    for size in range(2, per_method + 1) if pairs else []:
        got = dict.fromkeys(pairs, 0)
        one = Design(design.alpha, size, 1, design.permutations, seed, design.procedure)
        for r in range(resamples):
            values = {m: draw(pool[m], size) for m in methods}
            result = compare_sequential(
                values,
                pairs,
                Design(one.alpha, size, 1, one.permutations, seed + 7 * r, one.procedure),
            )
            for x in result.comparisons:
                got[x.comparison] += x.direction == want[x.comparison]
        fixed_power[size] = {c: got[c] / resamples for c in pairs}
    matching = [
        size for size, p in fixed_power.items() if all(p[c] >= power[c] - 1e-12 for c in pairs)
    ]
    fixed_n = matching[0] if matching and pairs else None
    adaptive_mean = float(np.mean(used_total)) if used_total else math.nan
    return {
        "null_fwer": null_errors / resamples if null_fits else None,
        "null_fwer_se": math.sqrt(design.alpha * (1 - design.alpha) / resamples),
        "null_mean_seeds": float(np.mean(null_seeds)) if null_fits else None,
        "null_shared_fwer": (
            {m: shared_errors[m] / resamples for m in methods} if shared_fits else None
        ),
        "pairs": {
            name[c]: {
                "pool_difference": truth[c],
                "power": power[c],
                "wrong_direction": wrong[c] / resamples,
                "mean_stage_decided": float(np.mean(stages_at[c])) if stages_at[c] else None,
                "fixed_power_by_seeds": {str(s): fixed_power[s][c] for s in fixed_power},
            }
            for c in pairs
        },
        "adaptive_mean_seeds": adaptive_mean,
        "adaptive_mean_seeds_per_method": adaptive_mean / len(methods),
        "fixed_seeds_per_method_same_power": fixed_n,
        "fixed_seeds_total_same_power": None if fixed_n is None else fixed_n * len(methods),
        "max_seeds_per_method": per_method,
    }


def table(task: str, metric: str, pool, design: Design, resamples: int, got: dict) -> str:
    lines = [
        f"{task}, {metric}; pool {', '.join(f'{m} {len(v)}' for m, v in pool.items())} seeds; "
        f"alpha {design.alpha:g}, {design.stages} stages of {design.stage_size}, "
        f"{resamples} resamples, {design.permutations} permutations",
        "",
        "| pair | pool difference (positive: the first is better) | power | wrong way | mean stage decided | fixed power at same N |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    fixed_n = got["fixed_seeds_per_method_same_power"]
    for label, p in got["pairs"].items():
        stage = p["mean_stage_decided"]
        fixed = p["fixed_power_by_seeds"].get(str(fixed_n), math.nan) if fixed_n else math.nan
        lines.append(
            f"| {label} | {p['pool_difference']:.4g} | {p['power']:.3f} | "
            f"{p['wrong_direction']:.3f} | {'-' if stage is None else f'{stage:.2f}'} | "
            f"{fixed:.3f} |"
        )
    lines += [
        "",
        f"null family (each method against itself): FWER {got['null_fwer']:.4f} "
        f"(alpha {design.alpha:g}, binomial s.e. {got['null_fwer_se']:.4f})"
        if got["null_fwer"] is not None
        else f"null family left out: it needs {2 * got['max_seeds_per_method']} seeds a method",
        "shared null families (three copies of a method, all three pairs): FWER "
        + ", ".join(f"{m} {v:.4f}" for m, v in got["null_shared_fwer"].items())
        if got["null_shared_fwer"] is not None
        else f"shared null families left out: they need {3 * got['max_seeds_per_method']} seeds "
        "a method",
        "real family left out (--null-only)"
        if not got["pairs"]
        else f"real family: adaptive {got['adaptive_mean_seeds_per_method']:.2f} seeds a method on "
        f"average (at most {got['max_seeds_per_method']}); fixed design with the same power: "
        + (
            f"{fixed_n} seeds a method"
            if fixed_n is not None
            else f"none up to {got['max_seeds_per_method']} seeds a method"
        ),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--task")
    parser.add_argument("--methods", help="comma-separated (default: all the task's methods)")
    parser.add_argument("--metric", default="final_distance")
    parser.add_argument("--where", default="last", help="'last' or an epoch, as in check's rules")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--stage-size", type=int, default=5)
    parser.add_argument("--stages", type=int, default=3)
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--permutations", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--procedure", choices=["holm", "adastop"], default="holm")
    parser.add_argument(
        "--null-only",
        action="store_true",
        help="only the null families: their error rates to more resamples, without the power",
    )
    parser.add_argument(
        "--with-replacement",
        action="store_true",
        help="draw seeds with replacement (a bootstrap), so K n may exceed the pool: to plan K",
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    try:
        design = Design(
            args.alpha, args.stage_size, args.stages, args.permutations, args.seed, args.procedure
        )
    except ValueError as error:
        sys.exit(str(error))
    methods = args.methods.split(",") if args.methods else None
    where = "last" if args.where == "last" else int(args.where)
    task, pool, epochs = pool_values(args.runs, args.task, methods, args.metric, where)
    started = time.monotonic()
    got = measure(
        pool,
        args.metric,
        design,
        args.resamples,
        args.seed,
        args.with_replacement,
        args.null_only,
    )
    print(table(task, args.metric, pool, design, args.resamples, got))
    record = {
        "runs": [
            str(p.resolve().relative_to(REPO)) if p.resolve().is_relative_to(REPO) else str(p)
            for p in args.runs
        ],
        "task": task,
        "metric": args.metric,
        "where": where,
        "epochs": epochs,
        "pool_seeds": {m: len(v) for m, v in pool.items()},
        "alpha": design.alpha,
        "stage_size": design.stage_size,
        "stages": design.stages,
        "resamples": args.resamples,
        "permutations": design.permutations,
        "procedure": design.procedure,
        "seed": args.seed,
        "with_replacement": args.with_replacement,
        "seconds": round(time.monotonic() - started, 1),
        **got,
    }
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
