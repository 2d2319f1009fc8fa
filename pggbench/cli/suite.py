"""`pggbench suite`: a benchmark's runs made, resumed or extended, then checked and reported."""

from __future__ import annotations

import dataclasses
import os
import shlex
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer

import pggbench
from pggbench.cli.common import (
    MAX_SEEDS,
    MAX_WORKERS,
    check_count,
    check_reps,
    console,
    duration,
    fail,
    invoked_as,
    split,
)
from pggbench.cli.options import (
    Alpha,
    DropReplay,
    Quiet,
    Reps,
    RunsDir,
    Stages,
    StageSize,
    Workers,
    Yes,
)
from pggbench.cli.plan import print_plan
from pggbench.cli.results import adaptive_design, exit_of, print_check, print_verdicts
from pggbench.cli.run import RunOptions, run_with


def suite(
    file: Annotated[
        Path,
        typer.Argument(
            metavar="FILE",
            help="A suite: a rules file with [[runs]] tables (benchmarks/paper-fig3.toml).",
        ),
    ],
    runs_dir: RunsDir = Path("runs"),
    workers: Workers = None,
    seed_batch: Annotated[
        int,
        typer.Option(help="Seeds of a (task, method) in one process, updates batched, as for run."),
    ] = 1,
    drop_replay: DropReplay = False,
    check_only: Annotated[
        bool,
        typer.Option("--check-only", help="Train nothing: check and report the runs as they are."),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for the suite's report.", show_default="reports/<suite>"),
    ] = None,
    reps: Reps = 10_000,
    quiet: Quiet = False,
    yes: Yes = False,
    adaptive: Annotated[
        bool,
        typer.Option(
            "--adaptive",
            help="Seeds in stages, each claim with the seeds it needs (docs/adaptive.md): after "
            "each stage of the suite's [adaptive] table the rules are judged with AdaStop's "
            "sequential test, and a (task, method) gets more seeds only while a rule that "
            "reads it is undecided.",
        ),
    ] = False,
    alpha: Alpha = None,
    stage_size: StageSize = None,
    stages: Stages = None,
) -> None:
    """Reproduce a benchmark with one command: run every run the suite names (or resume it, or
    extend it to the suite's epochs and seeds), then check the suite's rules and write its
    report. Rerunning it after an interruption goes on where it stopped."""
    from pggbench import check as checking
    from pggbench import report as reporting

    check_reps(reps)
    check_count("--workers", workers, 1, MAX_WORKERS, "worker processes on this machine")
    check_count("--seed-batch", seed_batch, 1, MAX_SEEDS)
    try:
        rules = checking.load_rules(file)
    except checking.CheckError as err:
        fail(str(err))
    if not rules.model.runs:
        fail(
            f"suite {file} names no runs: add [[runs]] tables (id, task, methods, seeds, "
            "preset, epochs), or use `pggbench check` for a plain rules file"
        )
    design = adaptive_design(rules, adaptive, alpha, stage_size, stages)
    paths = [runs_dir / entry.id for entry in rules.model.runs]
    for entry, run_dir in zip(rules.model.runs, paths):  # all checked before any is trained
        if not check_only and (run_dir / "run.json").is_file():
            _check_suite_run(entry, run_dir)
    if not check_only and not yes and sys.stdin.isatty() and sys.stdout.isatty():
        _confirm_suite(file, rules.model.runs, paths, workers, seed_batch, design)
    how = (workers, seed_batch, quiet, drop_replay)
    if design is not None:
        from pggbench.adaptive_rules import verdicts_exit

        verdicts = _adaptive_suite(file, rules, paths, runs_dir, design, check_only, how)
        print_verdicts(verdicts, design)
        _write_report(file, paths, out, reps, (verdicts, design))
        raise typer.Exit(verdicts_exit(verdicts))
    for entry, run_dir in zip(rules.model.runs, paths):
        if check_only:
            continue
        options, args = _suite_run(entry, run_dir, runs_dir, how)
        console.print(
            f"suite {file.stem}, run {entry.id}: {invoked_as()} {shlex.join(args)}",
            highlight=False,
            soft_wrap=True,  # a command on one line, to copy whole, however long its paths
        )
        code = _run_here(options, args)
        if code != 0:
            fail(
                f"run {entry.id} ended with exit code {code}; run `{invoked_as()} suite {file} "
                f"--runs-dir {runs_dir}` again to go on",
                code,
            )
    # --check-only during a suite's campaign: a run not made yet has its rules pending
    # (with_plan); with none made, run_check names the first missing
    made = [p for p in paths if (p / "run.json").is_file()] if check_only else paths
    made = made or paths
    try:
        checked = checking.run_check(
            file, [str(p) for p in made], runs_dir, None, reps, plan=rules.model.runs
        )
        data = reporting.load_runs(made)
        written = reporting.write_report(data, out or Path("reports") / file.stem, reps)
    except (checking.CheckError, reporting.ReportError) as err:
        fail(str(err))
    console.print(reporting.summary_table(written.summary))
    print_check(checked)
    console.print(f"report: {written.out / 'report.md'}", highlight=False)
    exit_of(checked)


def _adaptive_suite(file: Path, rules, paths: list[Path], runs_dir: Path, design, check_only, how):
    """Stage after stage: make the runs with one stage of seeds (or finish them), judge every
    rule on the seeds so far (pggbench/adaptive_rules.py), grow only the (task, method) pairs an
    undecided rule reads, until every rule is decided or the last stage is judged. A suite
    interrupted goes on at the stage its seeds on disk are at: the judgement is a function of
    them. The rules' verdicts (adaptive_rules.RuleVerdict), in the file's order."""
    from pggbench.adaptive_rules import judge_rules
    from pggbench.check import CheckError
    from pggbench.task import TaskError, load_task

    entries = rules.model.runs
    try:
        pairs = [
            {(load_task(t).name, m) for t in split(e.task) for m in split(e.methods)}
            for e in entries
        ]
    except TaskError as err:
        fail(str(err))
    grow: dict[tuple[str, str], int] = {}
    for stage in range(design.stages + 1):
        for entry, run_dir, own in zip(entries, paths, pairs):
            wanted = {pair: n for pair, n in grow.items() if pair in own}
            if check_only or (stage > 0 and not wanted):
                continue
            made = (run_dir / "run.json").is_file()
            options, args = _stage_run(entry, run_dir, runs_dir, design.stage_size, wanted, how)
            step = f"stage {stage + 1}" if stage or not made else "the seeds it has"
            console.print(
                f"suite {file.stem}, {step}, run {entry.id}: {invoked_as()} {shlex.join(args)}",
                highlight=False,
                soft_wrap=True,
            )
            if code := _run_here(options, args):
                fail(
                    f"run {entry.id} ended with exit code {code}; run `{invoked_as()} suite "
                    f"{file} --adaptive --runs-dir {runs_dir}` again to go on",
                    code,
                )
        try:
            verdicts, needed = judge_rules(_judged_run(paths), rules, design)
        except CheckError as err:
            fail(str(err))
        if check_only or not needed:
            break
        if needed == grow:  # the seeds asked for last time did not come (a failed cell)
            fail(f"suite {file}: the seeds of the last stage are missing; see `pggbench show`")
        grow = needed
    return verdicts


def _judged_run(paths: list[Path]):
    """The suite's runs as one, as `check` merges them (cells no process trains: interrupted)."""
    from pggbench import check as checking
    from pggbench import report as reporting

    try:
        return checking.merge_runs(
            [reporting.load_run(p) for p in paths if (p / "run.json").is_file()]
        )
    except (checking.CheckError, reporting.ReportError) as err:
        fail(str(err))


def _stage_run(entry, run_dir: Path, runs_dir: Path, first: int, wanted: dict, how):
    """A stage's run: made with the first stage's seeds, or resumed (finishing its cells) and
    grown with --method-seeds to the seeds an undecided rule wants of each pair."""
    grown = [f"{task}/{method}={n}" for (task, method), n in sorted(wanted.items())]
    options, args = _suite_run(entry, run_dir, runs_dir, how)
    if (run_dir / "run.json").is_file():
        options = dataclasses.replace(options, seeds=None, method_seeds=tuple(grown))
        at = args.index("--seeds")
        del args[at : at + 2]
        args[3:3] = [x for g in grown for x in ("--method-seeds", g)]
    else:
        options = dataclasses.replace(options, seeds=first)
        args[args.index("--seeds") + 1] = str(first)
    return options, args


def _write_report(file: Path, paths: list[Path], out: Path | None, reps: int, adaptive) -> None:
    """The suite's report; `adaptive`: the rules' verdicts and the design, for its section."""
    from pggbench import report as reporting
    from pggbench.adaptive_rules import verdicts_frame

    verdicts, design = adaptive
    try:
        written = reporting.write_report(
            reporting.load_runs([p for p in paths if (p / "run.json").is_file()]),
            out or Path("reports") / file.stem,
            reps,
            adaptive=verdicts_frame(verdicts, design),
        )
    except reporting.ReportError as err:
        fail(str(err))
    console.print(f"report: {written.out / 'report.md'}", highlight=False)


def _suite_run(entry, run_dir: Path, runs_dir: Path, how) -> tuple[RunOptions, list[str]]:
    """One run of the suite: resumed (and grown to the suite's seeds and epochs) where it exists,
    else made; as RunOptions, and as the `pggbench run` arguments that ask for the same. `how`:
    the suite's (workers, seed_batch, quiet, drop_replay), passed on to every run. Asked once
    for the whole suite (or --yes, or no terminal), it never asks again (--yes)."""
    workers, seed_batch, quiet, drop_replay = how
    budget = ["--seeds", str(entry.seeds)] + (
        ["--epochs", str(entry.epochs)] if entry.epochs is not None else []
    )
    if (run_dir / "run.json").is_file():
        options = RunOptions(resume=str(run_dir), yes=True)
        args = ["run", "--resume", str(run_dir), "--yes", *budget]
    else:
        options = RunOptions(
            task=entry.task,
            methods=entry.methods,
            preset=entry.preset,
            runs_dir=runs_dir,
            run_id=entry.id,
            first_seed=entry.first_seed or None,
            yes=True,
        )
        args = [
            "run",
            "--task",
            entry.task,
            "--methods",
            entry.methods,
            "--preset",
            entry.preset,
            "--runs-dir",
            str(runs_dir),
            "--run-id",
            entry.id,
            "--yes",
            *budget,
        ] + (["--first-seed", str(entry.first_seed)] if entry.first_seed else [])
    options = dataclasses.replace(
        options,
        seeds=entry.seeds,
        epochs=entry.epochs,
        workers=workers,
        quiet=quiet,
        seed_batch=seed_batch,
        drop_replay=drop_replay,
    )
    args += (["--workers", str(workers)] if workers else []) + (["--quiet"] if quiet else [])
    args += ["--seed-batch", str(seed_batch)] if seed_batch != 1 else []
    args += ["--drop-replay"] if drop_replay else []
    return options, args


def _run_here(options: RunOptions, args: list[str]) -> int:
    """`pggbench run ARGS` in this process: its exit code, its messages and its files as a
    process of its own had them (run.json records ARGS as its command, `python -m pggbench`'s;
    an error no message handles prints its traceback and ends it with 1)."""
    argv = sys.argv
    sys.argv = [str(Path(pggbench.__file__).with_name("__main__.py")), *args]
    try:
        run_with(options)
    except typer.Exit as ended:
        return ended.exit_code
    except Exception:  # noqa: BLE001 - as the process's own ending would be
        traceback.print_exc()
        return 1
    finally:
        sys.argv = argv
    return 0


def _confirm_suite(
    file: Path, entries, paths: list[Path], workers, seed_batch: int, design=None
) -> None:
    """On a terminal, the suite's plan (each run's, as `run` prints it) and its total estimate,
    and one question when it is over an hour, as `run` asks; nothing is written before. An
    adaptive suite's plan is its first stage (stage_size seeds a method, or the cells a run
    has still to finish), with the most its stages can cost beside it."""
    from pggbench import grid
    from pggbench.methods import MethodError
    from pggbench.task import TaskError

    backend = grid.Backend("local", workers or os.cpu_count() or 1, seed_batch=seed_batch)
    total = 0.0
    for entry, run_dir in zip(entries, paths):
        try:
            if (run_dir / "run.json").is_file():
                grow = entry.seeds if design is None else None  # adaptive: the stage it is in
                record = grid.load_for_resume(run_dir, grow, entry.epochs)
                config, initial = record["config"], {}
                todo = [c for c in record["cells"] if c["status"] != grid.FINISHED]
            else:
                plan, initial = grid.plan_run(
                    split(entry.task),
                    split(entry.methods),
                    entry.seeds if design is None else design.stage_size,
                    entry.preset,
                    {"epochs": entry.epochs},
                    first_seed=entry.first_seed,
                )
                config, todo = plan.record_config(), plan.cells()
        except (grid.PlanError, grid.RunError, TaskError, MethodError) as err:
            fail(f"suite {file}, run {entry.id}: {err}")
        console.print(f"suite {file.stem}, run {entry.id}:", highlight=False)
        if todo:
            total += print_plan(config, todo, backend, initial)
        else:
            console.print("every cell is done", highlight=False)
    runs = f"{len(entries)} run{'s' if len(entries) != 1 else ''}"
    if design is None:
        console.print(
            f"suite {file.stem}: {runs}, one after another: about {duration(total)} in all",
            highlight=False,
        )
    else:
        console.print(
            f"suite {file.stem}: {runs}, this stage about {duration(total)}; each later stage "
            f"(up to {design.stages} in all, {design.stage_size} more seeds a method each) only "
            "for the methods an undecided rule reads",
            highlight=False,
        )
    if total > 3600 and not typer.confirm(
        f"This suite takes about {duration(total)}. Start it?", default=False
    ):
        console.print("nothing was started", highlight=False)
        raise typer.Exit(1)


def _check_suite_run(entry, run_dir: Path) -> None:
    """Refuse (one line) a run of the suite's id whose tasks, methods or preset are not the
    suite's: resuming it would never make the cells the suite's rules wait for."""
    from pggbench.rundir import RunFileError, read_run
    from pggbench.task import TaskError, load_task

    try:
        config = read_run(run_dir, complete=True)["config"]
        tasks = [load_task(name).name for name in split(entry.task)]
    except (RunFileError, TaskError) as err:
        fail(str(err))
    for what, theirs, ours in (
        ("tasks", sorted(config["tasks"]), sorted(tasks)),
        ("methods", sorted(config["methods"]), sorted(split(entry.methods))),
        ("preset", [config.get("preset")], [entry.preset]),
        ("first seed", [str(min(config["seeds"]))], [str(entry.first_seed)]),
    ):
        if theirs != ours:
            fail(
                f"{run_dir} is not the suite's run {entry.id}: it has {what} "
                f"{', '.join(map(str, theirs))}, the suite's [[runs]] table asks for "
                f"{', '.join(ours)}; move it away or give the suite another --runs-dir"
            )
