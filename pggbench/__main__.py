"""`pggbench` and `python -m pggbench`: the command line, with Ctrl-C quiet from the first moment.

The command's own modules take a second to import (numpy, pydantic, typer), and typer then
builds the click command from their signatures before click runs it (click turns a Ctrl-C
from then on into the command's own ending). A Ctrl-C in either ends the command with exit 130
and one line instead of a traceback.
"""

import sys

from pggbench import is_ctrl_c


def main() -> None:
    try:
        from pggbench.cli import app
        app()
    except SystemExit:  # the command's own ending, a Ctrl-C's included
        raise
    except BaseException as err:
        if not is_ctrl_c(err):
            raise
        print("interrupted before the command started: nothing was written", file=sys.stderr)
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
