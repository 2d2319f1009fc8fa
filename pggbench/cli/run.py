"""`pggbench run`: check the flags, plan a new run or open one to resume, train it, summarise."""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console

from pggbench import config as settings  # pydantic only: keeps --help fast
from pggbench import is_ctrl_c
from pggbench.cli.common import (
    MAX_FIRST_SEED,
    MAX_SEEDS,
    MAX_WORKERS,
    check_count,
    check_device,
    console,
    duration,
    fail,
    invoked_as,
    resume_command,
    run_path,
    split,
)
from pggbench.cli.options import (
    Device,
    DropReplay,
    Quiet,
    RunsDir,
    Workers,
    Yes,
    given_settings,
    with_setting_flags,
)
from pggbench.cli.plan import check_memory, print_plan, warn_emulated_bf16
from pggbench.cli.progress import Reporter
from pggbench.rundir import CellStatus, shown


@with_setting_flags(before="pgg_distance")
def run(
    task: Annotated[
        str | None,
        typer.Option(
            help="Task name(s) from tasks/ or path(s) to task files, comma-separated.",
            show_default="hand-egg-rotate-fixed-easy, the paper's Easy",
        ),
    ] = None,
    methods: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated methods (`pggbench methods` lists them with what they do): "
            "ddpg, her (DDPG+HER), pgg (DDPG+HER+PGG), pgg-noher, hgg, mega, or a plug-in's.",
            show_default="ddpg,her,pgg",
        ),
    ] = None,
    seeds: Annotated[
        int | None,
        typer.Option(
            help="Number of seeds per method: seeds S..S+N-1 (S: --first-seed). With --resume: "
            "grow the run to N seeds.",
            show_default="5",
        ),
    ] = None,
    first_seed: Annotated[
        int | None,
        typer.Option(
            "--first-seed",
            metavar="S",
            help="A new run's first seed: its seeds are S..S+N-1, e.g. fresh seeds for a "
            "confirmation of what seeds 0..N-1 suggested, or one share of a grid split across "
            "machines. A resumed run keeps its own.",
            show_default="0",
        ),
    ] = None,
    method_seeds: Annotated[
        list[str] | None,
        typer.Option(
            "--method-seeds",
            metavar="[TASK/]METHOD=N",
            help="With --resume: grow one method's cells to N seeds from the run's first, of "
            "every task of the "
            "run or of TASK (repeatable; what an adaptive suite's next stage asks for).",
            show_default=False,
        ),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            help="Budget preset from the task file (quick, paper, authors, ...).",
            show_default="authors where every task has it, else paper",
        ),
    ] = None,
    epochs: Annotated[
        int | None,
        typer.Option(
            help="Override the preset's epochs. With --resume: extend every task of the run to N "
            "epochs (finished cells train on from their checkpoints).",
            show_default="the preset's",
        ),
    ] = None,
    pgg_distance: Annotated[
        str | None,
        typer.Option(
            help="The distance PGG minimises: task (the task's metric) or normalized (Euclidean "
            "after the goal normaliser); --method-option pgg.distance=D for pgg and pgg-noher.",
            show_default="task",
        ),
    ] = None,
    pgg_allow_drops: Annotated[
        bool,
        typer.Option(
            "--pgg-allow-drops",
            help="Let PGG pick goals achieved with the object off the palm; "
            "--method-option pgg.exclude_drops=false for pgg and pgg-noher.",
        ),
    ] = False,
    method_option: Annotated[
        list[str] | None,
        typer.Option(
            "--method-option",
            metavar="NAME.KEY=VALUE",
            help="A setting of a method of the run, over its task file's [method.NAME] table "
            "(repeatable; `pggbench methods` lists each method's settings): e.g. "
            "pgg.distance=normalized.",
            show_default=False,
        ),
    ] = None,
    device: Device = "cpu",
    workers: Workers = None,
    seed_batch: Annotated[
        int,
        typer.Option(
            help="Train up to N seeds of a (task, method) in one worker process, their updates "
            "batched: the same numbers and files as one cell a process (checked on the CPU), "
            "faster per core with "
            "--precision bf16 (benchmarks/LOG.md). With --backend ray: one Ray task a batch."
        ),
    ] = 1,
    drop_replay: DropReplay = False,
    backend: Annotated[
        str,
        typer.Option(
            help="local (worker processes on this machine) or ray (Ray tasks; needs "
            "pip install 'pggbench[ray]'; see docs/ray.md)."
        ),
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            help="Ray cluster address host:port (--backend ray).", show_default="start Ray here"
        ),
    ] = None,
    ray_cpus: Annotated[float, typer.Option(help="CPUs each Ray task reserves.")] = 1.0,
    ray_gpus: Annotated[
        float | None,
        typer.Option(
            help="GPUs each Ray task reserves.", show_default="1 with --device cuda, else 0"
        ),
    ] = None,
    ray_files: Annotated[
        str | None,
        typer.Option(
            help="copy (a cell writes on its node, the driver copies each epoch's files into the "
            "run directory through Ray) or shared (cells write the run directory itself: every node "
            "must see --runs-dir at the same path); docs/ray.md.",
            show_default="copy",
        ),
    ] = None,
    ray_scratch: Annotated[
        str | None,
        typer.Option(
            help="--ray-files copy: the folder (an absolute path on every node) cells train in.",
            show_default="the node's Ray temp dir",
        ),
    ] = None,
    runs_dir: RunsDir = Path("runs"),
    run_id: Annotated[
        str | None,
        typer.Option(
            help="Name of the new run directory.", show_default="time stamp and random suffix"
        ),
    ] = None,
    resume: Annotated[
        str | None,
        typer.Option(
            help="Finish the unfinished cells of this run (an id in --runs-dir, or a path); "
            "finished cells are not touched.",
            show_default=False,
        ),
    ] = None,
    yes: Yes = False,
    quiet: Quiet = False,
    track: Annotated[
        str | None,
        typer.Option(
            help="Log each epoch live into an experiment tracker as the cells write it: mlflow "
            "(pip install 'pggbench[mlflow]') or tensorboard (pip install "
            "'pggbench[tensorboard]'), or a plug-in's, as `pggbench export --to` maps a run "
            "(docs/trackers.md). The driver logs, never the cells: training is the same with it or "
            "without, and a tracker that fails warns once while the run goes on.",
            show_default=False,
        ),
    ] = None,
    tracking_uri: Annotated[
        str | None,
        typer.Option(
            help="--track mlflow: the MLflow tracking URI.",
            show_default="$MLFLOW_TRACKING_URI, else sqlite:///mlflow.db here",
        ),
    ] = None,
    experiment: Annotated[
        str | None,
        typer.Option(help="--track mlflow: the MLflow experiment.", show_default="pggbench"),
    ] = None,
    track_dir: Annotated[
        Path | None,
        typer.Option(
            help="--track tensorboard: the folder for the event files (the run goes to "
            "DIR/<run-id>/, as `pggbench export --to tensorboard DIR` writes it).",
            show_default=False,
        ),
    ] = None,
    **setting_flags: Any,
) -> None:
    """Train every (task, method, seed) cell into a new run directory, or resume one."""
    run_with(
        RunOptions(
            task=task,
            methods=methods,
            seeds=seeds,
            first_seed=first_seed,
            method_seeds=tuple(method_seeds or ()),
            preset=preset,
            epochs=epochs,
            settings=given_settings(setting_flags),
            pgg_distance=pgg_distance,
            pgg_allow_drops=pgg_allow_drops,
            method_option=tuple(method_option or ()),
            device=device,
            workers=workers,
            seed_batch=seed_batch,
            drop_replay=drop_replay,
            backend=backend,
            address=address,
            ray_cpus=ray_cpus,
            ray_gpus=ray_gpus,
            ray_files=ray_files,
            ray_scratch=ray_scratch,
            runs_dir=runs_dir,
            run_id=run_id,
            resume=resume,
            yes=yes,
            quiet=quiet,
            track=track,
            tracking_uri=tracking_uri,
            experiment=experiment,
            track_dir=track_dir,
        )
    )


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """What `run` is asked, one field a flag with the flag's default, as parsed and not yet
    checked (run_with checks them); the setting flags (config.FLAGS) in `settings`: setting ->
    value, of the flags given."""

    task: str | None = None
    methods: str | None = None
    seeds: int | None = None
    first_seed: int | None = None  # a new run's seeds start here (None: 0)
    method_seeds: tuple[str, ...] = ()  # [TASK/]METHOD=N each, with resume
    preset: str | None = None
    epochs: int | None = None
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)  # the setting flags given
    pgg_distance: str | None = None  # aliases of --method-option pgg.distance / exclude_drops
    pgg_allow_drops: bool = False
    method_option: tuple[str, ...] = ()  # NAME.KEY=VALUE each
    device: str = "cpu"
    workers: int | None = None
    seed_batch: int = 1
    drop_replay: bool = False
    backend: str = "local"
    address: str | None = None
    ray_cpus: float = 1.0
    ray_gpus: float | None = None
    ray_files: str | None = None
    ray_scratch: str | None = None
    runs_dir: Path = Path("runs")
    run_id: str | None = None
    resume: str | None = None
    yes: bool = False
    quiet: bool = False
    track: str | None = None
    tracking_uri: str | None = None
    experiment: str | None = None
    track_dir: Path | None = None


def run_with(options: RunOptions) -> None:
    """`run` as a plain function (`suite` calls it for each of its runs): a Ctrl-C or SIGTERM at
    any moment ends it with one message, the state it left and exit 130 or 143."""
    stage: dict = {"run": None, "training": False}
    before = _sigterm_as_ctrl_c()
    try:
        _run(options, stage)
    except Exception as err:  # noqa: BLE001 - only a Ctrl-C in disguise is handled here
        if not is_ctrl_c(err):
            raise
        _interrupted_run(stage, err)
    except KeyboardInterrupt as err:  # Ctrl-C at any moment: one message, the state it left
        _interrupted_run(stage, err)
    finally:
        if before is not None:
            signal.signal(signal.SIGTERM, before)


class Terminated(KeyboardInterrupt):
    """SIGTERM (kill, `timeout`, Slurm's scancel or preemption) as the driver's Ctrl-C: its
    workers are stopped, checkpoints kept and the run marked interrupted."""


def _sigterm_as_ctrl_c():
    """Raise Terminated on SIGTERM from now on; returns the handler it replaced (None off the
    main thread, where no handler can be set)."""

    def terminated(signum, frame):
        raise Terminated

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, terminated)


def _interrupted_run(stage: dict, err: BaseException | None = None) -> NoReturn:
    by_sigterm = isinstance(err, Terminated) or isinstance(
        getattr(err, "__context__", None), Terminated
    )
    what = "terminated (SIGTERM)" if by_sigterm else "interrupted"
    if stage["run"] is None:
        message = f"{what} before the run started: nothing was written"
    elif stage["training"]:
        message = (
            f"{what}: finished cells and checkpoints are kept; resume with\n"
            f"  {resume_command(stage['run'])}"
        )
    else:
        message = (
            f"{what} before training; the run is unchanged. Resume it with\n"
            f"  {resume_command(stage['run'])}"
        )
    console.print(message, highlight=False)
    raise typer.Exit(128 + signal.SIGTERM if by_sigterm else 130) from None


def _run(o: RunOptions, stage: dict) -> None:
    """`run` in its steps: check the flags, open the run to resume or plan a new one, show the
    plan (and ask, on a terminal, if it is long), write the run, train it (with --track, the
    driver logs each epoch into the tracker), summarise."""
    from contextlib import nullcontext

    from pggbench import grid
    from pggbench.rundir import read_run, run_lock, write_json

    _check_run_flags(o)
    with ExitStack() as held:
        initial: dict[str, float | None] = {}
        if o.resume is not None:
            run_dir = stage["run"] = run_path(o.resume, o.runs_dir)
            record = _open_resume(run_dir, o, held)
            if record is None:
                return
            config = record["config"]
            todo = [c for c in record["cells"] if c["status"] != grid.FINISHED]
            _check_plugins(sorted({c["method"] for c in todo}))
        else:
            plan, initial = _plan_new(o)
            config, todo = plan.record_config(), plan.cells()
        chosen = _backend(o)
        if chosen.name == "local":  # a Ray cell's buffer is in its node's memory
            check_memory(config, todo, chosen)
            warn_emulated_bf16(config, todo)
        _confirm(print_plan(config, todo, chosen, initial), o.yes, o.resume is not None)
        try:
            if o.resume is None:
                run_dir = stage["run"] = _new_run_dir(plan, o.runs_dir, o.run_id)
                held.enter_context(run_lock(run_dir))
            else:
                write_json(run_dir / "run.json", record)  # new cells, if any, as pending
        except OSError as err:
            fail(
                f"cannot write the run in {o.runs_dir if o.resume is None else run_dir}: "
                f"{err.strerror or err}; nothing was written"
            )
        stage["training"] = True
        tracker = _live_tracker(run_dir, o)
        try:
            with Reporter(read_run(run_dir), o.quiet) as reporter, tracker or nullcontext():
                on_event = (
                    reporter.on_event
                    if tracker is None
                    else _both(reporter.on_event, tracker.on_event)
                )
                final = grid.run_cells(run_dir, chosen, on_event)
        except OSError as err:  # the driver's own run.json (a full disk)
            fail(
                f"run {run_dir} stopped: cannot write {err.filename or 'run.json'}: "
                f"{err.strerror or err}; free space, then resume with "
                f"{resume_command(run_dir)}",
                1,
            )
    for line in tracker.lines if tracker is not None else []:
        console.print(line, highlight=False, markup=False)
    _summarise(final, run_dir)


def _resume_refusals(o: RunOptions) -> list[str]:
    """The flags given that would change a resumed run's config."""
    return [
        name
        for name, value in (
            ("--task", o.task),
            ("--methods", o.methods),
            ("--preset", o.preset),
            ("--run-id", o.run_id),
            ("--first-seed", o.first_seed),
            *((flag.name, o.settings.get(flag.setting)) for flag in settings.FLAGS),
            ("--pgg-distance", o.pgg_distance),
            ("--pgg-allow-drops", o.pgg_allow_drops or None),
            ("--method-option", o.method_option or None),
            ("--device", None if o.device == "cpu" else o.device),
        )
        if value is not None
    ]


def _overrides(o: RunOptions) -> dict:
    """A new run's settings from the flags (None: the task file's, else the default)."""
    return {"epochs": o.epochs, **o.settings, "device": o.device}


def _check_plugins(names: list[str]) -> None:
    """A broken method plug-in is refused where it is asked for, and only there."""
    from pggbench.methods import MethodError, check_methods

    try:
        check_methods(names)
    except MethodError as err:
        fail(str(err))


def _check_track_flags(o: RunOptions) -> None:
    """--track's extra is checked before anything is written; whether the tracker answers is
    not (a tracker that fails is a warning, never a reason not to train)."""
    if (o.track, o.tracking_uri, o.experiment, o.track_dir) == (None, None, None, None):
        return  # nothing to check: no tracker is imported
    from pggbench import trackers
    from pggbench.export import ExportError

    options = trackers.Options("RUN", o.track_dir, o.tracking_uri, o.experiment)
    try:
        trackers.check_live(o.track, options)
    except ExportError as err:
        fail(str(err))


def _live_tracker(run_dir: Path, o: RunOptions):
    """The driver's tracker for --track (None without it); its one warning goes to stderr."""
    if o.track is None:
        return None
    from pggbench import trackers

    def warn(line: str) -> None:
        err = Console(stderr=True, soft_wrap=True, highlight=False)
        err.print("[bold yellow]warning:[/] ", end="")
        err.print(line, markup=False)

    options = trackers.Options(str(run_dir), o.track_dir, o.tracking_uri, o.experiment)
    return trackers.open_live(o.track, run_dir, options, warn, invoked_as())


def _both(first, second):
    def on_event(kind: str, cell: dict) -> None:
        first(kind, cell)
        second(kind, cell)

    return on_event


def _check_run_flags(o: RunOptions) -> None:
    check_count("--workers", o.workers, 1, MAX_WORKERS, "worker processes on this machine")
    if o.backend not in ("local", "ray"):
        fail(f"unknown backend '{o.backend}'; valid backends: local, ray")
    check_device(o.device)
    check_count("--seeds", o.seeds, 1, MAX_SEEDS)
    check_count("--first-seed", o.first_seed, 0, MAX_FIRST_SEED, "a seed is a 32-bit number")
    if o.method_seeds and o.resume is None:
        fail("--method-seeds grows a run's cells: it goes with --resume RUN")
    if o.epochs is not None and o.epochs < 1:
        fail(f"--epochs must be at least 1 (got {o.epochs})")
    check_count("--seed-batch", o.seed_batch, 1, MAX_SEEDS)
    _check_track_flags(o)


def _open_resume(run_dir: Path, o: RunOptions, held: ExitStack) -> dict | None:
    """The run's record, locked for this process, grown by --seeds and --epochs; None when
    every cell is done."""
    from pggbench import grid
    from pggbench.rundir import RunFileError, RunLocked, read_run, refuse_links_in, run_lock

    if refused := _resume_refusals(o):
        fail(
            f"--resume continues a run with its own config; {', '.join(refused)} cannot "
            "change it (only --seeds and --epochs can grow it)"
        )
    if not (run_dir / "run.json").is_file():
        fail(f"no run at {run_dir} (no run.json); `pggbench ls --runs-dir {o.runs_dir}` lists runs")
    try:
        read_run(run_dir, complete=True)  # refused before anything (the lock) is written
        refuse_links_in(run_dir)  # a planted link would have training write through it
        held.enter_context(run_lock(run_dir))
        grow = _method_seeds(o.method_seeds, read_run(run_dir, complete=True))
        record = grid.load_for_resume(run_dir, o.seeds, o.epochs, grow)
    except (RunFileError, RunLocked, grid.RunError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot resume run {run_dir}: {err.strerror or err} (its folder must be writable)")
    if all(c["status"] == grid.FINISHED for c in record["cells"]):
        console.print(
            f"run {run_dir}: every cell is done; nothing to resume (--epochs N trains it on)",
            highlight=False,
        )
        return None
    _note_other_machine(run_dir, record)
    return record


def _method_seeds(texts: tuple[str, ...], record: dict) -> dict[tuple[str, str], int]:
    """--method-seeds [TASK/]METHOD=N, each: (task, method) -> N, for every task of the run
    where TASK is not given. One line (exit 2) for a malformed one or a count out of range."""
    grow: dict[tuple[str, str], int] = {}
    for text in texts:
        target, _, count = text.partition("=")
        task, _, method = target.strip().rpartition("/")
        if not (method and count.strip().isdigit()):
            fail(f"--method-seeds {text}: not [TASK/]METHOD=N (e.g. pgg=10 or my-task/pgg=10)")
        seeds = int(count)
        check_count("--method-seeds", seeds, 1, MAX_SEEDS)
        for name in [task] if task else list(record["config"]["tasks"]):
            grow[(name, method)] = max(seeds, grow.get((name, method), 0))
    return grow


def _note_other_machine(run_dir: Path, record: dict) -> None:
    """One line when the run's last session ran on another kind of CPU than this one (its
    last segment's host, else run.json's): its cells go on with other floating-point numbers
    than they would have there (not an error). The driver's CPU: with Ray, cells record their
    nodes' in trained_on."""
    from pggbench.rundir import cpu_name

    hosts = [s.get("host") for s in record.get("segments") or [] if isinstance(s, dict)]
    hosts = [h for h in [record.get("host"), *hosts] if isinstance(h, dict) and h.get("cpu")]
    if hosts and hosts[-1]["cpu"] != cpu_name():
        console.print(
            f"note: run {run_dir} was last trained on a {hosts[-1]['cpu']}, this "
            f"machine is a {cpu_name()}: the cells computed here give other "
            "floating-point numbers than they would there (each cell's config.json "
            "records, in trained_on, where its epochs were computed)",
            highlight=False,
        )


MAX_RUN_ID = 200  # bytes: a folder name (NAME_MAX is 255 on most file systems), with room


def _longest_name(runs_dir: Path) -> int:
    """The longest run id: MAX_RUN_ID, or less where the file system of runs_dir (or of the
    nearest folder above it that exists) takes shorter names."""
    folder = runs_dir.absolute()
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    try:
        return min(MAX_RUN_ID, os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return MAX_RUN_ID


def _plan_new(o: RunOptions):
    from pggbench import grid
    from pggbench.methods import MethodError, check_methods, method_options
    from pggbench.task import TaskError

    run_id, runs_dir = o.run_id, o.runs_dir
    if run_id is not None:
        if not run_id or "/" in run_id or run_id.startswith("."):
            fail(f"--run-id '{run_id}' is not a plain folder name")
        longest = _longest_name(runs_dir)
        if len(run_id.encode()) > longest:
            fail(
                f"--run-id is {len(run_id.encode())} bytes long; a run id is at most "
                f"{longest} (a folder name, and part of its report's)"
            )
        if (runs_dir / run_id).exists():
            fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")
    try:
        check_methods(split(o.methods or "ddpg,her,pgg"))  # a broken plug-in asked for by name
        return grid.plan_run(
            split(o.task or grid.DEFAULT_TASK),
            split(o.methods or "ddpg,her,pgg"),
            o.seeds or 5,
            o.preset,
            _overrides(o),
            method_options(o.method_option, o.pgg_distance, o.pgg_allow_drops),
            first_seed=o.first_seed or 0,
        )
    except (grid.PlanError, TaskError, MethodError) as err:
        fail(str(err))


def _backend(o: RunOptions):
    """The backend the flags ask for, Ray's connected (its flags checked first)."""
    from pggbench import grid, ray_backend

    backend, address, ray_files, ray_scratch = o.backend, o.address, o.ray_files, o.ray_scratch
    ray_cpus, ray_gpus, device = o.ray_cpus, o.ray_gpus, o.device
    gpus = ray_gpus if ray_gpus is not None else (1.0 if device.startswith("cuda") else 0.0)
    if backend != "ray" and (ray_files or ray_scratch) is not None:
        fail(f"{'--ray-files' if ray_files is not None else '--ray-scratch'} is for --backend ray")
    if ray_files not in (None, *ray_backend.FILE_MODES):
        fail(f"unknown --ray-files '{ray_files}'; valid: {', '.join(ray_backend.FILE_MODES)}")
    if ray_scratch is not None and ray_files == ray_backend.SHARED:
        fail("--ray-scratch is for --ray-files copy (shared cells write the run directory)")
    if ray_scratch is not None and not os.path.isabs(ray_scratch):
        fail(
            f"--ray-scratch {ray_scratch} is not an absolute path (each Ray node resolves it "
            "on its own)"
        )
    if backend == "ray":
        try:
            grid.connect_ray(address)
        except ImportError:
            fail("--backend ray needs Ray: pip install 'pggbench[ray]'")
        except (ConnectionError, ValueError, RuntimeError) as err:
            fail(f"cannot reach the Ray cluster at {address}: {err}")
        if ray_scratch is not None:
            try:
                ray_backend.check_scratch(ray_scratch, ray_cpus, gpus)
            except ray_backend.ScratchError as err:
                fail(str(err))
    return grid.Backend(
        backend,
        o.workers or os.cpu_count() or 1,
        address,
        ray_cpus,
        gpus,
        ray_files or ray_backend.COPY,
        ray_scratch,
        seed_batch=o.seed_batch,
        keep_replay=not o.drop_replay,
    )


def _confirm(seconds: float, yes: bool, resuming: bool) -> None:
    """On a terminal, a plan of over an hour asks before it starts (--yes does not ask)."""
    if seconds > 3600 and not yes and sys.stdin.isatty() and sys.stdout.isatty():
        if not typer.confirm(
            f"This plan takes about {duration(seconds)}. Start it?", default=False
        ):
            console.print(
                "nothing was started" + ("; the run is unchanged" if resuming else ""),
                highlight=False,
            )
            raise typer.Exit(1)


def _new_run_dir(plan, runs_dir: Path, run_id) -> Path:
    from pggbench import grid

    try:
        return grid.new_run(plan, runs_dir, run_id)
    except FileExistsError:
        fail(f"run '{run_id}' already exists in {runs_dir}; choose another --run-id")


def _summarise(final: dict, run_dir: Path) -> None:
    statuses = [c["status"] for c in final["cells"]]
    failed = [c for c in final["cells"] if c["status"] == CellStatus.FAILED]
    console.print(
        f"run {run_dir}: {statuses.count('done')}/{len(statuses)} cells done"
        + (f", [red]{len(failed)} failed[/]" if failed else ""),
        highlight=False,
    )
    for cell in failed:
        console.print(
            f"  [red]failed[/] {shown(cell['folder'])}: {shown(cell['error'])} "
            f"(log: {shown(run_dir / cell['folder'] / 'log.txt')})",
            highlight=False,
        )
    if failed:
        console.print(
            f"after fixing the cause, rerun them with\n  {resume_command(run_dir)}",
            highlight=False,
        )
        raise typer.Exit(1)
