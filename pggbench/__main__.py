"""`pggbench` and `python -m pggbench`: the command line, with Ctrl-C quiet from the first moment.

The command's own modules take a second to import (numpy, pydantic, typer), and typer then
builds the click command from their signatures before click runs it (click turns a Ctrl-C
from then on into the command's own ending). A Ctrl-C in either ends the command with exit 130
and one line instead of a traceback.

During the imports a Ctrl-C is held until they end: raised inside a C extension, the
KeyboardInterrupt can come out as another error that no longer says it was one (pydantic-core
building config.Config's validator raised a SchemaError with the interrupt in its text only).
The imports write nothing, so the command then ends as if the key came a second earlier.
"""

import signal
import sys

from pggbench import is_ctrl_c


def _import_app():
    """pggbench.cli's app, imported with a Ctrl-C held until the imports end and raised then,
    outside them (a SIGINT ignored, as in a job started with nohup ... &, stays ignored)."""
    pressed: list[int] = []
    hold = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if hold:
        signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        from pggbench.cli import app
    finally:
        if hold:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    if pressed:
        raise KeyboardInterrupt
    return app


def main() -> None:
    try:
        _import_app()()
    except SystemExit:  # the command's own ending, a Ctrl-C's included
        raise
    except BaseException as err:
        if not is_ctrl_c(err):
            raise
        print("interrupted before the command started: nothing was written", file=sys.stderr)
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
