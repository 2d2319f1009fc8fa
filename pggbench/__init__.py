"""pggbench: DDPG, HER and Progressive Goal Generation on single-goal goal-conditioned tasks.

The data flow is the layout: task -> env -> collector -> replay (+ HER) -> ddpg, with pgg
choosing the collector's goal; train runs one cell, grid a run of cells, rundir writes the files.
"""

__version__ = "0.1.0"
