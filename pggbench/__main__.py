"""`pggbench` and `python -m pggbench`: the command line, with Ctrl-C quiet from the first moment.

The command's own modules take a second to import (numpy, pydantic, typer); a Ctrl-C in that
second ends the command with exit 130 and one line instead of an import traceback.
"""

import sys


def main() -> None:
    try:
        from pggbench.cli import app
    except BaseException as err:
        if not is_ctrl_c(err):
            raise
        print("interrupted before the command started: nothing was written", file=sys.stderr)
        raise SystemExit(130) from None
    app()


def is_ctrl_c(err: BaseException | None) -> bool:
    """Whether err is a Ctrl-C: a KeyboardInterrupt, or an error raised because of one (a C
    extension whose import it broke raises ImportError: initialization failed)."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False


if __name__ == "__main__":
    main()
