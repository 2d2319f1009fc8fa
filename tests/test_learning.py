"""The learning gate: on fetch-reach-far, DDPG+HER learns the far fixed target and DDPG does not.

Margins from measured runs (docs/results/early.md and benchmarks/gate.toml's draw C): with the
quick preset (20 epochs), DDPG's mean final distance over its last 3 epochs was 0.315, 0.284,
0.307 (seeds 0-2) and it never came below the 0.05 threshold; DDPG+HER's was 0.023, 0.037,
0.037, below the threshold from epochs 15, 15, 12. (An earlier build, another floating-point
path: DDPG 0.313, 0.284, 0.306; DDPG+HER 0.029, 0.028, 0.029.) The bounds below sit between the
two with room on both sides (HER under 0.1, more than 2.5x its measured value; DDPG over 0.2,
0.08 under its lowest seed); seeds are fixed, so the run is the same every time on the same
machine. The test trains seeds 0 and 1 of the three measured (four cells, two at a time), to
keep the suite short; the CI gate runs all three.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import pandas as pd
import pytest

from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

SEEDS = (0, 1)


def last_epochs_distance(args) -> float:
    method, seed, folder = args
    task = load_task("fetch-reach-far")
    metrics = train_cell(task, method, seed, resolve_config(task, "quick"), folder)
    return float(pd.DataFrame(metrics)["final_distance"].tail(3).mean())


@pytest.mark.learning
def test_her_learns_the_far_target_and_ddpg_does_not(tmp_path):
    cells = [(m, s, tmp_path / m / str(s)) for m in ("ddpg", "her") for s in SEEDS]
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        results = dict(zip([(m, s) for m, s, _ in cells], pool.map(last_epochs_distance, cells)))
    her = [results["her", s] for s in SEEDS]
    ddpg = [results["ddpg", s] for s in SEEDS]
    assert max(her) < 0.1, results  # learned: below 2x the task threshold on every seed
    assert min(ddpg) > 0.2, results  # not learned: far from the target on every seed
    assert sum(ddpg) / len(ddpg) - sum(her) / len(her) > 0.15, results
