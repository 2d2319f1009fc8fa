"""Small helpers the CLI tests share (tests/ is on sys.path under pytest's default import mode)."""

import contextlib
import fcntl
import os
import pty
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from collections import defaultdict
from pathlib import Path

from rerun.chunk import RrdReader
from typer.testing import CliRunner

from pggbench.cli import app


def invoke(*args):
    """Run the pggbench CLI in-process; arguments may be paths or numbers."""
    return CliRunner().invoke(app, [str(a) for a in args])


def error_line(result) -> str:
    """The single non-empty line a bad input must print on stderr."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    return lines[0]


PGGBENCH = [sys.executable, "-m", "pggbench.cli"]


def as_in_a_terminal() -> None:
    # a job started in the background by a shell (nohup ... &) inherits SIGINT ignored, and
    # Python then never raises KeyboardInterrupt: give the run the default, as a terminal does
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(*args, command=PGGBENCH, **kwargs) -> subprocess.Popen:
    """pggbench in a process of its own session: a test can signal the driver and its workers
    together, like a terminal's Ctrl-C."""
    return subprocess.Popen(
        [*command, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=as_in_a_terminal,
        **kwargs,
    )


def session_members(sid: int) -> list[int]:
    """The live processes of the session that process `sid` leads (one started with
    start_new_session): e.g. everything `ray start` started, workers too (each Ray worker has a
    process group of its own, so killing the group would miss them). Zombies are left out."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


def leftovers(sid: int, grace: float = 10.0) -> dict[int, str]:
    """After the leader of session `sid` exited: its processes still alive, by command line.
    multiprocessing's resource tracker, and a process already exiting (its command line gone),
    are let off for `grace` seconds (the tracker exits when it reads the end of the leader's
    pipe, a moment later on a busy machine); any other is counted at once."""

    def cmdline(pid: int) -> str:
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            return ""

    left = {pid: cmdline(pid) for pid in session_members(sid)}
    found = {pid: c for pid, c in left.items() if c and "resource_tracker" not in c}
    deadline = time.monotonic() + grace
    while session_members(sid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return {**found, **{pid: cmdline(pid) for pid in session_members(sid)}}


def wait_for_rows(path: Path, rows: int, process: subprocess.Popen, timeout: float = 120) -> None:
    """Wait until the CSV at path has more than `rows` lines (header included)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(path.read_text().splitlines()) > rows:
            return
        assert process.poll() is None, process.stdout.read()
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {rows} rows")


# -- recordings: a small trained run (conftest.py trained_run) and rerun's reader ----------

RUN_ID = "20260101-000000-abcdef"
COMMIT = "0123456789abcdef0123456789abcdef01234567"
CELLS = [
    ("hand-egg-spin-z-easy", "pgg", 0),
    ("fetch-reach-far", "pgg", 0),
    ("fetch-reach-far", "her", 0),
]


def read_rrd(path: Path, store=None):
    """Rerun's reader: the store entry and {entity path: [record batches]} of one recording."""
    reader = RrdReader(path)
    if store is None:
        [store] = reader.recordings()
    entities = defaultdict(list)
    for chunk in reader.stream(store=store):
        entities[chunk.entity_path].append(chunk.to_record_batch())
    return store, entities


def rows_of(entities, path: str, temporal: bool = True) -> list[dict]:
    """Every logged row of one entity, ordered by the cycle timeline (temporal rows only)."""
    rows = [
        row
        for batch in entities[path]
        for row in batch.to_pylist()
        if ("cycle" in batch.schema.names) == temporal
    ]
    return sorted(rows, key=lambda r: r["cycle"]) if temporal else rows


def static_value(entities, path: str, component: str):
    values = [
        row[component]
        for row in rows_of(entities, path, temporal=False)
        if row.get(component) is not None
    ]
    assert values, f"{path} has no static {component}"
    return values[-1]


def files_under(path: Path) -> dict[str, int]:
    return {str(p.relative_to(path)): p.stat().st_mtime_ns for p in path.rglob("*")}


def rows_alike(policy):
    """policy (goals -> act(observations)), as on a CPU whose matrix kernels round identical rows
    of a batch alike (the Intel Xeon, the machine until 2026-12-17, did; the AMD EPYC of
    2026-12-19 does not: its kernels take a batch's last rows by another path): a row with row
    0's goal and observation gets row 0's action. Tests of the collector's replicas use it to
    count steps the same way on every machine."""
    import numpy as np

    def with_goals(goals):
        act, goals = policy(goals), np.asarray(goals)

        def acting(observations):
            u = act(observations)
            for i in range(1, len(u)):
                if np.array_equal(goals[i], goals[0]) and np.array_equal(
                    observations[i], observations[0]
                ):
                    u[i] = u[0]
            return u

        return acting

    return with_goals


CONSOLE_SCRIPT = Path(sys.executable).with_name("pggbench")


def in_a_terminal(
    args: list,
    answer: bytes,
    question: bytes = b"Start it?",
    cwd: Path | None = None,
    columns: int = 80,
    timeout: float = 240,
    stop_when=None,
) -> tuple[int, str]:
    """pggbench on a pseudo-terminal of `columns` columns, in a terminal session of its own:
    answer each of its questions, return the exit code and everything it printed. stop_when():
    when it holds, the run is sent Ctrl-C. Killed (and the test failed) past the timeout."""
    pid, fd = pty.fork()
    if pid == 0:  # the child
        as_in_a_terminal()
        if cwd is not None:
            os.chdir(cwd)
        os.execv(str(CONSOLE_SCRIPT), [str(CONSOLE_SCRIPT), *map(str, args)])
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    output, asked, deadline = b"", 0, time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            output += chunk
            if output.count(question) > asked:
                asked += 1
                os.write(fd, answer)
        if stop_when is not None and stop_when():
            os.kill(pid, signal.SIGINT)
            stop_when = None
    else:
        os.killpg(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    text = output.decode(errors="replace").replace("\r", "")
    assert time.monotonic() < deadline, f"still running after {timeout} s:\n{text}"
    return os.waitstatus_to_exitcode(status), text


@contextlib.contextmanager
def trained(run_dir: Path):
    """Hold the run's lock as a live `pggbench run` does (an flock on RUN/.lock)."""
    with open(run_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield
