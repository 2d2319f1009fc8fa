"""`pggbench report`: tables, statistics and figures from run directories.

Only the plain files of the run-directory contract (runs/README.md) are read: run.json and, per
cell, config.json, metrics.csv and cycles.csv. Nothing here imports the training code, so a report
can be made wherever the files are, and from runs written by older versions, whose optional files
and columns may be missing.

In the order the data flows:
  resolve_run, latest_run, load_runs  run directories -> tidy DataFrames (per cell, epoch, cycle)
  aggregate_curves                    per task x series x epoch: mean, std (ddof=1), n of seeds
  seed_results (pggbench.stats)       per task x series x seed: final distance, learned, AUC
  summarise, compare_series,          per task x series, per pair of series, across tasks
  aggregate_across_tasks
  figure_distance, figure_success,    matplotlib figures (Agg canvas, no pyplot state)
  figure_pgg
  write_report                        report.md, report.html, CSVs, figures/, each file
                                      atomically; only files it wrote are ever replaced

A series is one method of one run: with several runs side by side (before and after a change)
the same method appears once per run.

Statistics library: scipy (the Mann-Whitney U test) and a stratified percentile bootstrap, both
in pggbench/stats.py, which `pggbench check` shares. rliable implements both, but it pins arch<8;
arch 7.2 fails at import with pandas 3 (pandas changed deprecate_kwarg's signature) and arch 8
rejects the random_state=None that rliable passes, so rliable cannot work beside this project's
pandas.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pggbench.rundir import (  # noqa: F401  (latest_run, resolve_run: report.<name> as before)
    RunFileError,
    one_line,
    latest_run,
    read_run,
    replacing,
    resolve_run,
    write_atomic,
)
from pggbench.stats import (  # noqa: F401  (first_learned, distance_auc: report.<name> as before)
    DEFAULT_REPS,
    distance_auc,
    first_learned,
    iqm,
    mann_whitney,
    probability_of_improvement,
    probability_of_improvement_ci,
    seed_results,
    smallest_p,
    stratified_bootstrap_ci,
)

REQUIRED_METRICS = ("epoch", "env_steps", "final_distance", "success_rate")
OPTIONAL_METRICS = ("pgg_goal_distance",)  # absent in non-PGG cells of older runs
CYCLE_COLUMNS = ("epoch", "cycle", "env_steps", "pursued_goal_distance")
# Okabe-Ito: distinguishable with the common colour-vision deficiencies. One fixed colour per
# method, so a method looks the same in every figure and every report.
METHOD_COLOURS = {"ddpg": "#D55E00", "her": "#0072B2", "pgg": "#009E73", "pgg-noher": "#CC79A7"}
SPARE_COLOURS = ("#E69F00", "#56B4E9", "#000000", "#F0E442")
RUN_LINESTYLES = ("-", "--", ":", "-.")  # the runs of a side-by-side report


# A run that cannot be reported (missing, empty or corrupt), one line: the run directory
# reader's error, so one `except` catches whatever a file of the run says is wrong.
ReportError = RunFileError


class CorruptFile(ReportError):
    """A run file that cannot be read as the contract says: `<path> is corrupt: <problem>`."""

    def __init__(self, path: Path, problem: str):
        super().__init__(f"{path} is corrupt: {problem}")
        self.path, self.problem = path, problem


# -- finding runs ---------------------------------------------------------------------------------

# -- loading --------------------------------------------------------------------------------------

@dataclass
class Run:
    """One run directory as tidy tables."""

    id: str
    path: Path
    record: dict
    cells: pd.DataFrame    # one row per cell of run.json
    metrics: pd.DataFrame  # one row per (cell, epoch)
    cycles: pd.DataFrame   # one row per (cell, cycle); empty where cycles.csv is missing
    notes: list[str] = field(default_factory=list)


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ReportError(f"{path} is corrupt: {one_line(err)}") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path} is corrupt: not a JSON object")
    return data


def _csv_problem(text: str) -> str | None:
    """What is wrong with a CSV file's structure, or None: every file of the contract is written
    whole, so a last line without its newline, a row with more or fewer fields than the header,
    an empty line or a repeated column name means the file is damaged."""
    if not text.endswith("\n"):
        return "its last line is cut short (no newline at the end)"
    rows = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(rows)
        if not any(header):
            return "line 1 (the header) is empty"
        seen: set[str] = set()
        for name in header:
            if name in seen:
                return f"the header names column '{name}' twice"
            seen.add(name)
        for row in rows:
            if not row:
                return f"line {rows.line_num} is empty"
            if len(row) != len(header):
                return f"line {rows.line_num} has {len(row)} fields, the header has {len(header)}"
    except csv.Error as err:
        return f"line {rows.line_num}: {one_line(err)}"
    return None


def read_csv_strict(path: Path) -> pd.DataFrame | None:
    """A CSV file of the run-directory contract: None when it does not exist, an empty frame
    (no columns) when it is empty (a cell before its first row), CorruptFile when it cannot be
    decoded or _csv_problem finds it damaged. Values are parsed by pandas as they always were;
    whether a column holds numbers is for the caller (numeric_column) to check."""
    if not path.is_file():
        return None
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise CorruptFile(path, one_line(err)) from None
    if not text.strip():
        return pd.DataFrame()
    problem = _csv_problem(text)
    if problem:
        raise CorruptFile(path, problem)
    try:
        return pd.read_csv(io.StringIO(text))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as err:
        raise CorruptFile(path, one_line(err)) from None


def numeric_column(frame: pd.DataFrame, column: str, path: Path, required: bool) -> pd.Series:
    """frame[column] as floats; CorruptFile naming the line when a value is not a number, or
    when required and a value is empty. The conversion is pandas' own (pd.to_numeric)."""
    values = frame[column]
    try:
        numbers = pd.to_numeric(values, errors="raise").astype(float)
    except (ValueError, TypeError):
        coerced = pd.to_numeric(values, errors="coerce")
        bad = np.flatnonzero(coerced.isna().to_numpy() & values.notna().to_numpy())
        where = f" (line {bad[0] + 2}: '{values.iloc[bad[0]]}')" if len(bad) else ""
        raise CorruptFile(path, f"a value in column '{column}' is not a number{where}") from None
    if required and numbers.isna().any():
        row = int(np.flatnonzero(numbers.isna())[0]) + 2  # 1-based, after the header
        raise CorruptFile(path, f"line {row} has no '{column}'")
    return numbers


def _read_metrics(path: Path) -> pd.DataFrame | None:
    """metrics.csv as numbers, or None when it does not exist (a cell that has not started)."""
    frame = read_csv_strict(path)
    if frame is None:
        return None
    if not len(frame.columns):  # a cell before its first epoch
        return pd.DataFrame({c: pd.Series(dtype=float)
                             for c in REQUIRED_METRICS + OPTIONAL_METRICS})
    missing = [c for c in REQUIRED_METRICS if c not in frame.columns]
    if missing:
        raise CorruptFile(path, f"no column '{missing[0]}'")
    for column in OPTIONAL_METRICS:
        if column not in frame.columns:
            frame[column] = np.nan
    frame = frame[list(REQUIRED_METRICS + OPTIONAL_METRICS)].copy()
    for column in frame.columns:
        frame[column] = numeric_column(frame, column, path, column in REQUIRED_METRICS)
    if len(frame) and not (np.diff(frame["epoch"].to_numpy()) > 0).all():
        raise CorruptFile(path, "its epochs do not increase")
    return frame


def _read_cycles(path: Path, last_epoch: float) -> tuple[pd.DataFrame | None, str | None]:
    """cycles.csv (optional) up to last_epoch, or None and why it was left out: a damaged file
    is left out with a note (the report falls back to metrics.csv), never read in part."""
    try:
        frame = read_csv_strict(path)
        if frame is None or not len(frame.columns):
            return None, None
        if any(c not in frame.columns for c in CYCLE_COLUMNS):
            return None, None  # an older layout without the pursued goal: nothing to plot
        frame = pd.DataFrame({c: numeric_column(frame, c, path, c != "pursued_goal_distance")
                              for c in CYCLE_COLUMNS})
    except CorruptFile as err:
        return None, f"{path} left out: {err.problem}"
    # the cell rewrites cycles.csv before metrics.csv, so a live cell's cycles can be an epoch ahead
    return frame[frame["epoch"] <= last_epoch], None


def _threshold(cell_config: dict | None, spec: object) -> float | None:
    for source in (cell_config.get("task_spec") if cell_config else None, spec):
        try:
            return float(source["goal"]["threshold"])  # type: ignore[index]
        except (TypeError, KeyError, ValueError):
            continue
    return None


def _distance_name(cell_config: dict | None, spec: object) -> str:
    for source in (cell_config.get("task_spec") if cell_config else None, spec):
        try:
            return str(source["goal"]["distance"])  # type: ignore[index]
        except (TypeError, KeyError):
            continue
    return ""


def load_run(run_dir: Path) -> Run:
    """Read one run directory; ReportError (one line) when it is missing, empty or corrupt."""
    record = read_run(run_dir)
    # the folder's name, which the contract makes the id too, and which is what the user sees
    # and types (a copied or renamed run keeps its old id inside run.json)
    run_id = run_dir.resolve().name
    config = record.get("config") if isinstance(record.get("config"), dict) else {}
    labels = config.get("method_labels") if isinstance(config.get("method_labels"), dict) else {}
    specs = config.get("task_specs") if isinstance(config.get("task_specs"), dict) else {}
    cells, metric_frames, cycle_frames, notes = [], [], [], []
    for cell in record["cells"]:
        folder = run_dir / str(cell["folder"])
        task, method, seed, status = str(cell["task"]), str(cell["method"]), cell["seed"], \
            str(cell["status"])
        cell_config = _read_json(folder / "config.json")
        metrics = _read_metrics(folder / "metrics.csv")
        if metrics is None and status == "done":
            raise ReportError(f"{folder / 'metrics.csv'} is missing, but run.json says the cell "
                              "is done")
        threshold = _threshold(cell_config, specs.get(task))
        if metrics is not None and len(metrics) and threshold is None:
            raise ReportError(f"{folder / 'config.json'} is missing or has no "
                              "task_spec.goal.threshold, so 'learned' cannot be judged")
        label = str(labels.get(method) or (cell_config or {}).get("method_label") or method)
        keys = {"run": run_id, "task": task, "method": method, "label": label, "seed": seed}
        epochs = 0 if metrics is None else len(metrics)
        cells.append({**keys, "status": status, "epochs": epochs, "threshold": threshold,
                      "distance": _distance_name(cell_config, specs.get(task)),
                      "folder": str(cell["folder"]), "error": str(cell.get("error") or "")})
        if epochs:
            metric_frames.append(metrics.assign(**keys, threshold=threshold))
            cycles, note = _read_cycles(folder / "cycles.csv", float(metrics["epoch"].max()))
            if note:
                notes.append(note)
            if cycles is not None and len(cycles):
                cycle_frames.append(cycles.assign(**keys))
    if not metric_frames:
        counts = _status_counts(pd.Series([c["status"] for c in cells], dtype=object))
        raise ReportError(f"run {run_id} ({run_dir}) has no finished epoch yet"
                          + (f" (cells: {counts})" if counts else " (no cells)"))
    key_columns = ["run", "task", "method", "label", "seed"]
    metrics = pd.concat(metric_frames, ignore_index=True)
    metrics = metrics[key_columns + list(REQUIRED_METRICS + OPTIONAL_METRICS) + ["threshold"]]
    for column in ("epoch", "env_steps"):
        metrics[column] = metrics[column].astype(int)
    cycles = (pd.concat(cycle_frames, ignore_index=True)[key_columns + list(CYCLE_COLUMNS)]
              if cycle_frames else pd.DataFrame(columns=key_columns + list(CYCLE_COLUMNS)))
    cells = pd.DataFrame(cells)
    cells["threshold"] = cells["threshold"].astype(float)  # None (no config.json yet) -> NaN
    return Run(run_id, run_dir, record, cells, metrics, cycles, notes)


def _status_counts(statuses: pd.Series) -> str:
    order = ["done", "running", "pending", "interrupted", "failed"]
    counts = statuses.value_counts()
    names = [s for s in order if s in counts] + sorted(s for s in counts.index if s not in order)
    return ", ".join(f"{counts[s]} {s}" for s in names)


@dataclass
class Dataset:
    """Several runs in one set of tables, with a `series` column: a method of a run."""

    runs: list[Run]
    cells: pd.DataFrame
    metrics: pd.DataFrame
    cycles: pd.DataFrame
    tasks: list[str]
    series: list[str]             # display names, in order: runs as given, methods as run
    series_method: dict[str, str]
    series_run: dict[str, str]
    notes: list[str]

    def series_of(self, task: str) -> list[str]:
        """The series that have cells in task, in order."""
        present = set(self.cells.loc[self.cells["task"] == task, "series"])
        return [s for s in self.series if s in present]


def load_runs(paths: Sequence[Path]) -> Dataset:
    """Read one or more run directories into a Dataset (ReportError on any bad one)."""
    resolved = [p.resolve() for p in paths]
    for i, p in enumerate(resolved):
        if p in resolved[:i]:
            raise ReportError(f"run {paths[i]} is given twice")
    runs = [load_run(p) for p in paths]
    ids = [r.id for r in runs]
    for i, run_id in enumerate(ids):
        if run_id in ids[:i]:
            raise ReportError(f"two runs are both called '{run_id}' ({runs[ids.index(run_id)].path}"
                              f" and {runs[i].path}); report them one at a time")
    # runs of different tasks (Figure 3's Easy and Hard runs) are one experiment: a method keeps
    # its plain label; runs sharing a task are put side by side, each method named with its run
    task_sets = [set(r.cells["task"]) for r in runs]
    several = any(a & b for i, a in enumerate(task_sets) for b in task_sets[i + 1:])
    series, series_method, series_run = [], {}, {}
    lookup: dict[tuple[str, str], str] = {}
    for run in runs:
        methods = list(dict.fromkeys(run.cells["method"]))
        labels = dict(zip(run.cells["method"], run.cells["label"]))
        for method in methods:
            name = f"{labels[method]} ({run.id})" if several else labels[method]
            if not several and series_method.get(name) == method:  # the same method, another task
                lookup[(run.id, method)] = name
                continue
            if name in series_method:  # two methods sharing a label: keep them apart
                name = f"{name} [{method}]"
            series.append(name)
            series_method[name], series_run[name] = method, run.id
            lookup[(run.id, method)] = name

    def with_series(frame: pd.DataFrame) -> pd.DataFrame:
        frame = frame.copy()
        frame.insert(0, "series", [lookup[k] for k in zip(frame["run"], frame["method"])])
        return frame

    cells = with_series(pd.concat([r.cells for r in runs], ignore_index=True))
    metrics = with_series(pd.concat([r.metrics for r in runs], ignore_index=True))
    cycles = pd.concat([r.cycles for r in runs if len(r.cycles)], ignore_index=True) \
        if any(len(r.cycles) for r in runs) else runs[0].cycles.iloc[0:0]
    cycles = with_series(cycles)
    tasks = list(dict.fromkeys(cells["task"]))
    notes = [n for r in runs for n in r.notes]
    for task in tasks:
        known = cells.loc[(cells["task"] == task) & cells["threshold"].notna(), "threshold"]
        if known.nunique() > 1:
            notes.append(f"task {task} has different thresholds across cells "
                         f"({', '.join(f'{t:g}' for t in sorted(known.unique()))}); each cell "
                         "is judged by its own")
        if len(known):  # cells that never started have no config.json: the task's threshold
            missing = (cells["task"] == task) & cells["threshold"].isna()
            cells.loc[missing, "threshold"] = known.iloc[0]
    return Dataset(runs, cells, metrics, cycles, tasks, series, series_method, series_run, notes)


def report_name(data: Dataset) -> str:
    """Default output folder name: the run id, or the run ids joined by '+'."""
    return "+".join(r.id for r in data.runs)


# -- aggregation over seeds (the statistics themselves: pggbench/stats.py) ------------------------

def aggregate_curves(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per (task, series, epoch): env steps, the number of seeds n, and the mean and standard
    deviation (ddof=1, the sample std; NaN for one seed) of final_distance and success_rate.
    n_series is the most seeds any epoch of that series has: n < n_series marks an epoch that
    fewer seeds reached (a partial run)."""
    keys = [k for k in ("task", "series", "run", "method") if k in metrics.columns] + ["epoch"]
    grouped = metrics.groupby(keys, sort=False)
    curves = grouped.agg(
        env_steps=("env_steps", "mean"), n=("seed", "nunique"),
        final_distance_mean=("final_distance", "mean"),
        final_distance_std=("final_distance", lambda x: x.std(ddof=1)),
        success_rate_mean=("success_rate", "mean"),
        success_rate_std=("success_rate", lambda x: x.std(ddof=1)),
    ).reset_index()
    curves["n_series"] = curves.groupby(keys[:-1], sort=False)["n"].transform("max")
    return curves.sort_values(keys, kind="stable", key=_order_key(metrics, keys)).reset_index(
        drop=True)


def _order_key(reference: pd.DataFrame, keys: list[str]) -> Callable[[pd.Series], pd.Series]:
    """Sort task and series in their order of first appearance, numbers by value."""
    orders = {k: {v: i for i, v in enumerate(dict.fromkeys(reference[k]))}
              for k in keys if k in ("task", "series", "run", "method")}
    return lambda col: col.map(orders[col.name]) if col.name in orders else col


def _final_set(group: pd.DataFrame) -> pd.DataFrame:
    """The seeds of a series that reached its last epoch: what final-epoch statistics are over."""
    final_epoch = group["epochs"].max()
    return group[(group["epochs"] == final_epoch) & (group["epochs"] > 0)]


def _median_with_never(values: pd.Series) -> float:
    # a seed that never learned counts as infinitely late, so the median says 'never' when half
    # or more of the seeds never learned, instead of quietly dropping them
    numbers = values.astype("Float64").fillna(math.inf).to_numpy(float)
    return float(np.median(numbers)) if numbers.size else math.nan


def summarise(seeds: pd.DataFrame, reps: int = DEFAULT_REPS) -> pd.DataFrame:
    """Per (task, series) from seed_results(..., cells): status, the final-epoch distance (mean,
    std ddof=1, bootstrap CIs of the mean and of the IQM), success rate, learned, epochs and env
    steps to learned (per seed, median, how many seeds), and the AUC."""
    keys = [k for k in ("task", "series", "run", "method") if k in seeds.columns]
    rows = []
    for values, group in seeds.groupby(keys, sort=False):
        final = _final_set(group).sort_values("seed")
        d = final["final_distance"].to_numpy(float)
        n = d.size
        threshold = float(group["threshold"].dropna().iloc[0]) if group["threshold"].notna().any() \
            else math.nan
        mean = float(d.mean()) if n else math.nan
        ci = stratified_bootstrap_ci([d], lambda x: x.mean(axis=1), reps)
        iqm_ci = stratified_bootstrap_ci([d], iqm, reps)
        learned_epochs = final["epochs_to_learned"]
        rows.append({
            **dict(zip(keys, values)),
            "status": _status_counts(group["status"]) if "status" in group else "",
            "seeds": len(group), "final_epoch": int(final["epochs"].max()) if n else 0,
            "n": n, "final_env_steps": int(final["env_steps"].max()) if n else None,
            "final_distance_mean": mean,
            "final_distance_std": float(np.std(d, ddof=1)) if n > 1 else math.nan,
            "final_distance_ci_low": ci[0], "final_distance_ci_high": ci[1],
            "final_distance_iqm": float(iqm(d)) if n else math.nan,
            "final_distance_iqm_ci_low": iqm_ci[0], "final_distance_iqm_ci_high": iqm_ci[1],
            "success_rate_mean": float(final["success_rate"].mean()) if n else math.nan,
            "threshold": threshold,
            "learned": bool(mean < threshold) if n else False,
            "n_learned": int(learned_epochs.notna().sum()),
            "epochs_to_learned": ", ".join(_never(v) for v in learned_epochs),
            "epochs_to_learned_median": _median_with_never(learned_epochs) if n else math.nan,
            "env_steps_to_learned_median":
                _median_with_never(final["env_steps_to_learned"]) if n else math.nan,
            "auc_mean": float(final["auc"].mean()) if n else math.nan,
            "auc_std": float(np.std(final["auc"], ddof=1)) if n > 1 else math.nan,
        })
    return pd.DataFrame(rows)


def _never(value: object) -> str:
    return "never" if pd.isna(value) else str(int(value))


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
            for a in names[i + 1:]:
                for metric in ("final_distance", "auc"):
                    x, y = finals[a][metric].to_numpy(float), finals[b][metric].to_numpy(float)
                    u, p = mann_whitney(x, y)
                    low, high = probability_of_improvement_ci(x, y, reps)
                    rows.append({
                        "task": task, "a": a, "b": b, "metric": metric,
                        "epoch_a": int(finals[a]["epochs"].max()),
                        "epoch_b": int(finals[b]["epochs"].max()),
                        "n_a": x.size, "n_b": y.size, "median_a": float(np.median(x)),
                        "median_b": float(np.median(y)),
                        "p_a_better": probability_of_improvement(x, y),
                        "p_a_better_ci_low": low, "p_a_better_ci_high": high,
                        "mann_whitney_u_a": u, "p_value": p,
                        "smallest_possible_p": smallest_p(x.size, y.size),
                    })
    return pd.DataFrame(rows, columns=[
        "task", "a", "b", "metric", "epoch_a", "epoch_b", "n_a", "n_b", "median_a", "median_b",
        "p_a_better", "p_a_better_ci_low", "p_a_better_ci_high", "mann_whitney_u_a", "p_value",
        "smallest_possible_p"])


def aggregate_across_tasks(seeds: pd.DataFrame, reps: int = DEFAULT_REPS) -> pd.DataFrame:
    """Per series over all its tasks: the final distance divided by the task threshold (below 1
    is learned; unit-free, so tasks in metres and radians can be pooled), its mean and IQM with
    95% stratified bootstrap CIs (each task's seeds resampled on their own)."""
    rows = []
    for series, group in seeds.groupby("series", sort=False):
        strata = []
        for _, in_task in group.groupby("task", sort=False):
            final = _final_set(in_task)
            if len(final):
                strata.append((final["final_distance"] / final["threshold"]).to_numpy(float))
        if not strata:
            continue
        pooled = np.concatenate(strata)
        mean_ci = stratified_bootstrap_ci(strata, lambda x: x.mean(axis=1), reps)
        iqm_ci = stratified_bootstrap_ci(strata, iqm, reps)
        rows.append({"series": series, "tasks": len(strata),
                     "n": "+".join(str(len(s)) for s in strata),
                     "normalised_distance_mean": float(pooled.mean()),
                     "normalised_distance_ci_low": mean_ci[0],
                     "normalised_distance_ci_high": mean_ci[1],
                     "normalised_distance_iqm": float(iqm(pooled)),
                     "normalised_distance_iqm_ci_low": iqm_ci[0],
                     "normalised_distance_iqm_ci_high": iqm_ci[1]})
    return pd.DataFrame(rows)


def pgg_goal_curves(metrics: pd.DataFrame, cycles: pd.DataFrame) -> pd.DataFrame:
    """The goal PGG pursued, as its distance to the original target, averaged over seeds.

    Per cycle from cycles.csv (pursued_goal_distance) for the series that record PGG goals
    (metrics pgg_goal_distance); per epoch from metrics.csv (the last cycle's goal) where a cell
    has no cycles.csv. Columns: task, series, run, method, source, epoch, cycle, env_steps, n,
    pursued_goal_distance_mean, pursued_goal_distance_std (ddof=1)."""
    pgg = metrics.groupby("series", sort=False)["pgg_goal_distance"].apply(
        lambda x: x.notna().any())
    pgg_series = [s for s, has in pgg.items() if has]
    keys = ["task", "series", "run", "method"]
    parts = []
    with_cycles = cycles[cycles["series"].isin(pgg_series)].dropna(subset=["pursued_goal_distance"])
    # a cell's first cycle has no achieved goals to choose from, so PGG pursues the target
    # itself (distance 0): that is no point of the walk from the start to the target
    first = (with_cycles["epoch"] == 1) & (with_cycles["cycle"] == 0) & \
        (with_cycles["pursued_goal_distance"] == 0)
    with_cycles = with_cycles[~first]
    covered = set(zip(with_cycles["series"], with_cycles["task"], with_cycles["seed"]))
    if len(with_cycles):
        parts.append(with_cycles.assign(source="cycles.csv")
                     .rename(columns={"pursued_goal_distance": "goal"}))
    per_epoch = metrics[metrics["series"].isin(pgg_series)
                        & metrics["pgg_goal_distance"].notna()]
    per_epoch = per_epoch[[k not in covered for k in
                           zip(per_epoch["series"], per_epoch["task"], per_epoch["seed"])]]
    if len(per_epoch):
        parts.append(per_epoch.assign(source="metrics.csv", cycle=-1)
                     .rename(columns={"pgg_goal_distance": "goal"}))
    columns = keys + ["source", "epoch", "cycle", "env_steps", "n", "pursued_goal_distance_mean",
                      "pursued_goal_distance_std"]
    if not parts:
        return pd.DataFrame(columns=columns)
    joined = pd.concat([p[keys + ["source", "seed", "epoch", "cycle", "env_steps", "goal"]]
                        for p in parts], ignore_index=True)
    grouped = joined.groupby(keys + ["source", "epoch", "cycle"], sort=False).agg(
        env_steps=("env_steps", "mean"), n=("seed", "nunique"),
        pursued_goal_distance_mean=("goal", "mean"),
        pursued_goal_distance_std=("goal", lambda x: x.std(ddof=1))).reset_index()
    order = keys + ["source", "epoch", "cycle"]
    return grouped.sort_values(order, kind="stable", key=_order_key(metrics, order))[
        columns].reset_index(drop=True)


# -- figures --------------------------------------------------------------------------------------

def series_styles(data: Dataset) -> dict[str, tuple[str, str]]:
    """(colour, line style) per series: the colour is the method's; the line style is the run's
    where a method appears in several runs (before and after a change), else solid."""
    spare = iter(SPARE_COLOURS * 4)
    colours = dict(METHOD_COLOURS)
    runs = [r.id for r in data.runs]
    methods = list(data.series_method.values())
    styles = {}
    for s in data.series:
        method = data.series_method[s]
        if method not in colours:
            colours[method] = next(spare)
        repeated = methods.count(method) > 1
        style = RUN_LINESTYLES[runs.index(data.series_run[s]) % 4] if repeated else "-"
        styles[s] = (colours[method], style)
    return styles


def _steps_formatter(value: float, _pos: object) -> str:
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _panels(n: int, width: float = 5.2, height: float = 3.7, cols: int | None = None):
    from matplotlib.figure import Figure

    cols = cols or min(n, 3)
    rows = math.ceil(n / cols)
    figure = Figure(figsize=(width * cols, height * rows), layout="constrained")
    axes = figure.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return figure, axes


def _n_label(series: str, n: pd.Series) -> str:
    low, high = int(n.min()), int(n.max())
    if low == high:
        return f"{series} (n={high})"
    return f"{series} (n={low}-{high}; o: fewer seeds)"


def _thresholds(data: Dataset, task: str) -> list[float]:
    known = data.cells.loc[data.cells["task"] == task, "threshold"].dropna()
    return sorted(known.unique())


def _distance_label(data: Dataset, task: str) -> str:
    names = data.cells.loc[data.cells["task"] == task, "distance"]
    names = [n for n in dict.fromkeys(names) if n]
    return "final distance" + (f" ({', '.join(names)})" if names else "")


def _epoch_axis(ax, frame: pd.DataFrame) -> None:
    """A top axis in epochs, where every series of the panel has the same env steps per epoch."""
    from matplotlib.ticker import MaxNLocator

    per_epoch = frame["env_steps"] / frame["epoch"]
    if len(per_epoch) and np.allclose(per_epoch, per_epoch.iloc[0]):
        steps = float(per_epoch.iloc[0])
        top = ax.secondary_xaxis("top", functions=(lambda s: s / steps, lambda e: e * steps))
        top.xaxis.set_major_locator(MaxNLocator(integer=True))
        top.set_xlabel("epoch")


def _curve(ax, x, mean, std, n, colour: str, style: str, label: str, band: bool = True) -> None:
    x, mean, std, n = (np.asarray(v, float) for v in (x, mean, std, n))
    ax.plot(x, mean, color=colour, linestyle=style, linewidth=1.8, label=label)
    if band and np.isfinite(std).any():
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.18, linewidth=0)
    fewer = n < n.max()
    if fewer.any():  # never let an average over fewer seeds pass for the full one
        ax.plot(x[fewer], mean[fewer], "o", color=colour, markerfacecolor="white",
                markersize=4, linestyle="none")


def _threshold_lines(ax, thresholds: list[float]) -> None:
    for t in thresholds:
        ax.axhline(t, color="0.3", linestyle=(0, (4, 3)), linewidth=1.0, zorder=1)
        ax.annotate(f"threshold {t:g}", (0.01, t), xycoords=("axes fraction", "data"),
                    xytext=(0, 2), textcoords="offset points", fontsize=8, color="0.3")


def _series_curves(ax, data: Dataset, task: str, in_task: pd.DataFrame, styles: dict, x: str,
                   metric: str, band: bool = True) -> None:
    """One curve per series of the task: the metric's mean over seeds (and its +-std band)."""
    for s in data.series_of(task):
        c = in_task[in_task["series"] == s]
        if len(c):
            _curve(ax, c[x], c[f"{metric}_mean"], c[f"{metric}_std"], c["n"], *styles[s],
                   _n_label(s, c["n"]), band=band)


def figure_distance(data: Dataset, curves: pd.DataFrame, x: str = "env_steps"):
    """Paper Fig. 3 style: per task, each series' mean final distance over seeds with a +-std
    band, the threshold line; x in env steps (with epochs on top) or in epochs."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    figure, axes = _panels(len(data.tasks))
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        _series_curves(ax, data, task, in_task, styles, x, "final_distance")
        _threshold_lines(ax, _thresholds(data, task))
        ax.set_title(task)
        ax.set_ylabel(_distance_label(data, task) + ", mean +- std")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        if x == "env_steps":
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
            _epoch_axis(ax, in_task)
        else:
            from matplotlib.ticker import MaxNLocator

            ax.set_xlabel("epoch")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return figure


def figure_success(data: Dataset, curves: pd.DataFrame):
    """Per task, each series' success rate (mean over seeds) against env steps."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    figure, axes = _panels(len(data.tasks))
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        # no band: a seed's success rate is mostly 0 or 1, the std says little more
        _series_curves(ax, data, task, in_task, styles, "env_steps", "success_rate", band=False)
        ax.set_title(task)
        ax.set_ylabel("success rate, mean over seeds")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        _epoch_axis(ax, in_task)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return figure


def figure_pgg(data: Dataset, goals: pd.DataFrame, curves: pd.DataFrame):
    """Per task with PGG series: left, the pursued goal's distance to the target (per cycle, or
    per epoch where only metrics.csv has it); right, the evaluation final distance."""
    from matplotlib.ticker import FuncFormatter

    tasks = [t for t in data.tasks if (goals["task"] == t).any()]
    styles = series_styles(data)
    figure, axes = _panels(2 * len(tasks), cols=2)
    for row, task in enumerate(tasks):
        left, right = axes[row]
        in_task = goals[goals["task"] == task]
        series = [s for s in data.series_of(task) if (in_task["series"] == s).any()]
        for s in series:
            g = in_task[in_task["series"] == s]
            # per source: per-cycle and per-epoch points of one series are separate curves
            for i, (_, part) in enumerate(g.groupby("source", sort=False)):
                _curve(left, part["env_steps"], part["pursued_goal_distance_mean"],
                       part["pursued_goal_distance_std"], part["n"], *styles[s],
                       _n_label(s, g["n"]) if i == 0 else "_nolegend_")
            c = curves[(curves["task"] == task) & (curves["series"] == s)]
            _curve(right, c["env_steps"], c["final_distance_mean"], c["final_distance_std"],
                   c["n"], *styles[s], _n_label(s, c["n"]))
        left.set_title(f"{task}: goal PGG pursues", fontsize=10)
        right.set_title(f"{task}: evaluation (original target)", fontsize=10)
        left.set_ylabel("pursued goal's distance to target")
        right.set_ylabel(_distance_label(data, task))
        right.sharey(left)
        for ax in (left, right):
            _threshold_lines(ax, _thresholds(data, task))
            ax.set_ylim(bottom=0)
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
    return figure


def _render(figure) -> dict[str, bytes]:
    """The PNG and SVG bytes of figure."""
    import matplotlib

    out = {}
    with matplotlib.rc_context({"svg.hashsalt": "pggbench", "svg.fonttype": "path"}):
        for kind in ("png", "svg"):
            buffer = io.BytesIO()
            # no dates in the files: a report of the same runs is the same bytes
            metadata = {"Date": None} if kind == "svg" else {"Software": None}
            figure.savefig(buffer, format=kind, dpi=130, metadata=metadata)
            out[kind] = buffer.getvalue()
    return out


# -- rendering ------------------------------------------------------------------------------------

@dataclass
class Block:
    """One piece of the report, rendered to Markdown and to HTML alike."""

    kind: str                      # h1, h2, h3, p, list, table, figure
    text: str = ""
    items: list[str] = field(default_factory=list)
    table: pd.DataFrame | None = None
    figure: str = ""               # figures/<figure>.png|svg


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


def _pm(mean: float, std: float) -> str:
    return f"{_fmt(mean)} +- {_fmt(std)}" if not math.isnan(std) else f"{_fmt(mean)} (one seed)"


def _ci(low: float, high: float, digits: int = 3) -> str:
    return "n/a (n<2)" if math.isnan(low) else f"[{_fmt(low, digits)}, {_fmt(high, digits)}]"


def _per_seed(row) -> str:
    """The per-seed epochs to learned, or one 'never' when no seed learned."""
    return "never" if row.n and not row.n_learned else row.epochs_to_learned


def summary_display(summary: pd.DataFrame) -> pd.DataFrame:
    """The summary table as text, one row per task x series (terminal, report.md, report.html)."""
    rows = []
    for r in summary.itertuples(index=False):
        rows.append({
            "task": r.task, "method": r.series, "cells": r.status,
            "final epoch (n)": f"{r.final_epoch} ({r.n})",
            "final distance": _pm(r.final_distance_mean, r.final_distance_std),
            "95% CI": _ci(r.final_distance_ci_low, r.final_distance_ci_high),
            "IQM [95% CI]": f"{_fmt(r.final_distance_iqm)} "
                            f"{_ci(r.final_distance_iqm_ci_low, r.final_distance_iqm_ci_high)}",
            "success": _fmt(r.success_rate_mean, 2),
            "learned": ("yes" if r.learned else "no") + f" (< {r.threshold:g})",
            "epochs to learned (median)":
                f"{_per_seed(r)} ({_count(r.epochs_to_learned_median)})",
            "env steps to learned (median)": _count(r.env_steps_to_learned_median),
            "seeds ever below threshold": f"{r.n_learned}/{r.n}",
            "AUC": _pm(r.auc_mean, r.auc_std),
        })
    return pd.DataFrame(rows)


def summary_table(summary: pd.DataFrame):
    """The summary for the terminal: one rich Table per task, in a Group."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    tables = []
    for task, rows in summary.groupby("task", sort=False):
        thresholds = ", ".join(f"{t:g}" for t in rows["threshold"].dropna().unique())
        table = Table(title=f"{task} (threshold {thresholds}): final epoch, mean +- std "
                      "(ddof=1) over n seeds", title_justify="left")
        for column in ("method", "cells", "epoch (n)", "final distance", "IQM [95% CI]",
                       "success", "learned (seeds ever below)", "epochs to learned (median)",
                       "AUC"):
            # Text, not str: '[0.01, 0.04]' and the like must never be read as rich markup
            table.add_column(Text(column), no_wrap=column in ("method", "cells", "final distance"))
        for r in rows.itertuples(index=False):
            table.add_row(*(Text(v) for v in (
                r.series, r.status, f"{r.final_epoch} ({r.n})",
                _pm(r.final_distance_mean, r.final_distance_std),
                f"{_fmt(r.final_distance_iqm)} "
                f"{_ci(r.final_distance_iqm_ci_low, r.final_distance_iqm_ci_high)}",
                _fmt(r.success_rate_mean, 2),
                f"{'yes' if r.learned else 'no'} ({r.n_learned}/{r.n})",
                f"{_per_seed(r)} ({_count(r.epochs_to_learned_median)})",
                _pm(r.auc_mean, r.auc_std))))
        tables.append(table)
    return Group(*tables)


def _seeds_display(seeds: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "method": seeds["series"], "seed": seeds["seed"], "status": seeds["status"],
        "epochs": seeds["epochs"], "env steps": seeds["env_steps"].map(_fmt),
        "final distance": seeds["final_distance"].map(_fmt),
        "success": seeds["success_rate"].map(lambda v: _fmt(v, 2)),
        "first epoch learned": seeds["epochs_to_learned"].map(_never),
        "env steps to learned": seeds["env_steps_to_learned"].map(
            lambda v: "never" if pd.isna(v) else str(int(v))),
        "AUC": seeds["auc"].map(_fmt),
    })


def _comparisons_display(comparisons: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "A": comparisons["a"], "B": comparisons["b"], "metric": comparisons["metric"],
        "epochs A/B": [f"{a}/{b}" for a, b in zip(comparisons["epoch_a"], comparisons["epoch_b"])],
        "n A/B": [f"{a}/{b}" for a, b in zip(comparisons["n_a"], comparisons["n_b"])],
        "median A / B": [f"{_fmt(a)} / {_fmt(b)}" for a, b in
                         zip(comparisons["median_a"], comparisons["median_b"])],
        "P(A better) [95% CI]": [f"{_fmt(p, 2)} {_ci(lo, hi, 2)}" for p, lo, hi in zip(
            comparisons["p_a_better"], comparisons["p_a_better_ci_low"],
            comparisons["p_a_better_ci_high"])],
        "Mann-Whitney p (two-sided)": comparisons["p_value"].map(_fmt),
        "smallest possible p": comparisons["smallest_possible_p"].map(_fmt),
    })


def _md_table(frame: pd.DataFrame) -> str:
    def cell(v: object) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(c) for c in frame.columns) + " |",
             "| " + " | ".join("---" for _ in frame.columns) + " |"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def render_markdown(blocks: list[Block]) -> str:
    """The blocks as Markdown, figures linked as figures/<name>.png."""
    out = []
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            out.append("#" * int(b.kind[1]) + " " + b.text)
        elif b.kind == "p":
            out.append(b.text)
        elif b.kind == "list":
            out.append("\n".join(f"- {item}" for item in b.items))
        elif b.kind == "table":
            out.append(_md_table(b.table))
        elif b.kind == "figure":
            out.append(f"![{b.text}](figures/{b.figure}.png)\n\n*{b.text}* "
                       f"([SVG](figures/{b.figure}.svg))")
    return "\n\n".join(out) + "\n"


HTML_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1400px; padding: 0 1em;
       color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.55em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; height: auto; }
figcaption { font-style: italic; color: #444; }
"""


def render_html(blocks: list[Block], figures: dict[str, dict[str, bytes]], title: str) -> str:
    """The blocks as one self-contained HTML file: figures inline as base64 SVG, no links out."""
    esc = html.escape
    out = [f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
           f"<title>{esc(title)}</title>\n<style>{HTML_STYLE}</style>\n</head>\n<body>"]
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            out.append(f"<{b.kind}>{esc(b.text)}</{b.kind}>")
        elif b.kind == "p":
            out.append(f"<p>{esc(b.text)}</p>")
        elif b.kind == "list":
            out.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in b.items) + "</ul>")
        elif b.kind == "table":
            head = "".join(f"<th>{esc(str(c))}</th>" for c in b.table.columns)
            body = "".join("<tr>" + "".join(f"<td>{esc(str(v))}</td>" for v in row) + "</tr>"
                           for row in b.table.itertuples(index=False))
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif b.kind == "figure":
            # a data URI keeps each SVG's internal ids apart, which inline <svg> would not
            data = base64.b64encode(figures[b.figure]["svg"]).decode("ascii")
            out.append(f"<figure><img alt=\"{esc(b.text)}\" "
                       f"src=\"data:image/svg+xml;base64,{data}\">"
                       f"<figcaption>{esc(b.text)}</figcaption></figure>")
    out.append("</body>\n</html>\n")
    return "\n".join(out)


# -- the report -----------------------------------------------------------------------------------

@dataclass
class Report:
    """Everything a report holds, computed from a Dataset."""

    data: Dataset
    curves: pd.DataFrame
    seeds: pd.DataFrame
    summary: pd.DataFrame
    comparisons: pd.DataFrame
    across_tasks: pd.DataFrame
    goals: pd.DataFrame
    notes: list[str]


def build_report(data: Dataset, reps: int = DEFAULT_REPS) -> Report:
    """Compute the report's tables from a Dataset (no files written)."""
    curves = aggregate_curves(data.metrics)
    seeds = seed_results(data.metrics, data.cells)
    seeds = seeds.sort_values(["task", "series", "seed"], kind="stable",
                              key=_order_key(data.cells, ["task", "series"])).reset_index(drop=True)
    summary = summarise(seeds, reps)
    comparisons = compare_series(seeds, reps)
    across = aggregate_across_tasks(seeds, reps) if len(data.tasks) > 1 else pd.DataFrame()
    goals = pgg_goal_curves(data.metrics, data.cycles)
    notes = list(data.notes)
    for (task, series), c in curves.groupby(["task", "series"], sort=False):
        fewer = c[c["n"] < c["n_series"]]
        if len(fewer):
            notes.append(f"{task}, {series}: n varies along the curve ({int(c['n'].min())} to "
                         f"{int(c['n'].max())} seeds); epochs {_ranges(fewer['epoch'])} average "
                         "fewer seeds (hollow markers in the figures)")
    for task, s in summary.groupby("task", sort=False):
        if s.loc[s["n"] > 0, "final_epoch"].nunique() > 1:
            ends = ", ".join(f"{a}: {b}" for a, b in zip(s["series"], s["final_epoch"]))
            notes.append(f"{task}: the series end at different epochs ({ends}); their final "
                         "distances and AUCs are not over the same training")
    return Report(data, curves, seeds, summary, comparisons, across, goals, notes)


def _ranges(values: pd.Series) -> str:
    """'3-5, 8' for epochs 3, 4, 5, 8."""
    numbers = sorted({int(v) for v in values})
    parts, start = [], numbers[0]
    for prev, cur in zip(numbers, numbers[1:] + [None]):
        if cur is None or cur != prev + 1:
            parts.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = cur
    return ", ".join(parts)


def _run_rows(data: Dataset) -> pd.DataFrame:
    rows = []
    for run in data.runs:
        config = run.record.get("config") if isinstance(run.record.get("config"), dict) else {}
        git = run.record.get("git") if isinstance(run.record.get("git"), dict) else {}
        commit = str(git.get("commit") or "unknown")[:10] + (" (dirty)" if git.get("dirty") else "")
        rows.append({
            "run": run.id, "created": str(run.record.get("created", "")),
            "preset": str(config.get("preset", "")),
            "tasks": ", ".join(dict.fromkeys(run.cells["task"])),
            "methods": ", ".join(dict.fromkeys(run.cells["label"])),
            "seeds": ", ".join(str(s) for s in sorted(set(run.cells["seed"]))),
            "cells": _status_counts(run.cells["status"]), "commit": commit,
            "path": str(run.path),
        })
    return pd.DataFrame(rows)


def report_blocks(report: Report, reps: int, figure_names: list[str]) -> list[Block]:
    """The report's content, in reading order."""
    data = report.data
    title = TITLE + " + ".join(r.id for r in data.runs)
    blocks = [Block("h1", title),
              Block("p", "Made by `pggbench report` from the run directories below, reading "
                    "only their files (run.json, config.json, metrics.csv, cycles.csv). Lower "
                    "distance is better."),
              Block("h2", "Runs"), Block("table", table=_run_rows(data))]
    unfinished = report.seeds[report.seeds["status"] != "done"]
    if len(unfinished):
        blocks += [Block("h2", "Cells not done"),
                   Block("p", "Reported with what they wrote so far; their epochs count only "
                         "where the tables and curves show their seed in n."),
                   Block("table", table=pd.DataFrame({
                       "task": unfinished["task"], "method": unfinished["series"],
                       "seed": unfinished["seed"], "status": unfinished["status"],
                       "epochs": unfinished["epochs"],
                       "error": unfinished["error"].fillna("")}))]
    blocks += [Block("h2", "Summary"), Block("table", table=summary_display(report.summary)),
               Block("h2", "How to read it"), Block("list", items=[
        "mean +- std are over seeds; std is the sample standard deviation (ddof=1), n/a for one "
        "seed. n is the number of seeds behind a number.",
        "final epoch: the last epoch a series reached; the final-epoch numbers are over the "
        "seeds that reached it (n), so a running or failed cell never drags the mean to an "
        "earlier epoch.",
        "learned: the mean final distance at the final epoch is below the task threshold "
        "(task_spec.goal.threshold in each cell's config.json). A seed's epochs (env steps) to "
        "learned: its first epoch whose final_distance is below the threshold. The median "
        "counts a seed that never learned as infinitely late ('never' when half or more never "
        "did).",
        "AUC (sample efficiency): the mean of final_distance over epochs 1..E, i.e. the area "
        "under the distance-against-epoch curve divided by E (epochs have equal env steps, so "
        "it is also the area against env steps over the total env steps). In the task's "
        "distance unit; lower means nearer the target sooner.",
        f"95% CI: percentile bootstrap with {reps} resamples, the seeds of each task resampled "
        "with replacement on their own (stratified), of the mean and of the IQM (interquartile "
        "mean: the mean after cutting floor(n/4) seeds off each end, so it equals the mean for "
        "fewer than 4 seeds). A bootstrap can only recombine the seeds there are: with 3 seeds "
        "the intervals are rough.",
        "Comparisons: P(A better) is the probability that a random seed of A ends nearer the "
        "target (or has the smaller AUC) than a random seed of B, ties counting half, with a "
        "bootstrap CI; the Mann-Whitney U test (scipy.stats.mannwhitneyu, two-sided, exact for "
        "small samples without ties) gives p. 'smallest possible p' is the least p the test can "
        "give with these seed counts (0.1 for 3 against 3).",
        "Statistics: scipy and a bootstrap written in pggbench; rliable was not used because "
        "its pinned arch<8 fails at import with pandas 3 (and arch 8 breaks rliable's "
        "bootstrap).",
    ])]
    for task in data.tasks:
        thresholds = ", ".join(f"{t:g}" for t in _thresholds(data, task))
        blocks += [Block("h2", f"Task {task}"),
                   Block("p", f"threshold {thresholds}; {_distance_label(data, task)}."),
                   Block("h3", "Seeds"),
                   Block("table", table=_seeds_display(report.seeds[report.seeds["task"] == task]))]
        compared = report.comparisons[report.comparisons["task"] == task]
        if len(compared):
            blocks += [Block("h3", "Comparisons (final epoch of each series)"),
                       Block("table", table=_comparisons_display(compared))]
    if len(report.across_tasks):
        a = report.across_tasks
        blocks += [Block("h2", "Across tasks"),
                   Block("p", "Final distance divided by the task threshold (below 1: learned), "
                         "pooled over tasks; CIs by the stratified bootstrap (each task's seeds "
                         "resampled on their own). n: seeds per task."),
                   Block("table", table=pd.DataFrame({
                       "method": a["series"], "tasks": a["tasks"], "n": a["n"],
                       "mean [95% CI]": [f"{_fmt(m)} {_ci(lo, hi)}" for m, lo, hi in zip(
                           a["normalised_distance_mean"], a["normalised_distance_ci_low"],
                           a["normalised_distance_ci_high"])],
                       "IQM [95% CI]": [f"{_fmt(m)} {_ci(lo, hi)}" for m, lo, hi in zip(
                           a["normalised_distance_iqm"], a["normalised_distance_iqm_ci_low"],
                           a["normalised_distance_iqm_ci_high"])]}))]
    captions = {
        "distance_steps": "Final distance to the original target against env steps (epochs on "
                          "top): mean over seeds, band +- std (ddof=1), dashed line the "
                          "threshold. Data: curves.csv.",
        "distance_epochs": "The same against epochs. Data: curves.csv.",
        "success": "Success rate (share of evaluation episodes ending below the threshold), "
                   "mean over seeds. Data: curves.csv.",
        "pgg_goals": "PGG's goal progression: left, the distance from the goal PGG pursued to "
                     "the original target (per cycle; 0 at the first cycle, when PGG pursues the "
                     "target itself); right, the evaluation final distance. Data: "
                     "pgg_goals.csv, curves.csv.",
    }
    blocks.append(Block("h2", "Figures"))
    for name in figure_names:
        blocks.append(Block("figure", captions[name], figure=name))
    if "pgg_goals" not in figure_names:
        blocks.append(Block("p", "No PGG goal figure: no series recorded a PGG goal."))
    if report.notes:
        blocks += [Block("h2", "Notes"), Block("list", items=report.notes)]
    blocks += [Block("h2", "Files"), Block("p", "summary.csv (the summary, one row per task x "
                     "method), seeds.csv (per seed), comparisons.csv, curves.csv (per epoch: "
                     "mean, std, n), pgg_goals.csv, across_tasks.csv (several tasks only), "
                     "figures/*.png and *.svg; see reports/README.md.")]
    return blocks


@dataclass
class Written:
    """Where a report went, and its summary for the terminal."""

    out: Path
    summary: pd.DataFrame
    files: list[str]


MANIFEST = ".pggbench-report.json"  # in the report folder: the files pggbench report wrote
FIGURES = ("distance_steps", "distance_epochs", "success", "pgg_goals")
# what a report folder held before the manifest: such a folder is known by its report.md title
LEGACY_FILES = ("report.md", "report.html", "summary.csv", "seeds.csv", "comparisons.csv",
                "curves.csv", "pgg_goals.csv", "across_tasks.csv",
                *(f"figures/{name}.{kind}" for name in FIGURES for kind in ("png", "svg")))
TITLE = "pggbench report: "
# pggbench view's default output (reports/<run-id>/view.rrd) may share the folder
OTHER_PGGBENCH_FILES = ("view.rrd",)


def _manifest_files(path: Path) -> set[str]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise CorruptFile(path, one_line(err)) from None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise CorruptFile(path, "no 'files' list of names")
    for name in files:
        parts = Path(name).parts
        if not parts or Path(name).is_absolute() or ".." in parts or name == MANIFEST:
            raise CorruptFile(path, f"'{name}' is not a file inside the report folder")
    return set(files)


def _is_legacy_report(out: Path) -> bool:
    try:
        with open(out / "report.md", encoding="utf-8") as f:
            return f.readline().startswith(f"# {TITLE}")
    except (OSError, UnicodeDecodeError):
        return False


def earlier_report_files(out: Path) -> set[str]:
    """The files (relative names) an earlier pggbench report wrote in out: those its manifest
    lists, or for a report from before the manifest (report.md titled by pggbench) the names
    such a report had. ReportError when out is not a folder, or holds files but is not a
    report: a report folder is never one that holds someone else's files alone."""
    if not out.exists() and not out.is_symlink():
        return set()
    if not out.is_dir():
        raise ReportError(f"{out} exists and is not a folder; choose another --out")
    if (out / MANIFEST).exists():
        return _manifest_files(out / MANIFEST)
    if _is_legacy_report(out):
        return {name for name in LEGACY_FILES if (out / name).is_file()}
    others = sorted(p.name for p in out.iterdir() if p.name not in OTHER_PGGBENCH_FILES)
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        raise ReportError(f"{out} holds files that pggbench report did not write ({shown}) and "
                          "is not a pggbench report; choose another --out")
    return set()


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive lock on folder, so two reports into one folder take turns."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _is_there(path: Path) -> bool:
    return path.exists() or path.is_symlink()


def _real(path: Path, kind: str) -> bool:
    """path is a plain file (kind 'file') or folder ('dir'), not a link to one."""
    return not path.is_symlink() and (path.is_file() if kind == "file" else path.is_dir())


def _write_file(path: Path, content: str | bytes) -> None:
    if isinstance(content, str):
        write_atomic(path, content)
        return
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(content)
        f.flush()
        os.fsync(f.fileno())


def _write_manifest(out: Path, files: set[str]) -> None:
    write_atomic(out / MANIFEST, json.dumps({"written_by": "pggbench report",
                                             "files": sorted(files)}, indent=2) + "\n")


def write_report(data: Dataset, out: Path, reps: int = DEFAULT_REPS) -> Written:
    """Compute the report and write it to out, file by file.

    The whole report is computed and rendered before anything is written, so a failure leaves
    out as it was. Each file is written under a unique temporary name and renamed into place
    (a reader sees the old file or the new one), and the manifest out/.pggbench-report.json
    lists the files written. Only files an earlier report wrote (earlier_report_files) are ever
    replaced or removed: a stale one (an earlier report had it, this one has not) is removed,
    anything else in out is left alone, and a file this report would write that no report
    wrote stops it (ReportError) before it writes anything.
    """
    earlier_report_files(out)  # refuse a folder that is not a report before the work
    report = build_report(data, reps)
    contents: dict[str, str | bytes] = {}
    figures: dict[str, dict[str, bytes]] = {}
    for name, make in (("distance_steps", lambda: figure_distance(data, report.curves)),
                       ("distance_epochs", lambda: figure_distance(data, report.curves, x="epoch")),
                       ("success", lambda: figure_success(data, report.curves)),
                       ("pgg_goals", lambda: figure_pgg(data, report.goals, report.curves))):
        if name == "pgg_goals" and not len(report.goals):
            continue
        figures[name] = _render(make())
        for kind, data_bytes in figures[name].items():
            contents[f"figures/{name}.{kind}"] = data_bytes
    blocks = report_blocks(report, reps, list(figures))
    title = blocks[0].text
    tables = {"summary.csv": report.summary, "seeds.csv": report.seeds,
              "comparisons.csv": report.comparisons, "curves.csv": report.curves,
              "pgg_goals.csv": report.goals}
    if len(report.across_tasks):
        tables["across_tasks.csv"] = report.across_tasks
    for name, frame in tables.items():
        contents[name] = frame.to_csv(index=False)
    contents["report.md"] = render_markdown(blocks)
    contents["report.html"] = render_html(blocks, figures, title)

    try:
        out.mkdir(parents=True, exist_ok=True)
        with _locked(out):
            earlier = earlier_report_files(out)  # again: another report may have run meanwhile
            for name in sorted(contents):
                for folder in reversed(Path(name).parents[:-1]):  # figures/ of figures/x.png
                    if _is_there(out / folder) and not _real(out / folder, "dir"):
                        raise ReportError(f"{out / folder} is not a folder pggbench report made; "
                                          "move it away or choose another --out")
                if _is_there(out / name) and not (name in earlier and _real(out / name, "file")):
                    raise ReportError(f"{out / name} was not written by pggbench report; move "
                                      "it away or choose another --out")
            # the manifest first lists both, so whatever happens next, it names every file a
            # report wrote there
            _write_manifest(out, earlier | set(contents))
            for name in sorted(contents):
                _write_file(out / name, contents[name])
            for name in sorted(earlier - set(contents)):
                if _real(out / name, "file"):
                    (out / name).unlink()
                for parent in Path(name).parents[:-1]:
                    try:
                        (out / parent).rmdir()  # only when the stale file left it empty
                    except OSError:
                        break
            _write_manifest(out, set(contents))
    except OSError as err:
        raise ReportError(f"could not write the report to {out}: "
                          f"{err.strerror or one_line(err)}"
                          + (f" ({err.filename})" if err.filename else "")) from None
    return Written(out, report.summary, sorted(contents))
