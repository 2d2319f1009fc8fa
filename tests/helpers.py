"""Small helpers the CLI tests share (tests/ is on sys.path under pytest's default import mode)."""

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
