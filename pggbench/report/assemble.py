"""A report's content, from a Dataset: its tables (build_report), its blocks in reading order
(report_blocks) and every file it consists of (report_files), nothing written yet.

The reader-facing prose between the tables lives in prose.md beside this file (see prose).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

import pandas as pd

from pggbench.report.figures import report_figures
from pggbench.report.load import Dataset
from pggbench.report.render import Block, render_html, render_markdown
from pggbench.report.tables import (
    across_tasks_display,
    aggregate_across_tasks,
    aggregate_curves,
    compare_series,
    comparisons_display,
    coverage_notes,
    pursued_goal_curves,
    runs_display,
    seed_table,
    seeds_display,
    summarise,
    summary_display,
    unfinished_display,
)
from pggbench.stats import DEFAULT_REPS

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
    return " ".join(line.strip() for line in _prose_sections()[name]).format(**fields)


def prose_items(name: str, **fields: object) -> list[str]:
    """Section name of prose.md as a list: one string per "- " item, fields filled in."""
    items: list[str] = []
    for line in _prose_sections()[name]:
        if line.startswith("- "):
            items.append(line[2:].strip())
        else:
            items[-1] += " " + line.strip()
    return [item.format(**fields) for item in items]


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
    seeds = seed_table(data.metrics, data.cells)
    summary = summarise(seeds, reps)
    comparisons = compare_series(seeds, reps)
    across = aggregate_across_tasks(seeds, reps) if len(data.tasks) > 1 else pd.DataFrame()
    goals = pursued_goal_curves(data.metrics, data.cycles)
    notes = list(data.notes) + coverage_notes(curves, summary)
    return Report(data, curves, seeds, summary, comparisons, across, goals, notes)


def report_blocks(report: Report, reps: int, figure_names: list[str]) -> list[Block]:
    """The report's content, in reading order."""
    data = report.data
    blocks = [Block("h1", TITLE + " + ".join(r.id for r in data.runs)),
              Block("p", prose("intro")),
              Block("h2", "Runs"), Block("table", table=runs_display(data))]
    unfinished = unfinished_display(report.seeds)
    if len(unfinished):
        blocks += [Block("h2", "Cells not done"), Block("p", prose("cells not done")),
                   Block("table", table=unfinished)]
    blocks += [Block("h2", "Summary"), Block("table", table=summary_display(report.summary)),
               Block("h2", "How to read it"),
               Block("list", items=prose_items("how to read it", reps=reps))]
    for task in data.tasks:
        thresholds = ", ".join(f"{t:g}" for t in data.thresholds(task))
        blocks += [Block("h2", f"Task {task}"),
                   Block("p", f"threshold {thresholds}; {data.distance_label(task)}."),
                   Block("h3", "Seeds"),
                   Block("table", table=seeds_display(report.seeds[report.seeds["task"] == task]))]
        compared = report.comparisons[report.comparisons["task"] == task]
        if len(compared):
            blocks += [Block("h3", "Comparisons (final epoch of each series)"),
                       Block("table", table=comparisons_display(compared))]
    if len(report.across_tasks):
        blocks += [Block("h2", "Across tasks"), Block("p", prose("across tasks")),
                   Block("table", table=across_tasks_display(report.across_tasks))]
    blocks.append(Block("h2", "Figures"))
    for name in figure_names:
        blocks.append(Block("figure", prose(f"figure {name}"), figure=name))
    if "pursued_goals" not in figure_names:
        blocks.append(Block("p", prose("no pursued figure")))
    if report.notes:
        blocks += [Block("h2", "Notes"), Block("list", items=report.notes)]
    blocks += [Block("h2", "Files"), Block("p", prose("files"))]
    return blocks


def report_files(report: Report, reps: int) -> dict[str, str | bytes]:
    """Every file of the report by its name in the report folder: the figures (PNG and SVG),
    the CSV tables, report.md and report.html."""
    figures = report_figures(report.data, report.curves, report.goals)
    contents: dict[str, str | bytes] = {
        f"figures/{name}.{kind}": data for name, kinds in figures.items()
        for kind, data in kinds.items()}
    tables = {"summary.csv": report.summary, "seeds.csv": report.seeds,
              "comparisons.csv": report.comparisons, "curves.csv": report.curves,
              "pursued_goals.csv": report.goals}
    if len(report.across_tasks):
        tables["across_tasks.csv"] = report.across_tasks
    for name, frame in tables.items():
        contents[name] = frame.to_csv(index=False)
    blocks = report_blocks(report, reps, list(figures))
    contents["report.md"] = render_markdown(blocks)
    contents["report.html"] = render_html(blocks, figures, title=blocks[0].text)
    return contents
