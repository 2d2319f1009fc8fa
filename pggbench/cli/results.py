"""The commands over a run's files: view, report, check, export."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pggbench.cli.common import PENDING_EXIT, check_reps, console, fail
from pggbench.cli.options import Alpha, Reps, RunsDir, Stages, StageSize


def view(
    run_name: Annotated[
        str | None,
        typer.Argument(
            metavar="RUN", help="Run id in --runs-dir, or a path (default: the latest run)."
        ),
    ] = None,
    task: Annotated[str | None, typer.Option(help="Only this task's cells.")] = None,
    method: Annotated[
        str | None, typer.Option(help="Only this method's cells (`pggbench methods` lists them).")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Only this seed's cells.")] = None,
    save: Annotated[
        Path | None,
        typer.Option(
            help="Write the chosen cells' recordings to this one .rrd file instead of opening a "
            "viewer (without a display the default is reports/<run-id>/view.rrd; the run folder "
            "is only read)."
        ),
    ] = None,
    runs_dir: RunsDir = Path("runs"),
) -> None:
    """Open the cells' goal recordings (goals.rrd) in the Rerun viewer, or write one .rrd."""
    from pggbench import view as viewing
    from pggbench.methods import MethodError, methods
    from pggbench.rundir import latest_run, resolve_run

    try:
        known = methods()
    except MethodError as err:
        fail(str(err))
    if method is not None and method not in known:
        fail(f"unknown method '{method}'; valid methods: {', '.join(known)}")
    if save is not None and save.suffix != ".rrd":
        fail(f"--save must name a .rrd file (got {save})")
    try:
        run_dir = resolve_run(run_name, runs_dir) if run_name is not None else latest_run(runs_dir)
        viewed = viewing.view_run(run_dir, task, method, seed, save, viewing.has_display())
    except (viewing.RecordingError, ValueError, KeyError) as err:
        fail(str(err))
    names = ", ".join(str(cell.relative_to(run_dir)) for cell in viewed.cells)
    if viewed.problem:
        console.print(
            f"could not start the viewer ({viewed.problem}); wrote a file instead", highlight=False
        )
    what = f"{len(viewed.cells)} recording(s) of run {run_dir.name}: {names}"
    if viewed.opened:
        where = f" {viewed.out}" if viewed.out else ""
        console.print(f"opened{where} in the Rerun viewer: {what}", highlight=False)
        return
    console.print(f"wrote {viewed.out}: {what}", highlight=False)
    console.print(f"open it with: {viewing.open_command(viewed.out)}", highlight=False)


def report(
    runs: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="RUN",
            help="Run ids in --runs-dir or paths to run directories; two or more are put side by "
            "side (before and after a change). None: the latest run in --runs-dir.",
            show_default=False,
        ),
    ] = None,
    runs_dir: RunsDir = Path("runs"),
    out: Annotated[
        Path | None,
        typer.Option(
            help="Folder for the report (default: reports/<run-id>, or reports/<runA>+<runB> for "
            "several runs). Each file is written atomically; files an earlier report wrote there "
            "(listed in its .pggbench-report.json) are replaced or, if stale, removed; nothing "
            "else in the folder is touched, and a folder of other files is refused.",
            show_default=False,
        ),
    ] = None,
    reps: Reps = 10_000,
    epochs: Annotated[
        int | None,
        typer.Option(
            help="Report every cell as of this epoch, leaving later ones out: runs of different "
            "budgets compared at one (a cell that reached it counts as done).",
            show_default="every epoch there is",
        ),
    ] = None,
) -> None:
    """Tables, statistics and figures (report.md, report.html, CSVs) of runs, from their files."""
    from pggbench import (
        report as reporting,  # reads run files only, never the training code
    )
    from pggbench.rundir import latest_run, resolve_run

    check_reps(reps)
    if epochs is not None and epochs < 1:
        fail(f"--epochs must be at least 1 (got {epochs})")
    try:
        paths = [resolve_run(name, runs_dir) for name in runs] if runs else [latest_run(runs_dir)]
        data = reporting.load_runs(paths, epochs)
        name = reporting.report_name(data) + (f"@epoch{epochs}" if epochs is not None else "")
        written = reporting.write_report(
            data, out if out is not None else Path("reports") / name, reps
        )
    except reporting.ReportError as err:
        fail(str(err))
    console.print(reporting.summary_table(written.summary))
    console.print(
        f"report: {written.out / 'report.md'} and {written.out / 'report.html'} "
        f"({len(written.files)} files)",
        highlight=False,
    )


def check(
    run_name: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="RUN...",
            help="Run id in --runs-dir, or a path to a run directory (default: "
            "the latest run in --runs-dir; name it in CI). Several runs of different tasks are "
            "checked as one (Figure 3's Easy and Hard runs).",
            show_default=False,
        ),
    ] = None,
    rules: Annotated[
        Path | None,
        typer.Option(
            help="The thresholds file (TOML) of absolute, relative and baseline rules, see "
            "docs/ci.md. Required.",
            show_default=False,
        ),
    ] = None,
    baseline: Annotated[
        str | None,
        typer.Option(
            help="A run to compare with (an id in --runs-dir, or a path): the reference of the "
            "rules file's baseline rules.",
            show_default=False,
        ),
    ] = None,
    runs_dir: RunsDir = Path("runs"),
    junit: Annotated[
        Path | None,
        typer.Option(
            help="Also write the results as JUnit XML to this file: one testcase per rule, a "
            "failure for each broken one.",
            show_default=False,
        ),
    ] = None,
    json_output: Annotated[
        bool,
        typer.Option("--json", help="Print the results as JSON on stdout instead of the table."),
    ] = False,
    reps: Reps = 10_000,
    partial: Annotated[
        bool,
        typer.Option(
            "--partial",
            help="Judge every rule on the epochs the run has, as if it were "
            "finished, instead of leaving those that read unfinished cells PENDING: for a run "
            "that will not be resumed.",
        ),
    ] = False,
    adaptive: Annotated[
        bool,
        typer.Option(
            "--adaptive",
            help="Judge the rules as `suite --adaptive` does (docs/adaptive.md): AdaStop's "
            "sequential test on the run's seeds in stages of the rules file's [adaptive] "
            "table; exit 1 where a rule fails or is undecided after the last stage, 3 where "
            "it waits for a stage's seeds.",
        ),
    ] = False,
    alpha: Alpha = None,
    stage_size: StageSize = None,
    stages: Stages = None,
) -> None:
    """Check a run against regression thresholds: exit 0 when every rule passes, 1 when one
    fails, 2 on bad input (rules file, run, a rule the run cannot answer), 3 when none fails
    but some wait for cells not finished (PENDING)."""
    from pggbench import check as checking
    from pggbench.report import ReportError

    if rules is None:
        fail("--rules FILE is required: the thresholds file (see docs/ci.md)")
    check_reps(reps)
    if junit is not None and junit.is_dir():
        fail(f"--junit {junit} is a directory; give a file name")
    try:
        loaded = checking.load_rules(rules)
    except checking.CheckError as err:
        fail(str(err))
    design = adaptive_design(loaded, adaptive, alpha, stage_size, stages)
    if design is not None:
        if named := [f for f, v in (("--baseline", baseline), ("--partial", partial)) if v]:
            fail(f"{', '.join(named)}: not with --adaptive (it judges the seeds the run has)")
        _check_adaptive(loaded, run_name, runs_dir, design, junit, json_output)
    try:
        checked = checking.run_check(rules, run_name, runs_dir, baseline, reps, partial)
    except (checking.CheckError, ReportError) as err:
        fail(str(err))
    if junit is not None:
        from pggbench.rundir import write_atomic

        try:
            write_atomic(junit, checking.junit_xml(checked))
        except OSError as err:
            fail(f"cannot write --junit {junit}: {err}")
    if json_output:
        typer.echo(checking.results_json(checked))
    else:
        print_check(checked)
    exit_of(checked)


def _check_adaptive(rules, run_name, runs_dir: Path, design, junit, json_output) -> None:
    """check --adaptive: the verdicts on the seeds the runs have, printed (or as JSON), in
    JUnit XML with --junit; exits with adaptive_rules.verdicts_exit."""
    from pggbench import adaptive_rules
    from pggbench import check as checking
    from pggbench import report as reporting
    from pggbench.rundir import latest_run, resolve_run, write_atomic

    names = [run_name] if isinstance(run_name, str) else list(run_name or [])
    try:
        paths = [resolve_run(name, runs_dir) for name in names] or [latest_run(runs_dir)]
        run = checking.merge_runs([reporting.load_run(p) for p in paths])
    except (checking.CheckError, reporting.ReportError) as err:
        fail(str(err))
    try:
        verdicts, _ = adaptive_rules.judge_rules(run, rules, design)
    except checking.CheckError as err:
        fail(str(err))
    if junit is not None:
        try:
            write_atomic(
                junit, adaptive_rules.verdicts_junit(verdicts, design, run.id, rules.source)
            )
        except OSError as err:
            fail(f"cannot write --junit {junit}: {err}")
    if json_output:
        typer.echo(adaptive_rules.verdicts_json(verdicts, design, run.id, rules.source))
    else:
        print_verdicts(verdicts, design)
    raise typer.Exit(adaptive_rules.verdicts_exit(verdicts))


def adaptive_design(rules, adaptive: bool, alpha, stage_size, stages):
    """The adaptive design (None without --adaptive): the flags over the rules file's
    [adaptive] table over the defaults; one line (exit 2) for a bad value or a rule the test
    cannot judge."""
    from pggbench.adaptive import Design
    from pggbench.adaptive_rules import unjudgeable

    flags = {"--alpha": alpha, "--stage-size": stage_size, "--stages": stages}
    if not adaptive:
        if named := [name for name, value in flags.items() if value is not None]:
            fail(f"{', '.join(named)}: for --adaptive only")
        return None
    table = rules.model.adaptive
    base: dict = table.model_dump() if table is not None else {"stages": 3}
    given = {
        k: v for k, v in zip(("alpha", "stage_size", "stages"), flags.values()) if v is not None
    }
    try:
        design = Design(**{**base, **given})
    except ValueError as err:
        fail(f"{rules.source}: {err}")
    if why := unjudgeable(rules):
        fail(f"{why}; --adaptive judges relative and absolute rules on the mean only")
    return design


def print_verdicts(verdicts, design) -> None:
    """The adaptive verdicts: a row a rule (verdict, stage, seeds, guarantee), then a line."""
    from rich.table import Table

    from pggbench.adaptive_rules import verdicts_frame, verdicts_line

    table = Table(
        "rule",
        "verdict",
        "seeds a method",
        "guarantee",
        title=f"adaptive: {design.stages} stages of {design.stage_size} seeds, "
        f"alpha {design.alpha:g}",
    )
    colour = {"holds": "green", "fails": "red", "undecided": "yellow", "skipped": "dim"}
    for row in verdicts_frame(verdicts, design).itertuples(index=False):
        table.add_row(
            row.rule,
            f"[{colour[row.verdict]}]{row.verdict}[/]: {row.decision}",
            str(row[3]),
            row.guarantee,
        )
    console.print(table)
    console.print(verdicts_line(verdicts), highlight=False)


def exit_of(checked) -> None:
    """check's and suite's exit code: 1 when a rule fails, else 3 when one is PENDING."""
    if checked.failed:
        raise typer.Exit(1)
    if checked.pending:
        raise typer.Exit(PENDING_EXIT)


def print_check(checked) -> None:
    from pggbench import check as checking

    console.print(checking.results_table(checked))
    console.print(checking.verdict(checked), highlight=False, markup=False)


def export(
    run_name: Annotated[
        str,
        typer.Argument(metavar="RUN", help="Run id in --runs-dir, or a path to a run directory."),
    ],
    dest: Annotated[
        Path | None,
        typer.Argument(
            metavar="DIR",
            help="--to tensorboard: the folder for the event files (the run goes "
            "to DIR/<run-id>/, rewritten whole each time).",
            show_default=False,
        ),
    ] = None,
    to: Annotated[
        str | None,
        typer.Option(
            "--to",
            help="The tracker: mlflow (pip install 'pggbench[mlflow]') or tensorboard "
            "(pip install 'pggbench[tensorboard]'), or a plug-in's (docs/trackers.md).",
            show_default=False,
        ),
    ] = None,
    tracking_uri: Annotated[
        str | None,
        typer.Option(
            help="--to mlflow: the MLflow tracking URI.",
            show_default="$MLFLOW_TRACKING_URI, else sqlite:///mlflow.db here",
        ),
    ] = None,
    experiment: Annotated[
        str, typer.Option(help="--to mlflow: the MLflow experiment.")
    ] = "pggbench",
    runs_dir: RunsDir = Path("runs"),
) -> None:
    """Export a run's metrics, config and recordings to MLflow or TensorBoard (docs/trackers.md);
    exporting again adds only what is new, so a run in training can be exported as it goes."""
    from pggbench import export as exporting  # reads run files only, never the training code
    from pggbench import trackers

    try:
        done = trackers.export_run(run_name, runs_dir, to, dest, tracking_uri, experiment)
    except exporting.ExportError as err:
        fail(str(err))
    for line in done.lines():
        console.print(line, highlight=False, markup=False)
