"""pggbench: DDPG, HER and Progressive Goal Generation on single-goal goal-conditioned tasks.

The data flow is the layout: task -> env -> collector -> replay (+ HER) -> ddpg, with pgg
choosing the collector's goal; train runs one cell, grid a run of cells, rundir writes the files.
"""

__version__ = "0.1.0"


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
