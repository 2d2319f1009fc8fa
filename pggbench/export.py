"""`pggbench export`: a run's files into an experiment tracker, MLflow or TensorBoard.

Only the plain files of the run-directory contract (runs/README.md) are read: run.json and, per
cell, config.json, metrics.csv and goals.rrd (and the run's report folder, reports/<run-id>, when
there is one). Nothing in the run folder is written. docs/trackers.md is the user's guide.

MLflow (`pip install 'pggbench[mlflow]'`): one parent MLflow run per pggbench run, tagged
`pggbench_run_id`, with one nested MLflow run per cell, tagged `pggbench_cell` (its folder). An
export first looks these up by their tags, so exporting again adds only the epochs not logged
yet (per metric, by step = env_steps): never a second run, never a second point. A run still in
training exports what it has; a later export adds the rest. `pggbench run --track mlflow`
(LiveTracker) logs the same content from the run's driver as each epoch is written.

TensorBoard (`pip install 'pggbench[tensorboard]'`): event files written with tensorboardX into
DIR/<run-id>/<task>/<method>/seed_<k>/, the run's subfolder rewritten whole each time (built
beside it, then swapped in), so a second export never duplicates a scalar either.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import re
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pggbench.rundir import (
    CorruptFile,
    RunFileError,
    created_at,
    numeric_column,
    read_csv_strict,
    read_json,
    read_run,
    refuse_links_in,
    resolve_run,
    run_is_active,
)

TARGETS = ("mlflow", "tensorboard")
DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"  # MLflow's own default: what `mlflow ui` opens
DEFAULT_EXPERIMENT = "pggbench"
RUN_TAG = "pggbench_run_id"  # on the parent and on every cell's MLflow run
CELL_TAG = "pggbench_cell"  # on a cell's MLflow run: its folder in the run, task/method/seed_k
KIND_TAG = "pggbench_kind"  # "run" (the parent) or "cell"
TB_MARKER = ".pggbench-export.json"  # in DIR/<run-id>/: written by this module, so replaceable
# the columns that say where a row is, not how the cell did: not hparams metrics in TensorBoard
INDEX_COLUMNS = ("epoch", "env_steps", "updates", "wall_time_s")
MLFLOW_BATCH = 1000  # MLflow's limit on the metrics of one log_batch (params: 100, tags: 100)


class ExportError(ValueError):
    """A run that cannot be exported, a missing extra, a bad destination: one line."""


# -- reading the run ------------------------------------------------------------------------------


@dataclass
class CellData:
    folder: str
    path: Path
    task: str
    method: str
    label: str
    seed: int
    status: str  # as `ls` shows it: running/pending in a run nobody trains: interrupted
    config: dict  # the resolved training config (config.json, else run.json's)
    metrics: pd.DataFrame  # every metrics.csv column as numbers, one row per epoch
    started_ms: int
    finished_ms: int | None

    @property
    def name(self) -> str:
        return f"{self.task} {self.label} seed {self.seed}"

    def timestamps_ms(self) -> list[int]:
        """When each epoch ended: the cell's start plus wall_time_s (the start alone without)."""
        if "wall_time_s" not in self.metrics:
            return [self.started_ms] * len(self.metrics)
        return [
            self.started_ms + (0 if math.isnan(s) else round(s * 1000))
            for s in self.metrics["wall_time_s"]
        ]


@dataclass
class RunData:
    id: str
    path: Path
    record: dict
    created_ms: int
    cells: list[CellData]

    @property
    def status(self) -> str:
        statuses = {c.status for c in self.cells}
        if statuses <= {"done"}:
            return "done"
        for status in ("running", "pending", "failed"):
            if status in statuses:
                return status
        return "interrupted"


def _ms(when: object) -> int | None:
    """run.json `created` in milliseconds (rundir.created_at's reading of it)."""
    stamp = created_at({"created": when})
    return None if math.isinf(stamp) else round(stamp * 1000)


def read_metrics(path: Path) -> pd.DataFrame:
    """metrics.csv, every column as numbers (NaN where empty): an empty frame before the first
    epoch; CorruptFile when a value is not a number, epoch or env_steps is missing, or the
    epochs do not increase."""
    frame = read_csv_strict(path)
    if frame is None or not len(frame.columns):
        return pd.DataFrame({"epoch": pd.Series(dtype=int), "env_steps": pd.Series(dtype=int)})
    for column in ("epoch", "env_steps"):
        if column not in frame.columns:
            raise CorruptFile(path, f"no column '{column}'")
    frame = pd.DataFrame(
        {c: numeric_column(frame, str(c), path, c in ("epoch", "env_steps")) for c in frame.columns}
    )
    for column in ("epoch", "env_steps"):
        frame[column] = frame[column].astype(int)
    if len(frame) > 1 and not (frame["epoch"].diff().iloc[1:] > 0).all():
        raise CorruptFile(path, "its epochs do not increase")
    return frame


def read_export_run(run_dir: Path, active: bool | None = None) -> RunData:
    """The run's files as exports need them; ExportError (one line) when one is bad. active:
    whether a live process trains the run (default: whether one holds its lock)."""
    try:
        record = read_run(run_dir)
    except RunFileError as err:
        raise ExportError(str(err)) from None
    run_id = run_dir.resolve().name  # the folder's name, as report, check and view use
    created_ms = _ms(record.get("created")) or 0
    active = run_is_active(run_dir) if active is None else active
    cells = [
        read_export_cell(run_dir, record, cell, created_ms, active) for cell in record["cells"]
    ]
    return RunData(run_id, run_dir, record, created_ms, cells)


def read_export_cell(
    run_dir: Path, record: dict, cell: dict, created_ms: int, active: bool
) -> CellData:
    """One cell of run.json (`cell`, its entry there) with its config.json and metrics.csv."""
    config = got if isinstance(got := record.get("config"), dict) else {}
    labels = got if isinstance(got := config.get("method_labels"), dict) else {}
    tasks = got if isinstance(got := config.get("tasks"), dict) else {}
    folder = run_dir / cell["folder"]
    try:
        cell_config = read_json(folder / "config.json")
        metrics = read_metrics(folder / "metrics.csv")
    except RunFileError as err:
        raise ExportError(str(err)) from None
    status = str(cell["status"])
    if status == "done" and not (folder / "metrics.csv").is_file():
        raise ExportError(
            f"{folder / 'metrics.csv'} is missing, but run.json says the cell is done"
        )
    if status in ("running", "pending") and not active:
        status = "interrupted"
    settings = (cell_config or {}).get("config")
    if not isinstance(settings, dict):
        settings = tasks.get(cell["task"]) if isinstance(tasks.get(cell["task"]), dict) else {}
    method = str(cell["method"])
    label = str(labels.get(method) or (cell_config or {}).get("method_label") or method)
    return CellData(
        folder=str(cell["folder"]),
        path=folder,
        task=str(cell["task"]),
        method=method,
        label=label,
        seed=int(cell["seed"]),
        status=status,
        config=settings,
        metrics=metrics,
        started_ms=_ms(cell.get("started")) or created_ms,
        finished_ms=_ms(cell.get("finished")),
    )


def _flat(config: dict) -> dict[str, str]:
    """A config as MLflow params: each value as str() gives it ([64, 64], True, None, 0.001)."""
    return {str(k): str(v) for k, v in config.items()}


# -- the command ----------------------------------------------------------------------------------


@dataclass
class Exported:
    """What an export did, for the command to print."""

    target: str
    where: str  # the tracking URI or the folder
    run_id: str
    cells: int
    epochs_new: int
    epochs_before: int  # already in the tracker (MLflow); 0 for TensorBoard's rewrite
    open_command: str
    experiment: str | None = None
    parent_run: str | None = None
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        if self.target == "mlflow":
            head = (
                f"exported run {self.run_id} to MLflow experiment '{self.experiment}' at "
                f"{self.where} (parent run {self.parent_run}): {self.cells} cell(s), "
                f"{self.epochs_new} epoch(s) new, {self.epochs_before} already there"
            )
        else:
            head = (
                f"exported run {self.run_id} to TensorBoard event files in {self.where}: "
                f"{self.cells} cell(s), {self.epochs_new} epoch(s)"
            )
        return [head, *self.notes, f"open it with: {self.open_command}"]


def export(
    run_name: str,
    runs_dir: Path,
    to: str | None,
    dest: Path | None = None,
    tracking_uri: str | None = None,
    experiment: str = DEFAULT_EXPERIMENT,
    reports_dir: Path = Path("reports"),
) -> Exported:
    """`pggbench export RUN --to mlflow|tensorboard [DIR]`; ExportError (one line) on bad input."""
    if to is None:
        raise ExportError(f"--to is required: one of {', '.join(TARGETS)}")
    if to not in TARGETS:
        raise ExportError(f"unknown --to '{to}'; valid choices: {', '.join(TARGETS)}")
    if to == "mlflow" and dest is not None:
        raise ExportError(
            f"DIR ({dest}) is for --to tensorboard; MLflow's destination is --tracking-uri"
        )
    if to == "tensorboard" and dest is None:
        raise ExportError(
            "--to tensorboard needs DIR, the folder for the event files: "
            f"pggbench export {run_name} --to tensorboard DIR"
        )
    if to == "tensorboard" and tracking_uri is not None:
        raise ExportError("--tracking-uri is for --to mlflow")
    try:
        run_dir = resolve_run(run_name, runs_dir)
        refuse_links_in(run_dir)  # a linked goals.rrd would upload the file it points at
    except RunFileError as err:
        raise ExportError(str(err)) from None
    data = read_export_run(run_dir)
    if to == "mlflow":
        return export_mlflow(data, tracking_uri, experiment, reports_dir / data.id)
    return export_tensorboard(data, dest)


def _missing_extra(extra: str, err: ImportError, flag: str = "--to") -> ExportError:
    module = getattr(err, "name", None) or extra
    return ExportError(
        f"{flag} {extra} needs the {extra} extra ({module} cannot be imported): "
        f"pip install 'pggbench[{extra}]'"
    )


# -- MLflow ---------------------------------------------------------------------------------------

MLFLOW_STATUS = {
    "done": "FINISHED",
    "failed": "FAILED",
    "interrupted": "KILLED",
    "running": "RUNNING",
    "pending": "SCHEDULED",
}


@contextmanager
def _quiet_mlflow() -> Iterator[None]:
    """MLflow and alembic log INFO lines (creating the database tables) on stderr, and a client
    of a tracking server prints two "View run" lines on stdout for every run it terminates."""
    loggers = [logging.getLogger(n) for n in ("mlflow", "alembic")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    quiet = "MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT"
    was = os.environ.get(quiet)
    os.environ[quiet] = "true"
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
        if was is None:
            os.environ.pop(quiet, None)
        else:
            os.environ[quiet] = was


def _quote(value: str) -> str:
    """A string literal for an MLflow search filter."""
    if "'" not in value:
        return f"'{value}'"
    if '"' not in value:
        return f'"{value}"'
    raise ExportError(
        f"run id {value!r} holds both kinds of quote, which an MLflow search "
        "cannot match; rename the run folder"
    )


def resolved_tracking_uri(tracking_uri: str | None) -> str:
    """--tracking-uri, else MLFLOW_TRACKING_URI, else sqlite:///mlflow.db in this folder."""
    return tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI


def export_mlflow(
    data: RunData,
    tracking_uri: str | None = None,
    experiment: str = DEFAULT_EXPERIMENT,
    report_dir: Path | None = None,
) -> Exported:
    try:
        import mlflow  # noqa: F401
        from mlflow.entities import Metric, Param, RunTag
        from mlflow.exceptions import MlflowException
        from mlflow.tracking import MlflowClient
    except ImportError as err:
        raise _missing_extra("mlflow", err) from None
    uri = resolved_tracking_uri(tracking_uri)
    _refuse_inside_run(uri, data)
    _check_server(uri)
    with _quiet_mlflow():
        try:
            client = MlflowClient(tracking_uri=uri)
            return _export_mlflow(client, data, uri, experiment, report_dir, Metric, Param, RunTag)
        except MlflowException as err:
            raise ExportError(f"MLflow at {uri}: {_one_line(err.message)}") from None


def _one_line(text: object) -> str:
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return " ".join(lines[:1]) if lines else "(no message)"


def _check_server(uri: str, timeout_s: float = 5.0) -> None:
    """Fail fast: MLflow's client retries a dead server with backoff for minutes, silently."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(uri)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            return
    except (OSError, ValueError) as err:
        raise ExportError(f"no MLflow tracking server answers at {uri} ({err})") from None


def _sqlite_file(uri: str) -> Path | None:
    """The database file of a sqlite:/// URI (None for another store, or one in memory)."""
    if not uri.startswith("sqlite:///") or uri.endswith(":memory:"):
        return None
    return Path(uri[len("sqlite:///") :])


def _refuse_inside_run(uri: str, data: RunData) -> None:
    """The run folder is only read (runs/README.md): no database inside it."""
    db = _sqlite_file(uri)
    if db is not None and db.resolve().is_relative_to(data.path.resolve()):
        raise ExportError(
            f"the MLflow database {db} would be inside the run folder "
            f"{data.path}, which export only reads; give a --tracking-uri "
            "outside it (or run export from another folder)"
        )


def _artifact_location(uri: str, name: str) -> str | None:
    """A new experiment's artifact folder: for a SQLite store, mlruns/<name> beside the database
    file (MLflow's own default is ./mlruns of whichever folder the command ran in, so an
    absolute --tracking-uri left its artifacts behind there); MLflow's default otherwise."""
    database = _sqlite_file(uri)
    if database is None:
        return None
    # MLflow reads the location as a URI: a folder name of plain characters, never a path
    folder = re.sub(r"[^A-Za-z0-9._-]", "_", name).strip(".") or "experiment"
    return str(database.resolve().parent / "mlruns" / folder)


def _experiment_id(client, name: str, uri: str) -> str:
    found = client.get_experiment_by_name(name)
    if found is None:
        return client.create_experiment(name, artifact_location=_artifact_location(uri, name))
    if found.lifecycle_stage != "active":
        raise ExportError(
            f"MLflow experiment '{name}' is deleted; restore it (mlflow "
            f"experiments restore --experiment-id {found.experiment_id}) or give "
            "another --experiment"
        )
    return found.experiment_id


def _tracked_runs(client, experiment_id: str, run_id: str) -> list:
    """Every active MLflow run of this experiment tagged with this pggbench run id."""
    found, token = [], None
    while True:
        page = client.search_runs(
            [experiment_id],
            f"tags.{RUN_TAG} = {_quote(run_id)}",
            max_results=1000,
            order_by=["attributes.start_time ASC"],
            page_token=token,
        )
        found += list(page)
        token = page.token
        if not token:
            return found


def _run_tags(data: RunData) -> dict[str, str]:
    record = data.record
    config = got if isinstance(got := record.get("config"), dict) else {}
    git = got if isinstance(got := record.get("git"), dict) else {}
    versions = got if isinstance(got := record.get("versions"), dict) else {}
    tags = {
        RUN_TAG: data.id,
        "pggbench_run_dir": str(data.path.resolve()),
        "created": str(record.get("created")),
        "git_commit": str(git.get("commit")),
        "git_dirty": str(git.get("dirty")),
        "status": data.status,
    }
    if git.get("commit"):
        tags["mlflow.source.git.commit"] = str(git["commit"])
    for key in ("preset", "methods", "seeds"):
        if key in config:
            value = config[key]
            tags[key] = ",".join(map(str, value)) if isinstance(value, list) else str(value)
    if isinstance(config.get("tasks"), dict):
        tags["tasks"] = ",".join(config["tasks"])
    if isinstance(record.get("command"), list):
        tags["command"] = " ".join(map(str, record["command"]))[:5000]
    tags.update({f"version.{k}": str(v) for k, v in versions.items()})
    return tags


def _cell_tags(data: RunData, cell: CellData, parent_id: str) -> dict[str, str]:
    run_tags = _run_tags(data)
    tags = {
        k: v for k, v in run_tags.items() if k.startswith(("version.", "git_", "mlflow.source"))
    }
    tags.update(
        {
            RUN_TAG: data.id,
            CELL_TAG: cell.folder,
            KIND_TAG: "cell",
            "mlflow.parentRunId": parent_id,
            "task": cell.task,
            "method": cell.method,
            "method_label": cell.label,
            "seed": str(cell.seed),
            "status": cell.status,
        }
    )
    return tags


def _set_status(client, run, status: str, end_ms: int | None) -> None:
    wanted = MLFLOW_STATUS.get(status, "RUNNING")
    if run.info.status == wanted and (
        wanted not in ("FINISHED", "FAILED", "KILLED") or run.info.end_time is not None
    ):
        return
    if wanted in ("FINISHED", "FAILED", "KILLED"):
        client.set_terminated(run.info.run_id, wanted, end_time=end_ms)
    else:
        client.update_run(run.info.run_id, status=wanted)


def _chunks(items: list, size: int) -> Iterator[list]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _export_mlflow(
    client, data: RunData, uri: str, experiment: str, report_dir: Path | None, Metric, Param, RunTag
) -> Exported:
    experiment_id = _experiment_id(client, experiment, uri)
    notes: list[str] = []
    parent_id, children = _parent_run(client, data, experiment_id, notes, RunTag)
    new = before = 0
    for cell in data.cells:
        child_id = _cell_run(
            client, data, cell, experiment_id, parent_id, children, notes, Param, RunTag
        )
        added, logged = _cell_metrics(client, child_id, cell, Metric)
        new += added
        before += logged
        _cell_end(client, child_id, cell)
    _parent_end(client, data, parent_id, report_dir, notes)
    return Exported(
        "mlflow",
        uri,
        data.id,
        len(data.cells),
        new,
        before,
        _open_command(uri, experiment_id, parent_id),
        experiment,
        parent_id,
        notes,
    )


def _open_command(uri: str, experiment_id: str, parent_id: str) -> str:
    if uri.startswith(("http://", "https://")):
        return f"{uri.rstrip('/')}/#/experiments/{experiment_id}/runs/{parent_id}"
    return f"mlflow ui --backend-store-uri {uri}"


def _parent_run(
    client, data: RunData, experiment_id: str, notes: list[str], RunTag
) -> tuple[str, dict]:
    """The pggbench run's parent MLflow run (found by its tag, else made), its tags written;
    returns its id and the nested runs it already has, by cell folder."""
    tracked = _tracked_runs(client, experiment_id, data.id)
    parents = [r for r in tracked if r.data.tags.get(KIND_TAG) == "run"]
    if parents:
        parent = parents[0]
        if len(parents) > 1:
            notes.append(
                f"note: {len(parents)} MLflow parent runs carry {RUN_TAG}={data.id}; "
                f"exported into the first, {parent.info.run_id}"
            )
    else:
        parent = client.create_run(
            experiment_id,
            start_time=data.created_ms,
            run_name=data.id,
            tags={KIND_TAG: "run", RUN_TAG: data.id},
        )
    parent_id = parent.info.run_id
    for chunk in _chunks([RunTag(k, v) for k, v in _run_tags(data).items()], 100):
        client.log_batch(parent_id, tags=chunk)
    children: dict = {}
    for run in tracked:  # oldest first: a cell exported twice at once keeps the first
        if (
            run.data.tags.get(KIND_TAG) == "cell"
            and run.data.tags.get("mlflow.parentRunId") == parent_id
        ):
            children.setdefault(run.data.tags.get(CELL_TAG), run)
    return parent_id, children


def _cell_run(
    client,
    data: RunData,
    cell: CellData,
    experiment_id: str,
    parent_id: str,
    children: dict,
    notes: list[str],
    Param,
    RunTag,
    params: bool = True,
) -> str:
    """The cell's nested MLflow run (made when children lacks it, and added to children), its
    tags and, when `params`, its params written (the new ones: MLflow keeps a param's first
    value, and a note names any that changed); returns its MLflow run id."""
    child = children.get(cell.folder)
    if child is None:
        child = client.create_run(
            experiment_id,
            start_time=cell.started_ms,
            run_name=cell.name,
            tags={
                RUN_TAG: data.id,
                CELL_TAG: cell.folder,
                KIND_TAG: "cell",
                "mlflow.parentRunId": parent_id,
            },
        )
        children[cell.folder] = child
    child_id = child.info.run_id
    tags = [RunTag(k, v) for k, v in _cell_tags(data, cell, parent_id).items()]
    for chunk in _chunks(tags, 100):
        client.log_batch(child_id, tags=chunk)
    if not params:
        return child_id
    wanted = _flat(cell.config)
    have = child.data.params
    changed = sorted(k for k in wanted if k in have and have[k] != wanted[k])
    if changed:  # MLflow params are write-once; `--resume --epochs N` raises epochs
        notes.append(
            f"note: {cell.folder}: MLflow keeps the first value of param(s) "
            + ", ".join(f"{k} ({have[k]}, now {wanted[k]})" for k in changed)
        )
    fresh = [Param(k, v) for k, v in wanted.items() if k not in have]
    for chunk in _chunks(fresh, 100):
        client.log_batch(child_id, params=chunk)
    have.update({p.key: p.value for p in fresh})  # what MLflow holds now, for the next call
    return child_id


def _cell_end(client, child_id: str, cell: CellData) -> None:
    """The cell's artifacts (uploaded over earlier copies) and its status."""
    for name in ("config.json", "goals.rrd"):
        if (cell.path / name).is_file() and not (cell.path / name).is_symlink():
            client.log_artifact(child_id, str(cell.path / name))
    _set_status(client, client.get_run(child_id), cell.status, cell.finished_ms)


def _parent_end(
    client, data: RunData, parent_id: str, report_dir: Path | None, notes: list[str]
) -> None:
    """The parent's artifacts (run.json, the report folder when there is one) and status."""
    client.log_artifact(parent_id, str(data.path / "run.json"))
    if report_dir is not None and report_dir.is_dir():
        client.log_artifacts(parent_id, str(report_dir), "report")
        notes.append(f"report folder {report_dir} logged as the parent run's artifact 'report'")
    finished = [c.finished_ms for c in data.cells if c.finished_ms]
    _set_status(client, client.get_run(parent_id), data.status, max(finished) if finished else None)


def _cell_metrics(
    client, child_id: str, cell: CellData, Metric, logged: dict[str, set[int]] | None = None
) -> tuple[int, int]:
    """Log the epochs of metrics.csv this MLflow run lacks, per metric by step (env_steps);
    returns (epochs with something new, epochs that were all there already). logged: the
    steps MLflow holds per metric, read from MLflow for a metric it lacks and kept up to date
    (the live tracker's cache); without it every metric's history is read."""
    frame = cell.metrics
    steps = frame["env_steps"].tolist()
    stamps = cell.timestamps_ms()
    logged = {} if logged is None else logged
    metrics, new_rows = [], set()
    for column in map(str, frame.columns):
        if column not in logged:
            logged[column] = {m.step for m in client.get_metric_history(child_id, column)}
        have = logged[column]
        for row, (step, value, stamp) in enumerate(zip(steps, frame[column].tolist(), stamps)):
            if step in have or value is None or math.isnan(value):
                continue
            metrics.append(Metric(column, float(value), stamp, int(step)))
            new_rows.add(row)
    for chunk in _chunks(metrics, MLFLOW_BATCH):
        client.log_batch(child_id, metrics=chunk)
    for metric in metrics:
        logged[metric.key].add(metric.step)
    return len(new_rows), len(frame) - len(new_rows)


# -- live tracking: `pggbench run --track mlflow` -------------------------------------------------

TRACKERS = ("mlflow",)
CLOSE_WAIT_S = 60.0  # at the run's end, how long the driver waits for MLflow to catch up
INTERRUPTED_WAIT_S = 10.0  # the same after Ctrl-C or a driver error


def check_tracker(track: str) -> None:
    """`run --track`'s check before anything is written: ExportError (one line) for an unknown
    tracker or a missing extra. Whether the tracker answers is not checked here: one that does
    not is a warning once the run has started, never a reason not to train."""
    if track not in TRACKERS:
        raise ExportError(f"unknown --track '{track}'; valid choices: {', '.join(TRACKERS)}")
    try:
        import mlflow  # noqa: F401
        from mlflow.tracking import MlflowClient  # noqa: F401
    except ImportError as err:
        raise _missing_extra("mlflow", err, "--track") from None


class LiveTracker:
    """`pggbench run --track mlflow`: each epoch into MLflow as soon as the driver sees it.

    The driver (grid.run_cells) already reads every cell's metrics.csv twice a second for its
    progress, whichever backend runs the cells; its events ("start", "epoch", "end") come here.
    A thread of the driver does the MLflow work, with export's mapping: the parent run, a
    nested run per cell made when the cell starts, its tags and params, and for each event the
    rows of metrics.csv whose step MLflow lacks (the steps logged are kept, so an epoch costs one
    log_batch). When the run ends (or is interrupted) the thread exports the run as
    `pggbench export` does, so the MLflow content is what an export of the finished run gives,
    and a later export adds nothing. Neither the cells (other processes, which know nothing of
    this) nor the driver's loop ever wait on MLflow. The first failure is passed to `warn` once
    and ends the tracking; the run goes on.
    """

    def __init__(
        self,
        run_dir: Path,
        tracking_uri: str | None,
        experiment: str,
        warn: Callable[[str], None],
        report_dir: Path | None = None,
    ):
        self.run_dir = Path(run_dir)
        self.uri = resolved_tracking_uri(tracking_uri)
        self.experiment = experiment
        self.report_dir = report_dir
        self.lines: list[str] = []  # what the command prints when the run ends
        self.failed = False
        self._warn = warn
        self._warned = threading.Lock()
        self._notes: list[str] = []
        self._logged: dict[str, dict[str, set[int]]] = {}  # per cell folder and metric: steps
        self._status: dict[str, str] = {}
        self._epochs = 0
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="pggbench-track", daemon=True)

    def __enter__(self) -> LiveTracker:
        self._events.put(("open", None))
        self._thread.start()
        return self

    def on_event(self, kind: str, cell: dict) -> None:
        """grid.run_cells's on_event: queued, never waits, never raises."""
        if not self.failed:
            self._events.put((kind, dict(cell)))

    def __exit__(self, exc_type, exc, tb) -> None:
        self._events.put(("close", None))
        self._events.put(None)
        wait_s = CLOSE_WAIT_S if exc_type is None else INTERRUPTED_WAIT_S
        self._thread.join(wait_s)
        if self._thread.is_alive():
            self._fail_once(
                f"MLflow at {self.uri} had not caught up {wait_s:.0f} s after the run ended"
            )

    def _fail_once(self, reason: str) -> None:
        self.failed = True
        if self._warned.acquire(blocking=False):
            self._warn(reason)

    def _work(self) -> None:
        from mlflow.entities import Metric, Param, RunTag
        from mlflow.exceptions import MlflowException

        self._types = (Metric, Param, RunTag)
        with _quiet_mlflow():
            while (item := self._events.get()) is not None:
                if self.failed:
                    continue
                try:
                    self._handle(*item)
                except ExportError as err:
                    self._fail_once(str(err))
                except MlflowException as err:
                    self._fail_once(f"MLflow at {self.uri}: {_one_line(err.message)}")
                except Exception as err:  # noqa: BLE001 - a tracker never stops the run
                    self._fail_once(f"MLflow at {self.uri}: {type(err).__name__}: {_one_line(err)}")

    def _handle(self, kind: str, cell: dict | None) -> None:
        from mlflow.tracking import MlflowClient

        Metric, Param, RunTag = self._types
        if kind == "open":
            _check_server(self.uri)
            self.data = read_export_run(self.run_dir, active=True)
            _refuse_inside_run(self.uri, self.data)
            self.client = MlflowClient(tracking_uri=self.uri)
            self.experiment_id = _experiment_id(self.client, self.experiment, self.uri)
            self.parent_id, self.children = _parent_run(
                self.client, self.data, self.experiment_id, self._notes, RunTag
            )
            _set_status(self.client, self.client.get_run(self.parent_id), "running", None)
            for known in self.data.cells:  # finished ones, and those tracked before (--resume)
                if known.status == "done" or known.folder in self.children:
                    self._sync(known, end=known.status == "done")
        elif kind == "close":
            data = read_export_run(self.run_dir, active=False)  # nobody trains it any more
            done = _export_mlflow(
                self.client, data, self.uri, self.experiment, self.report_dir, Metric, Param, RunTag
            )
            head = (
                f"tracked run {data.id} live in MLflow experiment '{self.experiment}' at "
                f"{self.uri} (parent run {done.parent_run}): {done.cells} cell(s), "
                f"{self._epochs + done.epochs_new} epoch(s) logged"
            )
            self.lines = [
                head,
                *dict.fromkeys(self._notes + done.notes),
                f"open it with: {done.open_command}",
            ]
        else:  # start, epoch, end: the cell as the driver's record has it now
            self._sync(
                read_export_cell(
                    self.run_dir, self.data.record, cell, self.data.created_ms, active=True
                ),
                end=kind == "end",
            )

    def _sync(self, cell: CellData, end: bool) -> None:
        Metric, Param, RunTag = self._types
        # config.json appears a moment after the cell has started: params wait for it
        child_id = _cell_run(
            self.client,
            self.data,
            cell,
            self.experiment_id,
            self.parent_id,
            self.children,
            self._notes,
            Param,
            RunTag,
            params=(cell.path / "config.json").is_file(),
        )
        added, _ = _cell_metrics(
            self.client, child_id, cell, Metric, self._logged.setdefault(cell.folder, {})
        )
        self._epochs += added
        if end:
            _cell_end(self.client, child_id, cell)
        elif self._status.get(cell.folder) != cell.status:
            _set_status(self.client, self.client.get_run(child_id), cell.status, None)
        self._status[cell.folder] = cell.status


# -- TensorBoard ----------------------------------------------------------------------------------


def _hparams(cell: CellData) -> dict:
    """TensorBoard hparams take numbers, strings and booleans; anything else as its str()."""
    values = {
        "task": cell.task,
        "method": cell.method,
        "method_label": cell.label,
        "seed": cell.seed,
    }
    for key, value in cell.config.items():
        values[str(key)] = value if isinstance(value, (bool, int, float, str)) else str(value)
    return values


def export_tensorboard(data: RunData, dest: Path) -> Exported:
    try:
        from tensorboardX import SummaryWriter
        from tensorboardX.summary import hparams
    except ImportError as err:
        raise _missing_extra("tensorboard", err) from None
    dest = Path(dest)
    if dest.resolve().is_relative_to(data.path.resolve()):
        raise ExportError(
            f"{dest} is inside the run folder {data.path}, which export only "
            "reads; give a DIR outside it"
        )
    if dest.exists() and not dest.is_dir():
        raise ExportError(f"{dest} is not a directory")
    final = dest / data.id
    if final.exists() and not (final / TB_MARKER).is_file():
        raise ExportError(
            f"{final} exists and was not written by pggbench export (no "
            f"{TB_MARKER}); move it away or give another DIR"
        )
    try:
        dest.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(dir=dest, prefix=f".{data.id}.export-"))
    except OSError as err:
        raise ExportError(f"cannot write in {dest}: {err}") from None
    epochs = 0
    try:
        for cell in data.cells:
            epochs += _write_cell_events(SummaryWriter, hparams, cell, scratch / cell.folder)
        (scratch / TB_MARKER).write_text(
            json.dumps(
                {
                    "run_id": data.id,
                    "run_dir": str(data.path.resolve()),
                    "cells": [c.folder for c in data.cells],
                },
                indent=2,
            )
            + "\n"
        )
        _swap_in(scratch, final)
    except OSError as err:
        raise ExportError(f"cannot write the event files in {dest}: {err}") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)  # gone already when swapped in
    return Exported(
        "tensorboard",
        str(final),
        data.id,
        len(data.cells),
        epochs,
        0,
        f"tensorboard --logdir {dest}",
    )


def _write_cell_events(SummaryWriter, hparams, cell: CellData, logdir: Path) -> int:
    logdir.mkdir(parents=True, exist_ok=True)
    frame = cell.metrics
    writer = SummaryWriter(logdir=str(logdir))
    try:
        steps, stamps = frame["env_steps"].tolist(), cell.timestamps_ms()
        for column in frame.columns:
            for step, value, stamp in zip(steps, frame[column].tolist(), stamps):
                if value is None or math.isnan(value):
                    continue
                writer.add_scalar(
                    str(column), float(value), global_step=int(step), walltime=stamp / 1000
                )
        metric_tags = {
            str(c): 0.0 for c in frame.columns if c not in INDEX_COLUMNS and frame[c].notna().any()
        }
        experiment, start, end = hparams(_hparams(cell), metric_tags)
        file_writer = writer._get_file_writer()
        stamp = cell.started_ms / 1000
        file_writer.add_summary(experiment, walltime=stamp)
        file_writer.add_summary(start, walltime=stamp)
        if cell.status in ("done", "failed", "interrupted"):  # a live cell's session goes on
            file_writer.add_summary(end, walltime=(cell.finished_ms or cell.started_ms) / 1000)
    finally:
        writer.close()
    return len(frame)


def _swap_in(scratch: Path, final: Path) -> None:
    """Replace final (an earlier export's folder, or nothing) by scratch."""
    if not final.exists():
        os.rename(scratch, final)
        return
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    os.rename(final, old)
    try:
        os.rename(scratch, final)
    except OSError:
        os.rename(old, final)
        raise
    shutil.rmtree(old, ignore_errors=True)
