"""Small helpers the CLI tests share (tests/ is on sys.path under pytest's default import mode)."""

import signal
import subprocess
import sys
import time
from pathlib import Path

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


def _as_in_a_terminal() -> None:
    # a job started in the background by a shell (nohup ... &) inherits SIGINT ignored, and
    # Python then never raises KeyboardInterrupt: give the run the default, as a terminal does
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(*args, command=PGGBENCH, **kwargs) -> subprocess.Popen:
    """pggbench in a process of its own session: a test can signal the driver and its workers
    together, like a terminal's Ctrl-C."""
    return subprocess.Popen([*command, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            preexec_fn=_as_in_a_terminal, **kwargs)


def wait_for_rows(path: Path, rows: int, process: subprocess.Popen, timeout: float = 120) -> None:
    """Wait until the CSV at path has more than `rows` lines (header included)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(path.read_text().splitlines()) > rows:
            return
        assert process.poll() is None, process.stdout.read()
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {rows} rows")
