"""Aggregation over seeds, and the tables a reader sees.

In the order the data flows:
  aggregate_curves        per task x series x epoch: mean, std (ddof=1), n of seeds
  seed_table              per task x series x seed (pggbench.stats.seed_results): final distance,
                          learned, AUC
  summarise,              per task x series, per pair of series, per series across tasks
  compare_series,
  aggregate_across_tasks
  pursued_goal_curves     the goal a strategy pursued, per cycle (or per epoch), over seeds
  coverage_notes          where fewer seeds stand behind a number than the series has
  summary_display,        the summary as text for the terminal (a rich table per task)
  summary_table
  results_display, ...    the report's tables as text, values with the task's unit: results,
                          intervals, pairs, seeds, wall time, budget, config, versions, commands

Statistics library: scipy (the Mann-Whitney U test) and a stratified percentile bootstrap, both
in pggbench/stats.py, which `pggbench check` shares; figures.py draws them as rliable does.
rliable implements both, but it pins arch<8; arch 7.2 fails at import with pandas 3 (pandas
changed deprecate_kwarg's signature) and arch 8 rejects the random_state=None that rliable
passes, so rliable cannot work beside this project's pandas. (A note for maintainers: the report
itself does not say so.)
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from pggbench.report.load import Dataset, status_counts
from pggbench.rundir import method_settings, printable, shown, upgraded_config
from pggbench.stats import (
    DEFAULT_REPS,
    Statistic,
    mann_whitney,
    probability_of_improvement,
    probability_of_improvement_ci,
    reported_statistics,
    seed_results,
    smallest_p,
    stratified_bootstrap_ci,
)

# -- aggregation over seeds (the statistics themselves: pggbench/stats.py) ------------------------


def aggregate_curves(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per (task, series, epoch): env steps, the number of seeds n, and the mean and standard
    deviation (ddof=1, the sample std; NaN for one seed) of final_distance, success_rate and
    train_final_distance (the training episodes', NaN where no seed recorded it).
    n_series is the most seeds any epoch of that series has: n < n_series marks an epoch that
    fewer seeds reached (a partial run)."""
    keys = [k for k in ("task", "series", "run", "method") if k in metrics.columns] + ["epoch"]
    grouped = metrics.groupby(keys, sort=False)
    curves = grouped.agg(
        env_steps=("env_steps", "mean"),
        n=("seed", "nunique"),
        final_distance_mean=("final_distance", "mean"),
        final_distance_std=("final_distance", lambda x: x.std(ddof=1)),
        success_rate_mean=("success_rate", "mean"),
        success_rate_std=("success_rate", lambda x: x.std(ddof=1)),
        train_final_distance_mean=("train_final_distance", "mean"),
        train_final_distance_std=("train_final_distance", lambda x: x.std(ddof=1)),
    ).reset_index()
    curves["n_series"] = curves.groupby(keys[:-1], sort=False)["n"].transform("max")
    return curves.sort_values(keys, kind="stable", key=_order_key(metrics, keys)).reset_index(
        drop=True
    )


def _order_key(reference: pd.DataFrame, keys: list[str]) -> Callable[[pd.Series], pd.Series]:
    """Sort task and series in their order of first appearance, numbers by value."""
    orders = {
        k: {v: i for i, v in enumerate(dict.fromkeys(reference[k]))}
        for k in keys
        if k in ("task", "series", "run", "method")
    }
    return lambda col: col.map(orders[col.name]) if col.name in orders else col


def seed_table(metrics: pd.DataFrame, cells: pd.DataFrame) -> pd.DataFrame:
    """seed_results per cell, sorted by task and series as they first appear, then by seed."""
    seeds = seed_results(metrics, cells)
    return seeds.sort_values(
        ["task", "series", "seed"], kind="stable", key=_order_key(cells, ["task", "series"])
    ).reset_index(drop=True)


def _final_set(group: pd.DataFrame) -> pd.DataFrame:
    """The seeds of a series that reached its last epoch: what final-epoch statistics are over."""
    final_epoch = group["epochs"].max()
    return group[(group["epochs"] == final_epoch) & (group["epochs"] > 0)]


def _median_with_never(values: pd.Series) -> float:
    # a seed that never learned counts as infinitely late, so the median says 'never' when half
    # or more of the seeds never learned, instead of quietly dropping them
    numbers = values.astype("Float64").fillna(math.inf).to_numpy(float)
    return float(np.median(numbers)) if numbers.size else math.nan


def interval_columns(prefix: str, statistic: Statistic) -> tuple[str, str, str]:
    """The columns of a reported statistic and its 95% CI in summary.csv (prefix
    final_distance) and across_tasks.csv (normalised_distance): final_distance_iqm,
    final_distance_iqm_ci_low, final_distance_iqm_ci_high. The mean's interval came first and
    keeps its shorter names (final_distance_ci_low), which readers of those files know."""
    point = f"{prefix}_{statistic.name}"
    interval = prefix if statistic.name == "mean" else point
    return point, f"{interval}_ci_low", f"{interval}_ci_high"


def _intervals(prefix: str, strata: list[np.ndarray], reps: int) -> dict[str, float]:
    """Each reported statistic of the pooled strata and its stratified bootstrap 95% CI, by
    interval_columns' names; NaN without a value."""
    pooled = np.concatenate(strata) if strata else np.array([])
    columns = {}
    for statistic in reported_statistics():
        point, low, high = interval_columns(prefix, statistic)
        columns[point] = float(statistic.function(pooled)) if pooled.size else math.nan
        columns[low], columns[high] = stratified_bootstrap_ci(strata, statistic.function, reps)
    return columns


def summarise(seeds: pd.DataFrame, reps: int = DEFAULT_REPS) -> pd.DataFrame:
    """Per (task, series) from seed_results(..., cells): status, the final-epoch distance (mean,
    std ddof=1, each reported statistic (stats.reported_statistics: the mean, the IQM) with its
    bootstrap CI), success rate, learned, epochs and env steps to learned (per seed, median,
    how many seeds), and the AUC."""
    keys = [k for k in ("task", "series", "run", "method") if k in seeds.columns]
    rows = []
    for values, group in seeds.groupby(keys, sort=False):
        final = _final_set(group).sort_values("seed")
        d = final["final_distance"].to_numpy(float)
        n = d.size
        threshold = (
            float(group["threshold"].dropna().iloc[0])
            if group["threshold"].notna().any()
            else math.nan
        )
        mean = float(d.mean()) if n else math.nan
        learned_epochs = final["epochs_to_learned"]
        rows.append(
            {
                **dict(zip(keys, values)),
                "status": status_counts(group["status"]) if "status" in group else "",
                "seeds": len(group),
                "final_epoch": int(final["epochs"].max()) if n else 0,
                "n": n,
                "final_env_steps": int(final["env_steps"].max()) if n else None,
                "final_distance_mean": mean,
                "final_distance_std": float(np.std(d, ddof=1)) if n > 1 else math.nan,
                # the mean's value stays where it is (a dict keeps a key's first place)
                **_intervals("final_distance", [d], reps),
                "success_rate_mean": float(final["success_rate"].mean()) if n else math.nan,
                "threshold": threshold,
                "learned": bool(mean < threshold) if n else False,
                "n_learned": int(learned_epochs.notna().sum()),
                "n_below_final": int(final["learned"].astype(bool).sum()),
                "epochs_to_learned": ", ".join(_never(v) for v in learned_epochs),
                "epochs_to_learned_median": _median_with_never(learned_epochs) if n else math.nan,
                "env_steps_to_learned_median": _median_with_never(final["env_steps_to_learned"])
                if n
                else math.nan,
                "auc_mean": float(final["auc"].mean()) if n else math.nan,
                "auc_std": float(np.std(final["auc"], ddof=1)) if n > 1 else math.nan,
            }
        )
    return pd.DataFrame(rows)


def compare_series(seeds: pd.DataFrame, reps: int = DEFAULT_REPS) -> pd.DataFrame:
    """Every pair of series within a task, on the final-epoch distance and on the AUC: the
    seed counts, P(A better than B) with its bootstrap CI, and the Mann-Whitney U test."""
    rows = []
    for task, in_task in seeds.groupby("task", sort=False):
        finals = {s: _final_set(g) for s, g in in_task.groupby("series", sort=False)}
        names = [s for s, f in finals.items() if len(f)]
        # A is the later series (the newer method, or the run after a change), B the earlier,
        # so P(A better) reads as "does the change help"
        for i, b in enumerate(names):
            for a in names[i + 1 :]:
                for metric in ("final_distance", "auc"):
                    x, y = finals[a][metric].to_numpy(float), finals[b][metric].to_numpy(float)
                    u, p = mann_whitney(x, y)
                    low, high = probability_of_improvement_ci(x, y, reps)
                    rows.append(
                        {
                            "task": task,
                            "a": a,
                            "b": b,
                            "metric": metric,
                            "epoch_a": int(finals[a]["epochs"].max()),
                            "epoch_b": int(finals[b]["epochs"].max()),
                            "n_a": x.size,
                            "n_b": y.size,
                            "median_a": float(np.median(x)),
                            "median_b": float(np.median(y)),
                            "p_a_better": probability_of_improvement(x, y),
                            "p_a_better_ci_low": low,
                            "p_a_better_ci_high": high,
                            "mann_whitney_u_a": u,
                            "p_value": p,
                            "smallest_possible_p": smallest_p(x.size, y.size),
                        }
                    )
    return pd.DataFrame(
        rows,
        columns=[
            "task",
            "a",
            "b",
            "metric",
            "epoch_a",
            "epoch_b",
            "n_a",
            "n_b",
            "median_a",
            "median_b",
            "p_a_better",
            "p_a_better_ci_low",
            "p_a_better_ci_high",
            "mann_whitney_u_a",
            "p_value",
            "smallest_possible_p",
        ],
    )


def aggregate_across_tasks(seeds: pd.DataFrame, reps: int = DEFAULT_REPS) -> pd.DataFrame:
    """Per series over all its tasks: the final distance divided by the task threshold (below 1
    is learned; unit-free, so tasks in metres and radians can be pooled), each reported
    statistic of it (the mean, the IQM) with its 95% stratified bootstrap CI (each task's seeds
    resampled on their own)."""
    rows = []
    for series, group in seeds.groupby("series", sort=False):
        strata = []
        for _, in_task in group.groupby("task", sort=False):
            final = _final_set(in_task)
            if len(final):
                strata.append((final["final_distance"] / final["threshold"]).to_numpy(float))
        if not strata:
            continue
        rows.append(
            {
                "series": series,
                "tasks": len(strata),
                "n": "+".join(str(len(s)) for s in strata),
                **_intervals("normalised_distance", strata, reps),
            }
        )
    return pd.DataFrame(rows)


def pursued_goal_curves(metrics: pd.DataFrame, cycles: pd.DataFrame) -> pd.DataFrame:
    """The goal a method's strategy pursued (PGG, HGG, MEGA, a plug-in's), as its distance to
    the original target, averaged over seeds.

    Per cycle from cycles.csv (pursued_goal_distance) for the series that record chosen goals
    (metrics pursued_goal_distance); per epoch from metrics.csv (the last cycle's goal) where a cell
    has no cycles.csv. Columns: task, series, run, method, source, epoch, cycle, env_steps, n,
    pursued_goal_distance_mean, pursued_goal_distance_std (ddof=1)."""
    chose = metrics.groupby("series", sort=False)["pursued_goal_distance"].apply(
        lambda x: x.notna().any()
    )
    choosing = [s for s, has in chose.items() if has]
    keys = ["task", "series", "run", "method"]
    parts = []
    with_cycles = cycles[cycles["series"].isin(choosing)].dropna(subset=["pursued_goal_distance"])
    # a cell's first cycle has no achieved goals to choose from, so it pursues the target
    # itself (distance 0): that is no point of the walk from the start to the target
    first = (
        (with_cycles["epoch"] == 1)
        & (with_cycles["cycle"] == 0)
        & (with_cycles["pursued_goal_distance"] == 0)
    )
    with_cycles = with_cycles[~first]
    covered = set(zip(with_cycles["series"], with_cycles["task"], with_cycles["seed"]))
    if len(with_cycles):
        parts.append(
            with_cycles.assign(source="cycles.csv").rename(
                columns={"pursued_goal_distance": "goal"}
            )
        )
    per_epoch = metrics[metrics["series"].isin(choosing) & metrics["pursued_goal_distance"].notna()]
    per_epoch = per_epoch[
        [k not in covered for k in zip(per_epoch["series"], per_epoch["task"], per_epoch["seed"])]
    ]
    if len(per_epoch):
        parts.append(
            per_epoch.assign(source="metrics.csv", cycle=-1).rename(
                columns={"pursued_goal_distance": "goal"}
            )
        )
    columns = keys + [
        "source",
        "epoch",
        "cycle",
        "env_steps",
        "n",
        "pursued_goal_distance_mean",
        "pursued_goal_distance_std",
    ]
    if not parts:
        return pd.DataFrame(columns=columns)
    joined = pd.concat(
        [p[keys + ["source", "seed", "epoch", "cycle", "env_steps", "goal"]] for p in parts],
        ignore_index=True,
    )
    grouped = (
        joined.groupby(keys + ["source", "epoch", "cycle"], sort=False)
        .agg(
            env_steps=("env_steps", "mean"),
            n=("seed", "nunique"),
            pursued_goal_distance_mean=("goal", "mean"),
            pursued_goal_distance_std=("goal", lambda x: x.std(ddof=1)),
        )
        .reset_index()
    )
    order = keys + ["source", "epoch", "cycle"]
    return grouped.sort_values(order, kind="stable", key=_order_key(metrics, order))[
        columns
    ].reset_index(drop=True)


def coverage_notes(curves: pd.DataFrame, summary: pd.DataFrame) -> list[str]:
    """Notes on numbers over fewer seeds or shorter training than the rest: a series whose n
    varies along its curve, and a task whose series end at different epochs."""
    notes = []
    for (task, series), c in curves.groupby(["task", "series"], sort=False):
        fewer = c[c["n"] < c["n_series"]]
        if len(fewer):
            notes.append(
                f"{task}, {series}: n varies along the curve ({int(c['n'].min())} to "
                f"{int(c['n'].max())} seeds); epochs {_ranges(fewer['epoch'])} average "
                "fewer seeds (hollow markers in the figures)"
            )
    for task, s in summary.groupby("task", sort=False):
        if s.loc[s["n"] > 0, "final_epoch"].nunique() > 1:
            ends = ", ".join(f"{a}: {b}" for a, b in zip(s["series"], s["final_epoch"]))
            notes.append(
                f"{task}: the series end at different epochs ({ends}); their final "
                "distances and AUCs are not over the same training"
            )
    return notes


def repeated_evaluation_notes(metrics: pd.DataFrame, rollouts: dict[str, object]) -> list[str]:
    """A note per task whose evaluations each run several episodes (rollouts: the task's
    test_rollouts) that all end at one distance: final_distance_std, their spread, under 1e-9 at
    every epoch of every cell. The start and the policy are then deterministic, so an evaluation
    is one trajectory repeated (and a seed's success rate 0 or 1, said where the data agree)."""
    notes = []
    for task, m in metrics.groupby("task", sort=False):
        n = rollouts.get(str(task))
        spread = m["final_distance_std"]
        if not isinstance(n, int) or n < 2 or not len(m) or spread.isna().any():
            continue
        if (spread <= 1e-9).all():
            binary = m["success_rate"].isin((0.0, 1.0)).all()
            notes.append(
                f"{task}: each evaluation's {n} episodes end at one distance (their std under "
                "1e-9 at every epoch of every seed): with a deterministic start and policy an "
                "evaluation is one trajectory repeated, so a seed's distance carries no "
                "evaluation noise" + (" and its success rate is 0 or 1" if binary else "")
            )
    return notes


def _ranges(values: pd.Series) -> str:
    """'3-5, 8' for epochs 3, 4, 5, 8."""
    numbers = sorted({int(v) for v in values})
    parts, start = [], numbers[0]
    for prev, cur in zip(numbers, numbers[1:] + [None]):
        if cur is None or cur != prev + 1:
            parts.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = cur
    return ", ".join(parts)


# -- the tables as text ---------------------------------------------------------------------------


def _fmt(value: object, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)) or value is pd.NA:
        return "n/a"
    if isinstance(value, float):
        if math.isinf(value):
            return "never"
        return f"{value:.{digits}f}"
    return str(value)


def _count(value: float) -> str:
    """An epoch or step count that may be a median between two seeds, or never."""
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        return "never"
    return str(int(value)) if float(value).is_integer() else f"{value:.1f}"


def _never(value: object) -> str:
    return "never" if pd.isna(value) else str(int(value))


def _pm(mean: float, std: float) -> str:
    if math.isnan(mean):
        return "n/a (no seed yet)"  # a method none of whose cells finished an epoch
    return f"{_fmt(mean)} ± {_fmt(std)}" if not math.isnan(std) else f"{_fmt(mean)} (one seed)"


def _with_ci(value: float, low: float, high: float) -> str:
    """'0.070 [0.050, 0.090]'; one 'n/a' without a seed, '0.070 (one seed)' with one."""
    if math.isnan(value):
        return "n/a"
    return f"{_fmt(value)} " + ("(one seed)" if math.isnan(low) else _ci(low, high))


def _ci(low: float, high: float, digits: int = 3) -> str:
    return "n/a (n<2)" if math.isnan(low) else f"[{_fmt(low, digits)}, {_fmt(high, digits)}]"


def _per_seed(row) -> str:
    """The per-seed epochs to learned, or one 'never' when no seed learned."""
    return "never" if row.n and not row.n_learned else row.epochs_to_learned


def unfinished_display(seeds: pd.DataFrame) -> pd.DataFrame:
    """The cells that are not done: task, method, seed, status, epochs so far, error."""
    unfinished = seeds[seeds["status"] != "done"]
    return pd.DataFrame(
        {
            "task": unfinished["task"],
            "method": unfinished["series"],
            "seed": unfinished["seed"],
            "status": unfinished["status"],
            "epochs": unfinished["epochs"],
            "error": unfinished["error"].fillna(""),
        }
    )


def _ci_heading(statistic: Statistic) -> str:
    return f"{statistic.label} [95% CI]"


def _beside_the_mean() -> list[Statistic]:
    # the summary's final distance is the mean (± std, its CI beside it): the other reported
    # statistics follow it, each a column
    return [s for s in reported_statistics() if s.name != "mean"]


def summary_display(summary: pd.DataFrame) -> pd.DataFrame:
    """The summary table as text, one row per task x series (report.md, report.html, and the
    terminal's summary_table)."""
    rows = []
    for r in summary.itertuples(index=False):
        rows.append(
            {
                "task": r.task,
                "method": r.series,
                "cells": r.status,
                "final epoch (n)": f"{r.final_epoch} ({r.n})",
                "final distance": _pm(r.final_distance_mean, r.final_distance_std),
                "95% CI": _ci(r.final_distance_ci_low, r.final_distance_ci_high),
                **{
                    _ci_heading(s): _with_ci(
                        *(getattr(r, c) for c in interval_columns("final_distance", s))
                    )
                    for s in _beside_the_mean()
                },
                "success": _fmt(r.success_rate_mean, 2),
                "learned": ("yes" if r.learned else "no") + f" (< {r.threshold:g})",
                "epochs to learned (median)": f"{_per_seed(r)} ({_count(r.epochs_to_learned_median)})",
                "env steps to learned (median)": _count(r.env_steps_to_learned_median),
                "seeds ever below threshold": f"{r.n_learned}/{r.n}",
                "AUC": _pm(r.auc_mean, r.auc_std),
            }
        )
    return pd.DataFrame(rows)


def terminal_columns() -> list[tuple[str, str]]:
    """The terminal's columns, from summary_display's: (its name, the terminal's)."""
    return [
        ("method", "method"),
        ("cells", "cells"),
        ("final epoch (n)", "epoch (n)"),
        ("final distance", "final distance"),
        *((_ci_heading(s), _ci_heading(s)) for s in _beside_the_mean()),
        ("success", "success"),
        ("learned", "learned (seeds ever below)"),
        ("epochs to learned (median)", "epochs to learned (median)"),
        ("AUC", "AUC"),
    ]


def summary_table(summary: pd.DataFrame):
    """The summary for the terminal: one rich Table per task, in a Group; its text is
    summary_display's, learned with the seeds ever below the threshold instead of it."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    if not len(summary):
        return Group()
    display = summary_display(summary).set_axis(summary.index)
    display["learned"] = [
        f"{'yes' if learned else 'no'} ({below})"
        for learned, below in zip(summary["learned"], display["seeds ever below threshold"])
    ]
    columns, tables = terminal_columns(), []
    for task, rows in summary.groupby("task", sort=False):
        thresholds = ", ".join(f"{t:g}" for t in rows["threshold"].dropna().unique())
        table = Table(
            title=f"{shown(task)} (threshold {thresholds}): final epoch, mean ± std "
            "(ddof=1) over n seeds",
            title_justify="left",
        )
        for _, column in columns:
            # Text, not str: '[0.01, 0.04]' and the like must never be read as rich markup
            table.add_column(Text(column), no_wrap=column in ("method", "cells", "final distance"))
        for values in display.loc[rows.index, [c for c, _ in columns]].itertuples(index=False):
            table.add_row(*(Text(printable(v)) for v in values))
        tables.append(table)
    return Group(*tables)


def across_tasks_display(across: pd.DataFrame) -> pd.DataFrame:
    """One row per series: tasks, seeds per task, each reported statistic of the normalised
    distance (the mean, the IQM) with its CI."""
    return pd.DataFrame(
        {
            "method": across["series"],
            "tasks": across["tasks"],
            "n": across["n"],
            **{
                _ci_heading(s): [
                    f"{_fmt(m)} {_ci(lo, hi)}"
                    for m, lo, hi in zip(
                        *(across[c] for c in interval_columns("normalised_distance", s))
                    )
                ]
                for s in reported_statistics()
            },
        }
    )


# -- the paper report's tables (report.md, report.html) -------------------------------------------


def _u(text: str, unit: str) -> str:
    """text with the unit after it, where the task has one."""
    return f"{text} {unit}" if unit else text


def _pm_unit(mean: float, std: float, unit: str) -> str:
    """'0.070 ± 0.020 m': mean ± std (ddof=1) with the unit."""
    if math.isnan(mean):
        return "n/a (no seed yet)"
    if math.isnan(std):
        return _u(_fmt(mean), unit) + " (one seed)"
    return _u(f"{_fmt(mean)} ± {_fmt(std)}", unit)


def _estimate(point: float, low: float, high: float, unit: str) -> str:
    """'0.070 m [0.050, 0.090]': a point estimate with its unit and 95% CI."""
    if math.isnan(point):
        return "n/a"
    return _u(_fmt(point), unit) + ("" if math.isnan(low) else f" {_ci(low, high)}")


def seed_count_note(n: int) -> str:
    """What a final-epoch statistic over n seeds can say, where little: '' from 4 seeds on."""
    if n == 0:
        return "no seed yet"
    if n == 1:
        return "one seed: no interval"
    if n == 2:
        return "fewer than 3 seeds: the interval is the two seeds' range, the IQM is the mean"
    if n == 3:
        return "IQM = mean (3 seeds: nothing to trim)"
    return ""


def results_display(summary: pd.DataFrame, unit: str) -> pd.DataFrame:
    """The compact results table of one task: per series the final epoch and its seeds, the final
    distance (mean ± std, unit), how many seeds end below the threshold, when they first got
    below it, and the AUC."""
    rows = []
    for r in summary.itertuples(index=False):
        below = (
            "n/a" if not r.n else f"{r.n_below_final} of {r.n} below {_u(f'{r.threshold:g}', unit)}"
        )
        first = (
            "n/a"
            if not r.n
            else (
                "never"
                if not r.n_learned
                else f"{_count(r.epochs_to_learned_median)} ({r.epochs_to_learned})"
            )
        )
        rows.append(
            {
                "method": r.series,
                "epoch": str(r.final_epoch) if r.n else "n/a",
                "seeds": f"{r.n}" if r.n == r.seeds else f"{r.n} of {r.seeds}",
                "final distance, mean ± std": _pm_unit(
                    r.final_distance_mean, r.final_distance_std, unit
                ),
                "seeds at final epoch": below,
                "first epoch below: median (per seed)": first,
                "AUC, mean ± std": _pm_unit(r.auc_mean, r.auc_std, unit),
            }
        )
    return pd.DataFrame(rows)


def intervals_display(summary: pd.DataFrame, unit: str) -> pd.DataFrame:
    """The numbers of the interval figure for one task: n, each reported statistic (the mean,
    the IQM) with its 95% CI, and what the seed count allows them to say."""
    return pd.DataFrame(
        {
            "method": summary["series"],
            "n": summary["n"],
            **{
                _ci_heading(s): [
                    _estimate(m, lo, hi, unit)
                    for m, lo, hi in zip(
                        *(summary[c] for c in interval_columns("final_distance", s))
                    )
                ]
                for s in reported_statistics()
            },
            "note": [seed_count_note(int(n)) for n in summary["n"]],
        }
    )


def comparison_note(row) -> str:
    """What a P(X better than Y) can say, where little: too few seeds, no spread, other epochs."""
    notes = []
    if min(row.n_a, row.n_b) < 3:
        notes.append(
            "fewer than 3 seeds on a side: P can take only a few values and its "
            "interval says little"
        )
    elif row.p_a_better_ci_low == row.p_a_better_ci_high:
        notes.append("zero-width interval: no resample mixed the seeds, which is not certainty")
    if row.epoch_a != row.epoch_b:
        notes.append(f"not the same training: epoch {row.epoch_a} against {row.epoch_b}")
    return "; ".join(notes)


def pairs_display(comparisons: pd.DataFrame) -> pd.DataFrame:
    """The numbers of the probability-of-improvement figure for one task: per pair and metric,
    P(X better than Y) with its CI, the Mann-Whitney test's p and the least p it can give."""
    return pd.DataFrame(
        {
            "X": comparisons["a"],
            "Y": comparisons["b"],
            "metric": comparisons["metric"].map({"final_distance": "final distance", "auc": "AUC"}),
            "n X / Y": [f"{a} / {b}" for a, b in zip(comparisons["n_a"], comparisons["n_b"])],
            "P(X better than Y) [95% CI]": [
                f"{_fmt(p, 2)} {_ci(lo, hi, 2)}"
                for p, lo, hi in zip(
                    comparisons["p_a_better"],
                    comparisons["p_a_better_ci_low"],
                    comparisons["p_a_better_ci_high"],
                )
            ],
            "Mann-Whitney p": comparisons["p_value"].map(_fmt),
            "smallest possible p": comparisons["smallest_possible_p"].map(_fmt),
            "note": [comparison_note(r) for r in comparisons.itertuples(index=False)],
        }
    )


def duration(seconds: float) -> str:
    """'56 s', '31.2 min', '3.4 h'."""
    if seconds is None or math.isnan(seconds):
        return "n/a"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def cell_wall_times(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per (task, series, seed): wall_time_s of the cell's last epoch (seconds since it started,
    training and evaluation), NaN where metrics.csv has none."""
    keys = ["task", "series", "seed"]
    if "wall_time_s" not in metrics.columns:
        return pd.DataFrame(columns=keys + ["wall_time_s"])
    last = metrics.sort_values("epoch").groupby(keys, sort=False).tail(1)
    return last[keys + ["wall_time_s"]].reset_index(drop=True)


def seeds_display(
    seeds: pd.DataFrame, unit: str = "", wall: pd.DataFrame | None = None
) -> pd.DataFrame:
    """One row per seed: status, epochs, final distance, success, when it first got below the
    threshold, AUC, and the cell's wall time."""
    if wall is not None and len(wall):
        times = dict(zip(zip(wall["task"], wall["series"], wall["seed"]), wall["wall_time_s"]))
        walls = [
            duration(times.get(k, math.nan))
            for k in zip(seeds["task"], seeds["series"], seeds["seed"])
        ]
    else:
        walls = ["n/a"] * len(seeds)
    return pd.DataFrame(
        {
            "method": seeds["series"],
            "seed": seeds["seed"],
            "status": seeds["status"],
            "epochs": seeds["epochs"],
            "env steps": seeds["env_steps"].map(_thousands),
            _u_header("final distance", unit): seeds["final_distance"].map(_fmt),
            "success": seeds["success_rate"].map(lambda v: _fmt(v, 2)),
            "first epoch below": seeds["epochs_to_learned"].map(_never),
            "env steps to below": seeds["env_steps_to_learned"].map(
                lambda v: "never" if pd.isna(v) else _thousands(v)
            ),
            _u_header("AUC", unit): seeds["auc"].map(_fmt),
            "wall time": walls,
        }
    )


def _thousands(value: object) -> str:
    return "n/a" if pd.isna(value) else f"{int(value):,}"


def _u_header(name: str, unit: str) -> str:
    return f"{name} ({unit})" if unit else name


def wall_time_display(seeds: pd.DataFrame, wall: pd.DataFrame) -> pd.DataFrame:
    """Per task x series: the cells' wall time (median and range per cell, and the sum), and how
    many cells are not done (their time is so far)."""
    times = seeds.merge(wall, on=["task", "series", "seed"], how="left")
    rows = []
    for (task, series), group in times.groupby(["task", "series"], sort=False):
        t = group["wall_time_s"].dropna().to_numpy(float)
        open_cells = int((group["status"] != "done").sum())
        rows.append(
            {
                "task": task,
                "method": series,
                "cells": len(group),
                "per cell: median (range)": "n/a"
                if not t.size
                else f"{duration(float(np.median(t)))} ({duration(float(t.min()))} to "
                f"{duration(float(t.max()))})",
                "total": duration(float(t.sum())) if t.size else "n/a",
                "note": f"{open_cells} not done: their time so far" if open_cells else "",
            }
        )
    return pd.DataFrame(rows)


def _config_value(value: object) -> str:
    if isinstance(value, list | tuple):
        return ", ".join(str(v) for v in value)
    if isinstance(value, dict):
        return ", ".join(f"{k}={v}" for k, v in value.items()) or "-"
    return str(value)


def _record_config(run) -> dict:
    return got if isinstance(got := run.record.get("config"), dict) else {}


def budget_display(data: Dataset) -> pd.DataFrame:
    """Per run x task, the planned budget from run.json: epochs, what an epoch is, env steps per
    epoch and per cell, learner updates per cell, evaluation episodes."""
    rows = []
    for run in data.runs:
        config = _record_config(run)
        tasks = got if isinstance(got := config.get("tasks"), dict) else {}
        specs = got if isinstance(got := config.get("task_specs"), dict) else {}
        for task in dict.fromkeys(run.cells["task"]):
            c = got if isinstance(got := tasks.get(task), dict) else {}
            try:
                epochs, cycles, rollouts, batches, tests = (
                    int(c[k]) for k in ("epochs", "cycles", "rollouts", "batches", "test_rollouts")
                )
            except (KeyError, TypeError, ValueError):
                continue  # a run.json without the resolved config: nothing to show
            try:
                length = int(specs[task]["env"]["episode_length"])
            except (KeyError, TypeError, ValueError):
                length = None
            per_epoch = cycles * rollouts * length if length else None
            row = {"run": run.id} if len(data.runs) > 1 else {}
            row.update(
                {
                    "task": task,
                    "epochs": epochs,
                    "an epoch": f"{cycles} cycles × {rollouts} episodes"
                    + (f" × {length} steps" if length else "")
                    + f", {batches} updates a cycle",
                    "env steps per epoch": f"{per_epoch:,}" if per_epoch else "n/a",
                    "env steps per cell": f"{per_epoch * epochs:,}" if per_epoch else "n/a",
                    "updates per cell": f"{cycles * batches * epochs:,}",
                    "evaluation": f"{tests} episodes an epoch",
                    "cells": status_counts(run.cells.loc[run.cells["task"] == task, "status"]),
                }
            )
            rows.append(row)
    return pd.DataFrame(rows)


def config_display(data: Dataset) -> pd.DataFrame:
    """The resolved training config (every hyperparameter) per run x task, from run.json: one
    row per setting, one column per run x task; then each method's own settings
    (method.NAME.KEY)."""
    columns: dict[str, dict] = {}
    for run in data.runs:
        config = upgraded_config(_record_config(run))  # an older run's PGG settings too
        tasks = got if isinstance(got := config.get("tasks"), dict) else {}
        for task in dict.fromkeys(run.cells["task"]):
            if isinstance(tasks.get(task), dict):
                name = task if len(data.runs) == 1 else f"{run.id}: {task}"
                columns[name] = {"preset": config.get("preset", ""), **tasks[task]}
                for method in dict.fromkeys(run.cells["method"]):  # each method's own
                    own = method_settings(config, task, method)
                    columns[name].update({f"method.{method}.{k}": v for k, v in own.items()})
    if not columns:
        return pd.DataFrame()
    settings = list(dict.fromkeys(k for c in columns.values() for k in c))
    return pd.DataFrame(
        {
            "setting": settings,
            **{
                name: [_config_value(c[k]) if k in c else "" for k in settings]
                for name, c in columns.items()
            },
        }
    )


VERSION_ORDER = (
    "python",
    "torch",
    "mujoco",
    "gymnasium",
    "gymnasium-robotics",
    "numpy",
    "pggbench",
    "rerun-sdk",
)


def versions_display(data: Dataset) -> pd.DataFrame:
    """Per run, from run.json: when, which code (git commit), the library versions and the host."""
    fields: dict[str, dict[str, str]] = {}

    def put(field: str, run_id: str, value: str) -> None:
        fields.setdefault(field, {})[run_id] = value

    for run in data.runs:
        r = run.record
        git = got if isinstance(got := r.get("git"), dict) else {}
        put("created", run.id, str(r.get("created", "")))
        put(
            "git commit",
            run.id,
            str(git.get("commit") or "not recorded")
            + (" (dirty: uncommitted changes)" if git.get("dirty") else ""),
        )
        versions = got if isinstance(got := r.get("versions"), dict) else {}
        for name in [v for v in VERSION_ORDER if v in versions] + [
            v for v in versions if v not in VERSION_ORDER
        ]:
            put(name, run.id, str(versions[name]))
        host = got if isinstance(got := r.get("host"), dict) else {}
        if host:
            put("host", run.id, ", ".join(f"{k} {v}" for k, v in host.items()))
        trained = run.cells.loc[run.cells["epochs"] > 0, "trained_on"].replace("", "not recorded")
        if len(trained):
            put(
                "cells trained on",
                run.id,
                "; ".join(
                    f"{machine}: {n} cell{'s' if n > 1 else ''}"
                    for machine, n in trained.value_counts(sort=False).items()
                ),
            )
        put("methods", run.id, ", ".join(dict.fromkeys(run.cells["label"])))
        put("seeds", run.id, ", ".join(str(s) for s in sorted(set(run.cells["seed"]))))
        put("cells", run.id, status_counts(run.cells["status"]))
        put("path", run.id, str(run.path))
    for name in ("python", "torch", "mujoco", "gymnasium-robotics", "pggbench"):
        if name not in fields:
            fields[name] = {}
    ids = [r.id for r in data.runs]
    return pd.DataFrame(
        {
            "recorded": list(fields),
            **{run_id: [fields[f].get(run_id, "not recorded") for f in fields] for run_id in ids},
        }
    )


def run_commands(data: Dataset) -> list[tuple[str, str]]:
    """(caption, command) per training session of each run: run.json's segments (the first
    `pggbench run` and each `--resume`, with the commit that trained it), or its command."""
    import shlex

    def text(command: object) -> str:
        if isinstance(command, list):
            return shlex.join(str(c) for c in command)
        return str(command) if command else ""

    out = []
    for run in data.runs:
        segments = run.record.get("segments")
        segments = (
            [s for s in segments if isinstance(s, dict)] if isinstance(segments, list) else []
        )
        if segments:
            for i, s in enumerate(segments):
                git = got if isinstance(got := s.get("git"), dict) else {}
                commit = str(git.get("commit") or "unknown")[:10] + (
                    " (dirty)" if git.get("dirty") else ""
                )
                what = "trained" if i == 0 else "resumed"
                cells = s.get("cells") if isinstance(s.get("cells"), list) else []
                out.append(
                    (
                        f"Run {run.id}, {what} {s.get('started', '')} on commit {commit}"
                        + (f" ({len(cells)} cells)" if cells else "")
                        + ":",
                        text(s.get("command")),
                    )
                )
        elif run.record.get("command"):
            git = got if isinstance(got := run.record.get("git"), dict) else {}
            commit = str(git.get("commit") or "unknown")[:10]
            out.append(
                (
                    f"Run {run.id}, created {run.record.get('created', '')} on commit {commit}:",
                    text(run.record.get("command")),
                )
            )
    return out
