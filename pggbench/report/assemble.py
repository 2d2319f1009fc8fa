"""A report's content, from a Dataset: its tables (build_report), its blocks in reading order
(report_blocks) and every file it consists of (report_files), nothing written yet.

The reader-facing prose between the tables lives in prose.md beside this file (see prose).
"""

from __future__ import annotations

import dataclasses
import re
import shlex
from dataclasses import dataclass
from functools import cache
from importlib import resources

import pandas as pd

from pggbench.report.figures import report_figures
from pggbench.report.load import Dataset, status_counts
from pggbench.report.render import Block, render_html, render_markdown
from pggbench.report.tables import (
    across_tasks_display,
    aggregate_across_tasks,
    aggregate_curves,
    budget_display,
    cell_wall_times,
    compare_series,
    config_display,
    coverage_notes,
    intervals_display,
    pairs_display,
    pursued_goal_curves,
    repeated_evaluation_notes,
    results_display,
    run_commands,
    seed_table,
    seeds_display,
    summarise,
    unfinished_display,
    versions_display,
    wall_time_display,
)
from pggbench.stats import DEFAULT_REPS, reported_statistics

TITLE = "pggbench report: "  # report.md's first line is "# " + TITLE + the run ids


@cache
def _prose_sections() -> dict[str, list[str]]:
    """prose.md's sections: name -> its lines, stripped of the indentation of list items."""
    text = resources.files("pggbench.report").joinpath("prose.md").read_text(encoding="utf-8")
    sections: dict[str, list[str]] = {}
    lines: list[str] | None = None  # None before the first section: the file's comment
    for line in text.splitlines():
        if line.startswith("## "):
            lines = sections.setdefault(line[3:].strip(), [])
        elif lines is not None and line.strip():
            lines.append(line)
    return sections


def prose(name: str, **fields: object) -> str:
    """Section name of prose.md as one paragraph, its fields ({reps}) filled in."""
    text = " ".join(line.strip() for line in _prose_sections()[name]).format(**fields)
    return re.sub(r"  +", " ", text)  # an empty field leaves no double space


def prose_items(name: str, **fields: object) -> list[str]:
    """Section name of prose.md as a list: one string per "- " item, fields filled in."""
    items: list[str] = []
    for line in _prose_sections()[name]:
        if line.startswith("- "):
            items.append(line[2:].strip())
        else:
            items[-1] += " " + line.strip()
    return [re.sub(r"  +", " ", item.format(**fields)) for item in items]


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
    # a suite's rules as `suite --adaptive` judged them (adaptive_rules.verdicts_frame), or empty
    adaptive: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)


def build_report(
    data: Dataset, reps: int = DEFAULT_REPS, adaptive: pd.DataFrame | None = None
) -> Report:
    """Compute the report's tables from a Dataset (no files written); `adaptive`: a suite's
    adaptive verdicts, shown as they are."""
    curves = aggregate_curves(data.metrics)
    seeds = seed_table(data.metrics, data.cells)
    summary = summarise(seeds, reps)
    comparisons = compare_series(seeds, reps)
    across = aggregate_across_tasks(seeds, reps) if len(data.tasks) > 1 else pd.DataFrame()
    summary.insert(
        summary.columns.get_loc("threshold") + 1, "unit", [data.unit(t) for t in summary["task"]]
    )
    goals = pursued_goal_curves(data.metrics, data.cycles)
    rollouts = {t: _task_config(data, t, "test_rollouts") for t in data.tasks}
    notes = (
        list(data.notes)
        + coverage_notes(curves, summary)
        + repeated_evaluation_notes(data.metrics, rollouts)
    )
    return Report(
        data,
        curves,
        seeds,
        summary,
        comparisons,
        across,
        goals,
        notes,
        adaptive if adaptive is not None else pd.DataFrame(),
    )


# -- the words that depend on this report's numbers ----------------------------------------------

UNIT_WORDS = {"m": "metres (m)", "rad": "radians (rad)"}


def _and(names: list[str]) -> str:
    names = [str(n) for n in names]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _per_task(data: Dataset, value) -> str:
    """value(task) for the one task, or 'a (task 1), b (task 2)' where the tasks differ."""
    values = {t: value(t) for t in data.tasks}
    if len(set(values.values())) == 1:
        return next(iter(values.values()))
    return ", ".join(f"{v} ({t})" for t, v in values.items())


def _threshold_text(data: Dataset, task: str) -> str:
    unit = data.unit(task)
    return ", ".join(f"{t:g}" + (f" {unit}" if unit else "") for t in data.thresholds(task))


def _task_config(data: Dataset, task: str, key: str):
    """A setting of the task's resolved config in run.json (the first run that has it)."""
    for run in data.runs:
        config = got if isinstance(got := run.record.get("config"), dict) else {}
        tasks = got if isinstance(got := config.get("tasks"), dict) else {}
        if isinstance(tasks.get(task), dict) and key in tasks[task]:
            return tasks[task][key]
    return None


def _x_axis_words(data: Dataset) -> str:
    """What the curves are drawn against: episodes for a task trained in the authors' loop (as
    their plots count), env steps for the others."""
    counted = [t for t in data.tasks if data.episode_length(t) is not None]
    if not counted:
        return "env steps"
    if len(counted) == len(data.tasks):
        return "episodes"
    return f"env steps (episodes for {_and(counted)}, trained in the authors' loop)"


def _steps_per_epoch(data: Dataset, task: str) -> str:
    rows = data.metrics[data.metrics["task"] == task]
    per_epoch = (rows["env_steps"] / rows["epoch"]).unique()
    return f"{int(per_epoch[0]):,}" if len(per_epoch) == 1 else "n/a"


def _seeds(n: int) -> str:
    return f"{n} seed" + ("" if n == 1 else "s")


def _seed_counts(summary: pd.DataFrame, several_tasks: bool) -> str:
    """'3 for every method', or '5 for DDPG+HER+PGG, 5 for DDPG+HER and 1 for DDPG'."""
    shown = summary[summary["n"] > 0]
    if shown["n"].nunique() == 1:
        return f"{int(shown['n'].iloc[0])} for every method"
    return _and(
        [
            f"{int(r.n)} for {r.series}" + (f" on {r.task}" if several_tasks else "")
            for r in shown.itertuples(index=False)
        ]
    )


def _intro(report: Report) -> str:
    data, summary = report.data, report.summary
    labels = list(dict.fromkeys(data.series))
    seeds = summary["seeds"].unique()
    what = f"{', '.join(data.tasks)}: {_and(labels)}, " + (
        f"{_seeds(int(seeds[0]))} each"
        if len(seeds) == 1
        else f"{int(seeds.min())} to {int(seeds.max())} seeds"
    )
    epochs = {t: _task_config(data, t, "epochs") for t in data.tasks}
    if data.epochs is not None:  # report --epochs: every cell as of that epoch
        epochs = {t: data.epochs if e is None else min(data.epochs, e) for t, e in epochs.items()}
    if len(set(epochs.values())) == 1 and None not in epochs.values():
        e = next(iter(epochs.values()))
        steps = {_steps_per_epoch(data, t) for t in data.tasks}
        what += f", {e} epoch{'' if e == 1 else 's'}" + (
            f" ({int(steps.pop().replace(',', '')) * int(e):,} env steps) per seed"
            if len(steps) == 1 and "n/a" not in steps
            else " per seed"
        )
    if data.epochs is not None:
        what += (
            f" (every cell as of epoch {data.epochs}: `pggbench report --epochs "
            f"{data.epochs}` leaves later epochs out)"
        )
    return prose("intro", what=what)


def _smallest_p(comparisons: pd.DataFrame) -> str:
    combos = dict.fromkeys(
        zip(comparisons["n_a"], comparisons["n_b"], comparisons["smallest_possible_p"])
    )
    parts = [f"with {_seeds(a)} against {b} it can give no p below {p:.2g}" for a, b, p in combos]
    cannot = all(p > 0.05 for _, _, p in combos)
    return "; ".join(parts) + (", so no difference here can reach p < 0.05" if cannot else "")


def _how_to_read(report: Report, reps: int) -> list[str]:
    data, summary = report.data, report.summary
    shown = summary[summary["n"] > 0]
    units = {data.unit(t) for t in data.tasks}
    unit_words = _and([UNIT_WORDS.get(u, u) if u else "the task's own unit" for u in units])
    items = prose_items(
        "how to read it",
        reps=f"{reps:,}",
        distance=_per_task(
            data, lambda t: data.distance_label(t).partition("(")[2].rstrip(")") or "task"
        ),
        unit_words=unit_words,
        tests=_per_task(data, lambda t: str(_task_config(data, t, "test_rollouts") or "")),
        seeds=_seed_counts(summary, len(data.tasks) > 1),
        threshold=_per_task(data, lambda t: _threshold_text(data, t)),
        steps=_per_task(data, lambda t: f"{_steps_per_epoch(data, t)} an epoch"),
        rough=prose("rough", fewest=_seeds(int(shown.loc[shown["n"] > 1, "n"].min())))
        if (shown["n"] > 1).any() and shown["n"].min() < 10
        else "",
        smallest_p=_smallest_p(report.comparisons) if len(report.comparisons) else "",
    )
    if not len(report.comparisons):
        items = items[:-1]  # one method: nothing compared
    return items


def _statistics_text() -> str:
    """The reported statistics in words: 'the mean and the IQM (interquartile mean, ...)'."""
    return _and(
        [
            f"the {s.label}" + (f" ({s.description})" if s.description else "")
            for s in reported_statistics()
        ]
    )


def _statistics_notes(report: Report) -> list[Block]:
    """The warnings beside the statistics figures, where the seed counts make a statistic say
    less than it seems to."""
    summary, comparisons = report.summary, report.comparisons
    several = len(report.data.tasks) > 1

    def name(series: str, task: str) -> str:
        return f"{series} ({task})" if several else series

    notes = []
    few = summary[(summary["n"] > 0) & (summary["n"] < 3)]
    if len(few):
        notes.append(
            prose(
                "few seeds",
                who=_and(
                    [
                        f"{name(r.series, r.task)} has {_seeds(r.n)}"
                        for r in few.itertuples(index=False)
                    ]
                ),
            )
        )
    untrimmed = summary[(summary["n"] > 0) & (summary["n"] < 4)]
    if len(untrimmed):
        notes.append(
            prose(
                "iqm is mean",
                who=", ".join(
                    f"{name(r.series, r.task)}: {r.n}" for r in untrimmed.itertuples(index=False)
                ),
            )
        )
    if len(comparisons):
        low = comparisons[comparisons[["n_a", "n_b"]].min(axis=1) < 3]
        pairs = list(dict.fromkeys(f"{r.a} against {r.b}" for r in low.itertuples(index=False)))
        if pairs:
            notes.append(prose("few seeds improvement", who=_and(pairs)))
        flat = comparisons[
            (comparisons[["n_a", "n_b"]].min(axis=1) >= 3)
            & (comparisons["p_a_better_ci_low"] == comparisons["p_a_better_ci_high"])
        ]
        if len(flat):
            metric = {"final_distance": "final distance", "auc": "AUC"}
            pairs = list(
                dict.fromkeys(
                    f"{r.a} against {r.b}, {metric[r.metric]}" for r in flat.itertuples(index=False)
                )
            )
            combos = list(dict.fromkeys(zip(flat["n_a"], flat["n_b"], flat["smallest_possible_p"])))
            notes.append(
                prose(
                    "zero width",
                    who="; ".join(pairs),
                    counts=" or ".join(f"{a} against {b}" for a, b, _ in combos),
                    p=" or ".join(f"{p:.2g}" for _, _, p in combos),
                )
            )
    return [Block("note", n) for n in notes]


def _report_command(data: Dataset, reps: int) -> str:
    args = ["pggbench", "report", *(str(r.path) for r in data.runs)]
    if data.epochs is not None:
        args += ["--epochs", str(data.epochs)]
    if reps != DEFAULT_REPS:
        args += ["--reps", str(reps)]
    return shlex.join(args)


# -- the blocks -----------------------------------------------------------------------------------


def report_blocks(report: Report, reps: int, figure_names: list[str]) -> list[Block]:
    """The report's content, in reading order: the paper's figure and the results table, the
    statistics, how to read them, the goal progression, the seeds, and how to reproduce it all."""
    data = report.data
    wall = cell_wall_times(data.metrics)  # per cell, for the seeds and the wall time tables
    blocks = [Block("h1", TITLE + " + ".join(r.id for r in data.runs)), Block("p", _intro(report))]
    if (data.cells["status"] != "done").any():
        blocks.append(
            Block("note", prose("intro not done", counts=status_counts(data.cells["status"])))
        )
    return (
        blocks
        + _results_blocks(report, reps, figure_names)
        + _adaptive_blocks(report)
        + _statistics_blocks(report, reps, figure_names)
        + _progression_blocks(figure_names)
        + _seeds_blocks(report, wall)
        + _reproduce_blocks(report, reps, wall)
    )


def _adaptive_blocks(report: Report) -> list[Block]:
    """A suite's rules as `suite --adaptive` judged them: a row a rule, with its stage, its
    seeds and its error guarantee."""
    if not len(report.adaptive):
        return []
    return [
        Block("h2", "Adaptive seeding"),
        Block("p", prose("adaptive")),
        Block("table", table=report.adaptive, wrap=("rule", "decision", "guarantee")),
    ]


def _one_task(report: Report, frame: pd.DataFrame) -> pd.DataFrame:
    """frame without its task column where the report holds one task (it is the heading)."""
    if len(report.data.tasks) > 1 or "task" not in frame.columns:
        return frame
    return frame.drop(columns="task")


def _figure(report: Report, name: str, reps: int, figure_names: list[str]) -> Block:
    """A figure with its caption; hatched bars explained where fewer than 3 seeds stand
    behind an interval or a pair."""
    summary, comparisons = report.summary, report.comparisons
    few = {
        "intervals": bool(((summary["n"] > 0) & (summary["n"] < 3)).any()),
        "improvement": bool(len(comparisons))
        and bool((comparisons[["n_a", "n_b"]].min(axis=1) < 3).any()),
    }
    hatched = (
        prose(f"hatched {'pairs' if name == 'improvement' else 'intervals'}") + " "
        if few.get(name)
        else ""
    )
    return Block(
        "figure",
        prose(
            f"figure {name}",
            reps=f"{reps:,}",
            hatched=hatched,
            labels=_and([s.label for s in reported_statistics()]),
            x_axis=_x_axis_words(report.data),
        ),
        figure=name,
        wide=name in ("distance_steps", "success")
        and (len(report.data.tasks) > 1 or "success" not in figure_names),
    )


def _results_blocks(report: Report, reps: int, figure_names: list[str]) -> list[Block]:
    """The paper's figure and its numbers, then the notes on fewer seeds or less training."""
    data, summary = report.data, report.summary
    blocks = [
        Block("h2", "Results"),
        Block(
            "grid",
            children=[
                _figure(report, n, reps, figure_names)
                for n in ("distance_steps", "success")
                if n in figure_names
            ],
        ),
    ]
    if "success" not in figure_names:
        blocks.append(Block("p", prose("no success figure")))
    blocks.append(Block("p", prose("results")))
    for task in data.tasks:
        blocks += [
            Block(
                "h3",
                f"{task}: threshold {_threshold_text(data, task)}, {data.distance_label(task)}",
            ),
            Block(
                "table", table=results_display(summary[summary["task"] == task], data.unit(task))
            ),
        ]
    # where fewer seeds or less training stand behind a number: read before the numbers
    return blocks + [Block("note", note) for note in report.notes]


def _statistics_blocks(report: Report, reps: int, figure_names: list[str]) -> list[Block]:
    """Intervals and probabilities of improvement, their tables, and how to read them."""
    data, summary = report.data, report.summary
    blocks = [
        Block("h2", "Statistics"),
        Block("p", prose("statistics", reps=f"{reps:,}", statistics=_statistics_text())),
        Block(
            "grid",
            children=[
                _figure(report, n, reps, figure_names)
                for n in ("intervals", "improvement")
                if n in figure_names
            ],
        ),
    ]
    blocks += _statistics_notes(report)
    for task in data.tasks:
        if len(data.tasks) > 1:
            blocks.append(Block("h3", task))
        blocks.append(
            Block(
                "table",
                table=intervals_display(summary[summary["task"] == task], data.unit(task)),
                wrap=("note",),
            )
        )
        compared = report.comparisons[report.comparisons["task"] == task]
        if len(compared):
            blocks.append(Block("table", table=pairs_display(compared), wrap=("note",)))
    if len(report.across_tasks):
        blocks += [
            Block("h3", "Across tasks"),
            Block("p", prose("across tasks")),
            Block("table", table=across_tasks_display(report.across_tasks)),
        ]
    return blocks + [Block("h2", "How to read it"), Block("list", items=_how_to_read(report, reps))]


def _progression_blocks(figure_names: list[str]) -> list[Block]:
    """What the goal strategies pursued, and where exploration took the object against where
    the deterministic policy takes it."""
    blocks = [Block("h2", "Goal progression")]
    if "pursued_goals" not in figure_names:
        blocks.append(Block("p", prose("no pursued figure")))
    figures = [
        Block("figure", prose(f"figure {name}"), figure=name, wide=True)
        for name in ("pursued_goals", "exploration")
        if name in figure_names
    ]
    return blocks + ([Block("grid", children=figures)] if figures else [])


def _seeds_blocks(report: Report, wall: pd.DataFrame) -> list[Block]:
    """Each seed's figures, and the cells not done."""
    data = report.data
    blocks = [Block("h2", "Seeds"), Block("p", prose("seeds"))]
    for task in data.tasks:
        if len(data.tasks) > 1:
            blocks.append(Block("h3", task))
        blocks.append(
            Block(
                "table",
                table=seeds_display(
                    report.seeds[report.seeds["task"] == task], data.unit(task), wall
                ),
            )
        )
    unfinished = unfinished_display(report.seeds)
    if len(unfinished):
        blocks += [
            Block("h3", "Cells not done"),
            Block("p", prose("cells not done")),
            Block("table", table=_one_task(report, unfinished), wrap=("error",)),
        ]
    return blocks


def _reproduce_blocks(report: Report, reps: int, wall: pd.DataFrame) -> list[Block]:
    """How to make it again: the commands, the budget, the wall time, config and versions."""
    data = report.data
    blocks = [
        Block("h2", "Reproduce"),
        Block("p", prose("reproduce")),
        Block("code", _report_command(data, reps)),
    ]
    for caption, command in run_commands(data):
        blocks.append(Block("code", command, items=[caption, command]))
    budget = budget_display(data)
    if len(budget):
        blocks += [
            Block("h3", "Budget"),
            Block("p", prose("budget")),
            Block("table", table=_one_task(report, budget)),
        ]
    blocks += [
        Block("h3", "Wall time"),
        Block("p", prose("wall time")),
        Block(
            "table", table=_one_task(report, wall_time_display(report.seeds, wall)), wrap=("note",)
        ),
    ]
    config = config_display(data)
    side = [
        Block(
            "group",
            children=[Block("h3", "Versions"), Block("table", table=versions_display(data))],
        )
    ]
    if len(config):
        side.insert(
            0, Block("group", children=[Block("h3", "Config"), Block("table", table=config)])
        )
    return blocks + [Block("grid", children=side), Block("h2", "Files"), Block("p", prose("files"))]


def report_files(report: Report, reps: int) -> dict[str, str | bytes]:
    """Every file of the report by its name in the report folder: the figures (PNG, SVG, PDF),
    the CSV tables, report.md and report.html."""
    figures = report_figures(
        report.data, report.curves, report.goals, report.summary, report.comparisons
    )
    contents: dict[str, str | bytes] = {
        f"figures/{name}.{kind}": data
        for name, kinds in figures.items()
        for kind, data in kinds.items()
    }
    tables = {
        "summary.csv": report.summary,
        "seeds.csv": report.seeds,
        "comparisons.csv": report.comparisons,
        "curves.csv": report.curves,
        "pursued_goals.csv": report.goals,
    }
    if len(report.across_tasks):
        tables["across_tasks.csv"] = report.across_tasks
    if len(report.adaptive):
        tables["adaptive.csv"] = report.adaptive
    for name, frame in tables.items():
        contents[name] = frame.to_csv(index=False)
    blocks = report_blocks(report, reps, list(figures))
    contents["report.md"] = render_markdown(blocks)
    contents["report.html"] = render_html(blocks, figures, title=blocks[0].text)
    return contents
