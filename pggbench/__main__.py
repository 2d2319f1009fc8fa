"""`pggbench` and `python -m pggbench`: the command line, with Ctrl-C quiet from the first moment.

The command's own modules take a second to import (numpy, pydantic, typer); a Ctrl-C in that
second ends the command with exit 130 and one line instead of an import traceback.
"""

import sys

from pggbench import is_ctrl_c


def main() -> None:
    try:
        from pggbench.cli import app
    except BaseException as err:
        if not is_ctrl_c(err):
            raise
        print("interrupted before the command started: nothing was written", file=sys.stderr)
        raise SystemExit(130) from None
    app()


if __name__ == "__main__":
    main()
