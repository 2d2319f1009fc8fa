"""Run directories -> tidy DataFrames: one Run per directory, several as one Dataset.

Only the plain files of the run-directory contract (runs/README.md) are read: run.json and, per
cell, config.json, metrics.csv and cycles.csv. Nothing here imports the training code, so a report
can be made wherever the files are, and from runs written by older versions, whose optional files
and columns may be missing. Every file is read whole and strictly: a damaged one is a
ReportError (one line naming the file), never read in part; only cycles.csv, which the report
can do without, is left out with a note instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pggbench.rundir import (
    FORMAT_1_NAMES,
    STATUS_ORDER,
    CorruptFile,
    RunFileError,
    numeric_column,
    read_csv_strict,
    read_json,
    read_run,
    run_is_active,
)

REQUIRED_METRICS = ("epoch", "env_steps", "final_distance", "success_rate")
# may be absent: pursued_goal_distance in cells of methods without a goal strategy in runs of
# format 1; wall_time_s (the report's wall time per cell), train_final_distance (the
# exploration figure's) and final_distance_std (the spread of an evaluation's episodes) in files
# written by hand
OPTIONAL_METRICS = (
    "pursued_goal_distance",
    "wall_time_s",
    "train_final_distance",
    "final_distance_std",
)
CYCLE_COLUMNS = ("epoch", "cycle", "env_steps", "pursued_goal_distance")


# A run that cannot be reported (missing, empty or corrupt), one line: the run directory
# reader's error, so one `except` catches whatever a file of the run says is wrong.
ReportError = RunFileError


@dataclass
class Run:
    """One run directory as tidy tables."""

    id: str
    path: Path
    record: dict
    cells: pd.DataFrame  # one row per cell of run.json
    metrics: pd.DataFrame  # one row per (cell, epoch)
    cycles: pd.DataFrame  # one row per (cell, cycle); empty where cycles.csv is missing
    notes: list[str] = field(default_factory=list)


@dataclass
class Dataset:
    """Several runs in one set of tables, with a `series` column: a method of a run."""

    runs: list[Run]
    cells: pd.DataFrame
    metrics: pd.DataFrame
    cycles: pd.DataFrame
    tasks: list[str]
    series: list[str]  # display names, in order: runs as given, methods as run
    series_method: dict[str, str]
    series_run: dict[str, str]
    notes: list[str]
    epochs: int | None = None  # every cell as of this epoch (report --epochs), or as it is

    def series_of(self, task: str) -> list[str]:
        """The series that have cells in task, in order."""
        present = set(self.cells.loc[self.cells["task"] == task, "series"])
        return [s for s in self.series if s in present]

    def thresholds(self, task: str) -> list[float]:
        """The task's thresholds, ascending: one, unless cells disagree."""
        known = self.cells.loc[self.cells["task"] == task, "threshold"].dropna()
        return sorted(known.unique())

    def unit(self, task: str) -> str:
        """The task's distance unit ('m', 'rad'), as its cells recorded it; '' when none did."""
        units = [u for u in self.cells.loc[self.cells["task"] == task, "unit"] if u]
        return units[0] if units else ""

    def episode_length(self, task: str) -> float | None:
        """Where every cell of the task ran the authors' loop (eval_before_training), its
        episode length: the task's figures then count episodes, as the authors' plots do."""
        lengths = self.cells.loc[self.cells["task"] == task, "episodes_axis"]
        if "episodes_axis" not in self.cells or not len(lengths) or lengths.isna().any():
            return None
        return float(lengths.iloc[0]) if lengths.nunique() == 1 else None

    def distance_label(self, task: str) -> str:
        """'final distance (euclidean)': the task's distance, as its cells name it."""
        names = self.cells.loc[self.cells["task"] == task, "distance"]
        names = [n for n in dict.fromkeys(names) if n]
        return "final distance" + (f" ({', '.join(names)})" if names else "")


# -- one cell's files -----------------------------------------------------------------------------


def _read_metrics(path: Path) -> pd.DataFrame | None:
    """metrics.csv as numbers, or None when it does not exist (a cell that has not started)."""
    frame = read_csv_strict(path)
    if frame is None:
        return None
    frame = frame.rename(
        columns={old: new for old, new in FORMAT_1_NAMES.items() if new not in frame.columns}
    )
    if not len(frame.columns):  # a cell before its first epoch
        return pd.DataFrame(
            {c: pd.Series(dtype=float) for c in REQUIRED_METRICS + OPTIONAL_METRICS}
        )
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
    for column, low, high, valid in RANGES:
        values = frame[column].to_numpy(float)
        outside = np.flatnonzero((values < low) | (values > high))  # NaN (absent) is neither
        if len(outside):
            row = int(outside[0])
            raise CorruptFile(
                path, f"line {row + 2}: {column} {values[row]:g} is out of range ({valid})"
            )
    return frame


# the contract's ranges of metrics.csv's values: (column, lowest, highest, as a message says it)
RANGES = (
    ("final_distance", 0.0, np.inf, "a distance is at least 0"),
    ("pursued_goal_distance", 0.0, np.inf, "a distance is at least 0"),
    ("train_final_distance", 0.0, np.inf, "a distance is at least 0"),
    ("success_rate", 0.0, 1.0, "a rate is in [0, 1]"),
)


def _read_cycles(
    path: Path, last_epoch: float, target: list | None = None
) -> tuple[pd.DataFrame | None, str | None, float | None]:
    """cycles.csv (optional) up to last_epoch, or None and why it was left out: a damaged file
    is left out with a note (the report falls back to metrics.csv), never read in part. With
    an orientation target: the share of cycles whose pursued goal is on the other side of it
    (other_side), else None."""
    try:
        raw = read_csv_strict(path)
        if raw is None or not len(raw.columns):
            return None, None, None
        if any(c not in raw.columns for c in CYCLE_COLUMNS):
            return None, None, None  # an older layout without the pursued goal: nothing to plot
        frame = pd.DataFrame(
            {c: numeric_column(raw, c, path, c != "pursued_goal_distance") for c in CYCLE_COLUMNS}
        )
    except CorruptFile as err:
        return None, f"{path} left out: {err.problem}", None
    # the cell rewrites cycles.csv before metrics.csv, so a live cell's cycles can be an epoch ahead
    kept = frame["epoch"] <= last_epoch
    return frame[kept], None, other_side(raw[kept.to_numpy()], target)


def other_side(cycles: pd.DataFrame, target: list | None) -> float | None:
    """Of the cycles whose pursued goal (cycles.csv's pursued_goal_i) is a quaternion, the share
    with <goal, target> < 0: q and -q are one orientation but two inputs to the networks, so a
    strategy that walked to -target learned to reach a goal the evaluation never names
    (docs/tasks.md: goal_sign). None without a target or those columns."""
    if not isinstance(target, list) or len(target) != 4:
        return None
    columns = [f"pursued_goal_{i}" for i in range(4)]
    if any(c not in cycles.columns for c in columns):
        return None
    goals = cycles[columns].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    dots = goals @ np.asarray(target, float)
    dots = dots[~np.isnan(dots)]
    return float((dots < 0).mean()) if len(dots) else None


def _unsigned_target(cell_config: dict | None) -> list | None:
    """The cell's target where it is a quaternion its networks were told as it is (an
    orientation goal, goal_sign 'achieved' or a run from before that setting), else None."""
    if not isinstance(cell_config, dict):
        return None
    try:
        kind = cell_config["task_spec"]["goal"]["kind"]
    except (TypeError, KeyError):
        return None
    settings = got if isinstance(got := cell_config.get("config"), dict) else {}
    target = cell_config.get("target")
    if kind != "orientation" or settings.get("goal_sign", "achieved") != "achieved":
        return None
    return target if isinstance(target, list) else None


def _threshold(cell_config: dict | None, spec: object) -> float | None:
    for source in (cell_config.get("task_spec") if cell_config else None, spec):
        try:
            return float(source["goal"]["threshold"])  # type: ignore[index]
        except (TypeError, KeyError, ValueError):
            continue
    return None


def _episodes_axis(cell_config: dict | None) -> float:
    """The cell's episode length where its loop is the authors' (eval_before_training: their
    figures count episodes), else NaN: its figures count env steps."""
    try:
        if cell_config["config"].get("eval_before_training") is True:  # type: ignore[index]
            return float(cell_config["task_spec"]["env"]["episode_length"])  # type: ignore[index]
    except (TypeError, KeyError, AttributeError, ValueError):
        pass
    return float("nan")


def _distance_name(cell_config: dict | None, spec: object) -> str:
    for source in (cell_config.get("task_spec") if cell_config else None, spec):
        try:
            return str(source["goal"]["distance"])  # type: ignore[index]
        except (TypeError, KeyError):
            continue
    return ""


def _unit(cell_config: dict | None, spec: object) -> str:
    """task_spec.goal.unit ('m', 'rad'); for a run recorded before task files had a unit, 'rad'
    where the distance is the rotation distance (an angle in radians by its definition), else ''
    (the report then shows bare numbers)."""
    for source in (cell_config.get("task_spec") if cell_config else None, spec):
        try:
            goal = source["goal"]  # type: ignore[index]
        except (TypeError, KeyError):
            continue
        if isinstance(goal, dict) and isinstance(goal.get("unit"), str) and goal["unit"]:
            return goal["unit"]
    return "rad" if _distance_name(cell_config, spec) == "rotation" else ""


def machines(cell_config: dict | None) -> list[tuple[int, str]]:
    """(first epoch, machine) for each stretch of a cell's epochs, from config.json's
    trained_on: "<cpu> (<torch's CPU kernels>)", with the GPU when there was one, or "not
    recorded" (cells from before pggbench recorded it)."""
    entries = (cell_config or {}).get("trained_on")
    out = []
    for entry in entries if isinstance(entries, list) else []:
        if not isinstance(entry, dict):
            continue
        first = entry.get("from_epoch") if isinstance(entry.get("from_epoch"), int) else 1
        if not entry.get("cpu"):
            out.append((first, "not recorded"))
            continue
        label = f"{entry['cpu']} ({entry.get('torch_cpu') or 'kernels not recorded'})"
        if entry.get("device") not in (None, "cpu"):
            label += f", {entry['device']}"
        out.append((first, label))
    return out


def _machine_notes(run_id: str, by_cell: dict[str, list[tuple[int, str]]]) -> list[str]:
    """A note when a run's cells, or one cell's epochs, were computed on different machines."""
    notes = []
    kinds: dict[str, int] = {}
    for stretches in by_cell.values():
        for label in dict.fromkeys(label for _, label in stretches):
            kinds[label] = kinds.get(label, 0) + 1
    recorded = [k for k in kinds if k != "not recorded"]
    if len(recorded) > 1:
        notes.append(
            f"run {run_id}: its cells were computed on {len(recorded)} kinds of "
            "machine ("
            + "; ".join(f"{k}: {n} cell{'s' if n > 1 else ''}" for k, n in kinds.items())
            + "); the same code and seed give other floating-point numbers on "
            "another CPU, so seeds from different machines are more seeds of one "
            "experiment, not repeats digit for digit"
        )
    for folder, stretches in by_cell.items():
        known = [(first, label) for first, label in stretches if label != "not recorded"]
        for (_, before), (first, after) in zip(known, known[1:]):
            if before != after:
                notes.append(
                    f"run {run_id}, {folder}: epochs from {first} on were computed on "
                    f"{after}, the ones before on {before}"
                )
    return notes


def status_counts(statuses: pd.Series) -> str:
    """'2 done, 1 failed': how many cells have each status, in STATUS_ORDER, others after."""
    counts = statuses.value_counts()
    names = [s for s in STATUS_ORDER if s in counts] + sorted(
        s for s in counts.index if s not in STATUS_ORDER
    )
    return ", ".join(f"{counts[s]} {s}" for s in names)


# -- runs -----------------------------------------------------------------------------------------


def load_run(run_dir: Path) -> Run:
    """Read one run directory; ReportError (one line) when it is missing, empty or corrupt."""
    record = read_run(run_dir)
    # the folder's name, which the contract makes the id too, and which is what the user sees
    # and types (a copied or renamed run keeps its old id inside run.json)
    run_id = run_dir.resolve().name
    config = got if isinstance(got := record.get("config"), dict) else {}
    labels = got if isinstance(got := config.get("method_labels"), dict) else {}
    specs = got if isinstance(got := config.get("task_specs"), dict) else {}
    task_configs = got if isinstance(got := config.get("tasks"), dict) else {}
    # a cell left running or pending by a process that is gone (killed, a reboot) waits for a
    # resume: it reads 'interrupted', as `pggbench show` and `ls` say
    unowned = any(c.get("status") in ("running", "pending") for c in record["cells"]) and (
        not run_is_active(run_dir)
    )
    cells, metric_frames, cycle_frames, notes = [], [], [], []
    other_sides: dict[tuple[str, str], list[tuple]] = {}
    trained_on: dict[str, list[tuple[int, str]]] = {}
    for cell in record["cells"]:
        folder = run_dir / str(cell["folder"])
        task, method, seed, status = (
            str(cell["task"]),
            str(cell["method"]),
            cell["seed"],
            str(cell["status"]),
        )
        if unowned and status in ("running", "pending"):
            status = "interrupted"
        cell_config = read_json(folder / "config.json")
        metrics = _read_metrics(folder / "metrics.csv")
        if metrics is None and status == "done":
            raise ReportError(
                f"{folder / 'metrics.csv'} is missing, but run.json says the cell is done"
            )
        threshold = _threshold(cell_config, specs.get(task))
        if metrics is not None and len(metrics) and threshold is None:
            raise ReportError(
                f"{folder / 'config.json'} is missing or has no "
                "task_spec.goal.threshold, so 'learned' cannot be judged"
            )
        label = str(labels.get(method) or (cell_config or {}).get("method_label") or method)
        keys = {"run": run_id, "task": task, "method": method, "label": label, "seed": seed}
        # the last epoch, not the row count: eval_before_training adds an epoch 0
        epochs = 0 if metrics is None or not len(metrics) else int(metrics["epoch"].max())
        # an entry is written when a cell opens, before its epoch runs: one for an epoch that
        # never finished (a resume stopped in its first epoch) is no machine the cell used
        stretches = [s for s in machines(cell_config) if s[0] <= epochs]
        if epochs:
            trained_on[str(cell["folder"])] = stretches or [(1, "not recorded")]
        cells.append(
            {
                **keys,
                "status": status,
                "epochs": epochs,
                "threshold": threshold,
                "distance": _distance_name(cell_config, specs.get(task)),
                "unit": _unit(cell_config, specs.get(task)),
                # a cell not started yet has no config.json: the run's config for its task
                "episodes_axis": _episodes_axis(
                    cell_config or {"config": task_configs.get(task), "task_spec": specs.get(task)}
                ),
                "folder": str(cell["folder"]),
                "error": str(cell.get("error") or ""),
                "trained_on": "; ".join(label for _, label in stretches),
            }
        )
        if epochs:
            metric_frames.append(metrics.assign(**keys, threshold=threshold))
            cycles, note, share = _read_cycles(
                folder / "cycles.csv", float(metrics["epoch"].max()), _unsigned_target(cell_config)
            )
            if note:
                notes.append(note)
            if share is not None and share > 0.5:
                other_sides.setdefault((task, label), []).append((seed, share))
            if cycles is not None and len(cycles):
                cycle_frames.append(cycles.assign(**keys))
    for (task, label), seeds in other_sides.items():
        notes.append(
            f"{task}, {label}: seed{'s' if len(seeds) > 1 else ''} "
            f"{', '.join(str(s) for s, _ in seeds)} pursued goals on the other side of "
            f"the target (q against -q: one orientation, two inputs to the networks) in "
            f"{', '.join(f'{share:.0%}' for _, share in seeds)} of their cycles, and "
            "the evaluation tells the target with its own sign, a goal they did not "
            "train for; see goal_sign in pggbench's docs/tasks.md"
        )
    notes.extend(_machine_notes(run_id, trained_on))
    if not metric_frames:
        counts = status_counts(pd.Series([c["status"] for c in cells], dtype=object))
        raise ReportError(
            f"run {run_id} ({run_dir}) has no finished epoch yet"
            + (f" (cells: {counts})" if counts else " (no cells)")
        )
    key_columns = ["run", "task", "method", "label", "seed"]
    metrics = pd.concat(metric_frames, ignore_index=True)
    metrics = metrics[key_columns + list(REQUIRED_METRICS + OPTIONAL_METRICS) + ["threshold"]]
    for column in ("epoch", "env_steps"):
        metrics[column] = metrics[column].astype(int)
    cycles = (
        pd.concat(cycle_frames, ignore_index=True)[key_columns + list(CYCLE_COLUMNS)]
        if cycle_frames
        else pd.DataFrame(columns=key_columns + list(CYCLE_COLUMNS))
    )
    cells = pd.DataFrame(cells)
    cells["threshold"] = cells["threshold"].astype(float)  # None (no config.json yet) -> NaN
    return Run(run_id, run_dir, record, cells, metrics, cycles, notes)


def _series_names(runs: list[Run]) -> tuple[list[str], dict, dict, dict[tuple[str, str], str]]:
    """The series of the runs: names in order, series -> method, series -> run id, and
    (run id, method) -> series.

    Runs of different tasks (Figure 3's Easy and Hard runs) are one experiment: a method keeps
    its plain label. Runs sharing a task are put side by side, each method named with its run."""
    task_sets = [set(r.cells["task"]) for r in runs]
    several = any(a & b for i, a in enumerate(task_sets) for b in task_sets[i + 1 :])
    series: list[str] = []
    series_method: dict[str, str] = {}
    series_run: dict[str, str] = {}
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
    return series, series_method, series_run, lookup


def as_of_epoch(run: Run, epochs: int) -> Run:
    """The run as it stood at the end of epoch `epochs`: later rows left out, and a cell that
    had trained that far counted done. Runs of different budgets are so compared at one."""
    metrics = run.metrics[run.metrics["epoch"] <= epochs]
    cycles = run.cycles[run.cycles["epoch"] <= epochs]
    cells = run.cells.copy()
    reached = cells["epochs"] >= epochs
    cells.loc[reached, "status"] = "done"
    cells["epochs"] = cells["epochs"].clip(upper=epochs)
    return Run(
        run.id,
        run.path,
        run.record,
        cells,
        metrics.reset_index(drop=True),
        cycles.reset_index(drop=True),
        run.notes,
    )


def load_runs(paths: Sequence[Path], epochs: int | None = None) -> Dataset:
    """Read one or more run directories into a Dataset (ReportError on any bad one); with
    `epochs`, every cell as of that epoch (as_of_epoch)."""
    resolved = [p.resolve() for p in paths]
    for i, p in enumerate(resolved):
        if p in resolved[:i]:
            raise ReportError(f"run {paths[i]} is given twice")
    runs = [load_run(p) for p in paths]
    if epochs is not None:
        runs = [as_of_epoch(r, epochs) for r in runs]
    ids = [r.id for r in runs]
    for i, run_id in enumerate(ids):
        if run_id in ids[:i]:
            raise ReportError(
                f"two runs are both called '{run_id}' ({runs[ids.index(run_id)].path}"
                f" and {runs[i].path}); report them one at a time"
            )
    series, series_method, series_run, lookup = _series_names(runs)

    def with_series(frame: pd.DataFrame) -> pd.DataFrame:
        frame = frame.copy()
        frame.insert(0, "series", [lookup[k] for k in zip(frame["run"], frame["method"])])
        return frame

    cells = with_series(pd.concat([r.cells for r in runs], ignore_index=True))
    metrics = with_series(pd.concat([r.metrics for r in runs], ignore_index=True))
    cycles = (
        pd.concat([r.cycles for r in runs if len(r.cycles)], ignore_index=True)
        if any(len(r.cycles) for r in runs)
        else runs[0].cycles.iloc[0:0]
    )
    cycles = with_series(cycles)
    tasks = list(dict.fromkeys(cells["task"]))
    notes = [n for r in runs for n in r.notes]
    for task in tasks:
        known = cells.loc[(cells["task"] == task) & cells["threshold"].notna(), "threshold"]
        if known.nunique() > 1:
            notes.append(
                f"task {task} has different thresholds across cells "
                f"({', '.join(f'{t:g}' for t in sorted(known.unique()))}); each cell "
                "is judged by its own"
            )
        if len(known):  # cells that never started have no config.json: the task's threshold
            missing = (cells["task"] == task) & cells["threshold"].isna()
            cells.loc[missing, "threshold"] = known.iloc[0]
    return Dataset(
        runs, cells, metrics, cycles, tasks, series, series_method, series_run, notes, epochs
    )


def report_name(data: Dataset) -> str:
    """Default output folder name: the run id, or the run ids joined by '+'."""
    return "+".join(r.id for r in data.runs)
