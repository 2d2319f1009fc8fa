"""`pggbench report`: tables, statistics and figures from run directories, in the order the data
flows (each module reads on its own):

  load      run directories -> tidy DataFrames (Run, Dataset), every file read strictly
  tables    aggregation over seeds (curves, summary, comparisons, across tasks, pursued goals) and
            the same tables as text (with the task's unit), the run's budget, wall time,
            config, versions and commands
  figures   the matplotlib figures (the paper's curves, rliable-style interval and
            probability-of-improvement plots) and their PNG, SVG and PDF bytes
  render    Markdown and self-contained HTML (figures in a CSS grid) from a list of Blocks
  assemble  a Dataset -> the report's tables, its Blocks in reading order (the figure and
            results, the statistics, how to read them, the seeds, how to reproduce; prose from
            prose.md, filled in with this report's numbers) and its files
  write     write_report: the files into their folder, atomically, under a manifest

Nothing here imports the training code. A series is one method of one run: with several runs
side by side (before and after a change) the same method appears once per run.
"""

from pggbench.report.assemble import Report, build_report, report_blocks, report_files
from pggbench.report.figures import (
    figure_distance,
    figure_exploration,
    figure_improvement,
    figure_intervals,
    figure_pursued,
    figure_success,
    series_styles,
)
from pggbench.report.load import (
    Dataset,
    ReportError,
    Run,
    load_run,
    load_runs,
    report_name,
    status_counts,
)
from pggbench.report.render import Block, render_html, render_markdown
from pggbench.report.tables import (
    aggregate_across_tasks,
    aggregate_curves,
    compare_series,
    pursued_goal_curves,
    summarise,
    summary_display,
    summary_table,
)
from pggbench.report.write import (
    MANIFEST,
    OTHER_PGGBENCH_FILES,
    Written,
    earlier_report_files,
    write_report,
)

__all__ = [
    "MANIFEST",
    "OTHER_PGGBENCH_FILES",
    "Block",
    "Dataset",
    "Report",
    "ReportError",
    "Run",
    "Written",
    "aggregate_across_tasks",
    "aggregate_curves",
    "build_report",
    "compare_series",
    "earlier_report_files",
    "figure_distance",
    "figure_exploration",
    "figure_improvement",
    "figure_intervals",
    "figure_pursued",
    "figure_success",
    "load_run",
    "load_runs",
    "pursued_goal_curves",
    "render_html",
    "render_markdown",
    "report_blocks",
    "report_files",
    "report_name",
    "series_styles",
    "status_counts",
    "summarise",
    "summary_display",
    "summary_table",
    "write_report",
]
