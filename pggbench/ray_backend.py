"""The Ray backend: cells as Ray tasks, with or without a file system the nodes share.

`copy` (the default): a cell trains in a scratch folder on its own node (under the node's Ray
temp dir, or --ray-scratch) and is a Ray generator task (a seed batch's cells are one task). After it starts, after each epoch and
when it ends, it yields the files of its folder that changed (whole files, as bytes, or for a
CSV or log only the bytes appended since: FolderChanges) and the ones it removed; the driver writes each into its run directory, atomically, in the order that
keeps the folder resumable (replay chunks, then checkpoint.pt, then the rest, then removals:
the checkpoint never names a chunk the driver lacks). The run directory is only ever written
by the driver, so a node that dies costs its unfinished epoch, and `--resume` sends the
driver's copy of the cell folder (checkpoint and replay chunks included) to whichever node runs
it next, read when the cell starts there (DriverFolders). Ray carries everything: object refs, nothing of pggbench's own on the network.

`shared`: the cells write straight into the run directory at the driver's absolute path, which
every node must then see at the same path (one machine, or NFS and the like).
"""

from __future__ import annotations

import hashlib
import json
import os
import queue
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path, PurePosixPath

from pggbench.rundir import CellStatus, replacing

COPY, SHARED = "copy", "shared"
FILE_MODES = (COPY, SHARED)
SCRATCH_NAME = "pggbench-scratch"  # under the node's Ray temp dir, unless --ray-scratch
PROBE_TIMEOUT_S = 60.0
JOIN_TIMEOUT_S = 30.0


class ScratchError(ValueError):
    """A --ray-scratch that no cell could write to (one line)."""


# -- on the node --------------------------------------------------------------------------------


def _temporary(name: str) -> bool:
    return name.startswith(".") and name.endswith(".tmp")  # rundir.replacing's names


def folder_files(root: Path) -> dict[str, Path]:
    """Every finished file under root (not rundir.replacing's temporaries), by relative path."""
    return {
        path.relative_to(root).as_posix(): path
        for path in sorted(root.rglob("*"))
        if path.is_file() and not _temporary(path.name)
    }


GROWING = (".csv", ".txt")  # files an epoch only appends to: their new bytes travel alone


def _digest(data: bytes) -> bytes:
    return hashlib.blake2b(data, digest_size=16).digest()


def item_bytes(item: dict) -> int:
    """The bytes one FolderChanges item carries: whole files and appended tails."""
    return sum(len(data) for data in item["files"].values()) + sum(
        len(tail) for _, tail in item.get("appended", {}).values()
    )


class FolderChanges:
    """What changed in a folder since the last call: {"files": {relative path: bytes},
    "appended": {relative path: [offset, bytes]}, "removed": [relative path, ...]}. A file
    counts as changed when its size, mtime or inode did (every run file but log.txt is renamed
    into place, so a rewrite is a new inode). A CSV or log whose new content begins with what
    was sent of it before (the rows of earlier epochs) sends only its new bytes, so an epoch
    costs its own rows, not every epoch's again."""

    def __init__(self, root: Path):
        self.root = root
        self.sent: dict[str, tuple[int, int, int]] = {}
        self.known: dict[str, tuple[int, bytes]] = {}  # a growing file's sent length, digest
        self.bytes_sent = 0

    @staticmethod
    def _key(path: Path) -> tuple[int, int, int]:
        stat = path.stat()
        return stat.st_size, stat.st_mtime_ns, stat.st_ino

    def mark_sent(self) -> None:
        files = folder_files(self.root)
        self.sent = {rel: self._key(path) for rel, path in files.items()}
        for rel, path in files.items():
            if rel.endswith(GROWING):
                data = path.read_bytes()
                self.known[rel] = (len(data), _digest(data))

    def take(self) -> dict:
        now = {rel: self._key(path) for rel, path in folder_files(self.root).items()}
        files: dict[str, bytes] = {}
        appended: dict[str, list] = {}
        for rel, key in now.items():
            if self.sent.get(rel) == key:
                continue
            data = (self.root / rel).read_bytes()
            if rel.endswith(GROWING):
                length, digest = self.known.get(rel, (-1, b""))
                if 0 < length <= len(data) and _digest(data[:length]) == digest:
                    appended[rel] = [length, data[length:]]
                else:
                    files[rel] = data
                self.known[rel] = (len(data), _digest(data))
            else:
                files[rel] = data
        removed = sorted(set(self.sent) - set(now))
        for rel in removed:
            self.known.pop(rel, None)
        self.sent = now
        item = {"files": files, "appended": appended, "removed": removed}
        self.bytes_sent += item_bytes(item)
        return item


def scratch_root(scratch: str | None) -> Path:
    """This node's scratch root: --ray-scratch, else <the node's Ray temp dir>/pggbench-scratch."""
    if scratch is not None:
        return Path(scratch)
    import ray

    return Path(ray.get_runtime_context().get_temp_dir()) / SCRATCH_NAME


ATTEMPT_MARK = ".pggbench-attempt.json"  # in an attempt folder: its run and driver session


def remove_stale_attempts(run_scratch: Path, run_key: str, session: str) -> list[Path]:
    """The attempt folders in this node's scratch of one run (run_scratch: <scratch>/<run id>)
    that cells of this run left when they died with an earlier driver session (their node or
    their driver lost): removed, and returned. Only folders marked with this run (run_key: its
    id and creation time, so another run of the same id is never touched) and another session:
    one driver at a time holds a run's lock, so another session's cells are gone."""
    removed = []
    for attempt in sorted(run_scratch.iterdir()) if run_scratch.is_dir() else []:
        try:
            mark = json.loads((attempt / ATTEMPT_MARK).read_text())
        except (OSError, ValueError):
            continue
        if mark.get("run") == run_key and mark.get("session") != session:
            shutil.rmtree(attempt, ignore_errors=True)
            removed.append(attempt)
    return removed


def cell_stream(jobs: list[dict], folders):
    """The Ray generator task of a cell in copy mode, or of a seed batch's cells (grid's jobs):
    trains in this node's scratch and yields each cell's folder changes (FolderChanges.take,
    with "cell": its index in jobs) after it starts and after each epoch; the last item also
    has "result" (worker.run_job's) and "bytes_sent". `folders` (a
    DriverFolders actor) gives the driver's copy of each cell folder (a resumed cell's),
    fetched when the task starts and written into scratch first. The scratch folders are
    removed at the end: the driver has everything by then."""
    import ray

    from pggbench.worker import run_job

    attempt_dirs = [scratch_root(job["scratch"]) / job["run_id"] / job["attempt"] for job in jobs]
    cell_dirs = [attempt / job["folder"] for attempt, job in zip(attempt_dirs, jobs)]
    items: queue.Queue = queue.Queue()
    try:
        for job, attempt_dir, cell_dir in zip(jobs, attempt_dirs, cell_dirs):
            shipped = ray.get(folders.read.remote(job["driver_cell_dir"]))
            cell_dir.mkdir(parents=True, exist_ok=True)
            (attempt_dir / ATTEMPT_MARK).write_text(
                json.dumps({"run": job["run_key"], "session": job["session"]})
            )
            for rel, data in (shipped or {}).items():
                path = cell_dir / _inside(rel)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
    except Exception as err:  # noqa: BLE001 - the cells never started: say why, leave nothing
        for attempt_dir in attempt_dirs:
            shutil.rmtree(attempt_dir, ignore_errors=True)
        error = (
            f"OSError: the Ray node's scratch folder {cell_dir} cannot be written "
            f"({err.strerror or err})"
            if isinstance(err, OSError)
            else f"{type(err).__name__}: the cell's folder did not reach its node ({err})"
        )
        yield {
            "cell": 0,
            "files": {},
            "removed": [],
            "bytes_sent": 0,
            "result": {"status": CellStatus.FAILED, "traceback": "", "error": error},
        }
        return
    remove_stale_attempts(attempt_dirs[0].parent, jobs[0]["run_key"], jobs[0]["session"])
    changes = [FolderChanges(cell_dir) for cell_dir in cell_dirs]
    for folder in changes:
        folder.mark_sent()  # what the driver sent is what it has

    def push(last: bool = False) -> None:
        for i, folder in enumerate(changes):
            item = folder.take()
            if item["files"] or item["appended"] or item["removed"] or last:
                items.put({**item, "cell": i})

    def train() -> None:  # the training thread; pushes are taken while it waits in on_change
        result: dict = {
            "status": CellStatus.FAILED,
            "error": "the cell's thread stopped",
            "traceback": "",
        }
        try:
            result = run_job(
                [
                    {**job, "cell_dir": str(cell_dir), "driver_pid": None}
                    for job, cell_dir in zip(jobs, cell_dirs)
                ],
                on_change=push,
            )
        finally:
            try:
                push(last=True)
            except OSError as err:  # the result must still reach the driver
                result = {
                    "status": CellStatus.FAILED,
                    "traceback": "",
                    "error": f"OSError: the cell's last files could not be read ({err})",
                }
            items.put(
                {
                    "cell": 0,
                    "files": {},
                    "removed": [],
                    "result": result,
                    "bytes_sent": sum(folder.bytes_sent for folder in changes),
                }
            )

    thread = threading.Thread(target=train, name="pggbench-cell", daemon=True)
    thread.start()
    try:
        while True:
            item = items.get()
            yield item
            if "result" in item:
                break
        thread.join()
    finally:
        for attempt_dir in attempt_dirs:
            shutil.rmtree(attempt_dir, ignore_errors=True)
            try:
                attempt_dir.parent.rmdir()  # the run's folder, once its last cell here is gone
            except OSError:
                pass


def probe_scratch(scratch: str) -> str:
    """On a node: make scratch and write a file in it; '' if that works, else why not."""
    try:
        Path(scratch).mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=scratch, prefix=".pggbench-probe.", suffix=".tmp")
        os.close(fd)
        os.unlink(name)
        return ""
    except OSError as err:
        return err.strerror or str(err)


# -- on the driver ------------------------------------------------------------------------------


def _inside(rel: str) -> str:
    """A relative path from a cell's stream, refused if it could leave the cell folder."""
    parts = PurePosixPath(rel).parts
    if not parts or PurePosixPath(rel).is_absolute() or ".." in parts:
        raise ValueError(f"a Ray cell sent the file name {rel!r}, which leaves its folder")
    return rel


def _order(rel: str) -> tuple[int, str]:
    # replay chunks before the checkpoint that names them, the checkpoint before the CSVs
    return (0 if rel.startswith("replay/") else 1 if rel == "checkpoint.pt" else 2), rel


def apply_changes(cell_dir: Path, item: dict) -> None:
    """Write one item of a cell's stream into the driver's cell folder: each file renamed into
    place after an fsync (a reader sees the old or the new file), removals last. An appended
    file is the driver's copy plus the new bytes, which must follow exactly what the driver
    has (else ValueError: the copies went apart)."""
    appended = item.get("appended", {})
    heads = {}
    for rel, (offset, _) in appended.items():  # all checked before anything is written
        path = cell_dir / _inside(rel)
        heads[rel] = path.read_bytes() if path.exists() else b""
        if len(heads[rel]) != offset:
            raise ValueError(
                f"{path}: the driver has {len(heads[rel])} bytes of it, the cell "
                f"sent the bytes after {offset}"
            )
    for rel in sorted([*item["files"], *appended], key=_order):
        path = cell_dir / _inside(rel)
        data = heads[rel] + appended[rel][1] if rel in appended else item["files"][rel]
        with replacing(path) as tmp, open(tmp, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
    for rel in item["removed"]:
        (cell_dir / _inside(rel)).unlink(missing_ok=True)


def read_cell_folder(cell_dir: Path) -> dict[str, bytes] | None:
    """The driver's copy of a cell folder, to send to the node that resumes it (None: empty)."""
    if not cell_dir.is_dir():
        return None
    files = {rel: path.read_bytes() for rel, path in folder_files(cell_dir).items()}
    return files or None


class DriverFolders:
    """A Ray actor on the driver's node that reads a cell folder of the run directory when the
    cell's task asks, as it starts. So a resumed run puts into Ray's object store the folders
    (checkpoints and replay chunks, up to hundreds of MB a cell) of the cells starting, not of
    every cell from the moment it is submitted."""

    def read(self, cell_dir: str) -> dict[str, bytes] | None:
        return read_cell_folder(Path(cell_dir))


def check_scratch(scratch: str, cpus: float, gpus: float) -> None:
    """Write a file in --ray-scratch on a node where a cell could run (a task reserving what a
    cell does); ScratchError (one line) if that fails. A cluster too busy to run the probe in
    PROBE_TIMEOUT_S is not held up: each cell reports its own scratch errors."""
    import ray

    if not os.path.isabs(scratch):
        raise ScratchError(
            f"--ray-scratch {scratch} is not an absolute path (each Ray node "
            "resolves it on its own)"
        )
    probe = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(_probe_on_node)
    ref = probe.remote(scratch)
    try:
        node, why = ray.get(ref, timeout=PROBE_TIMEOUT_S)
    except ray.exceptions.GetTimeoutError:
        ray.cancel(ref, force=True)
        return
    if why:
        raise ScratchError(
            f"--ray-scratch {scratch} cannot be written on Ray node {node}: "
            f"{why}; give a folder every node can write, or leave it out (the "
            "node's Ray temp dir)"
        )


def _probe_on_node(scratch: str) -> tuple[str, str]:
    import ray

    return ray.util.get_node_ip_address(), probe_scratch(scratch)


class CopyBackend:
    """submit(job) -> Future and cancel(futures) of the copy mode: one Ray generator task per
    cell, and a driver thread per cell that writes what the task yields into the run directory
    (the Future ends with worker.run_job's result, or the Ray error that ended the task)."""

    def __init__(self, cpus: float, gpus: float, scratch: str | None):
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        self.ray = ray
        self.remote = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(cell_stream)
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        self.folders = (
            ray.remote(num_cpus=0)(DriverFolders).options(scheduling_strategy=here).remote()
        )
        self.scratch = scratch
        self.streams: dict[Future, object] = {}
        self.threads: list[threading.Thread] = []
        self.bytes_received = 0  # what went through Ray, for measuring
        self.lock = threading.Lock()

    def submit(self, jobs: list[dict]) -> Future:
        """One Ray task for a cell, or for a seed batch's cells."""
        cell_dirs = [Path(job["cell_dir"]) for job in jobs]
        # the node knows nothing of the driver but where DriverFolders finds a cell's folder
        jobs = [
            {
                **{key: value for key, value in job.items() if key != "cell_dir"},
                "scratch": self.scratch,
                "driver_pid": None,
                "driver_cell_dir": str(cell_dir),
            }
            for job, cell_dir in zip(jobs, cell_dirs)
        ]
        stream = self.remote.remote(jobs, self.folders)
        future: Future = Future()
        future.set_running_or_notify_cancel()
        self.streams[future] = stream
        thread = threading.Thread(
            target=self._collect,
            args=(stream, cell_dirs, future),
            name=f"pggbench-collect-{jobs[0]['folder']}",
            daemon=True,
        )
        self.threads.append(thread)
        thread.start()
        return future

    def _collect(self, stream, cell_dirs: list[Path], future: Future) -> None:
        result = None
        try:
            for ref in stream:
                item = self.ray.get(ref)
                apply_changes(cell_dirs[item["cell"]], item)
                with self.lock:
                    self.bytes_received += item_bytes(item)
                result = item.get("result", result)
            if result is None:
                raise RuntimeError("the cell's Ray task ended without its result")
            future.set_result(result)
        except BaseException as err:  # noqa: BLE001 - the cell's end, whatever ended it
            self.ray.cancel(stream, force=True)  # nobody reads it any more: stop the cell too
            future.set_exception(err)

    def cancel(self, futures: list[Future]) -> None:
        for future in futures:
            if future in self.streams and not future.done():
                self.ray.cancel(self.streams[future], force=True)
        if not futures:  # the run is over: let the collectors finish their last writes
            deadline = time.monotonic() + JOIN_TIMEOUT_S
            for thread in self.threads:
                thread.join(max(0.0, deadline - time.monotonic()))


def start(
    cpus: float, gpus: float, files: str, scratch: str | None
) -> tuple[Callable[[list[dict]], Future], Callable[[list[Future]], None]]:
    """(submit, cancel) of the Ray backend in the given file mode (grid._start_backend); a
    submitted job is one cell's, or a seed batch's cells', in one Ray task."""
    import ray

    if files == COPY:
        backend = CopyBackend(cpus, gpus, scratch)
        return backend.submit, backend.cancel
    from pggbench.worker import run_job

    remote = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(run_job)
    refs: dict[Future, object] = {}

    def submit(jobs: list[dict]) -> Future:
        jobs = [{**job, "driver_pid": None} for job in jobs]  # a Ray worker's parent is Ray
        ref = remote.remote(jobs)
        future = ref.future()
        refs[future] = ref
        return future

    def cancel(futures: list[Future]) -> None:
        for f in futures:
            if f in refs:
                ray.cancel(refs[f], force=True)

    return submit, cancel
