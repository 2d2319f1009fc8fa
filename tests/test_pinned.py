"""A refactoring changes no number: four small cells against the files commit c887b95 wrote
(tests/data/pinned/README.md), every column but the clock's, to the last digit, on the kind of
machine each set was made on; and the Fetch cells, whose physics is not chaotic, against the
first set within float32 rounding on every machine."""

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pggbench.task import load_task
from pggbench.train import train_cell

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

PINNED = Path(__file__).resolve().parent / "data" / "pinned"
_spec = importlib.util.spec_from_file_location("pinned_make", PINNED / "make.py")
make = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make)
CELLS, FILES, machine, small_config = make.CELLS, make.FILES, make.machine, make.small_config

FIRST = PINNED / "GenuineIntel-AVX512"  # what c887b95 wrote, on the machine it ran on


def read(path: Path) -> pd.DataFrame:
    # run format 2 names PGG's column for every goal strategy: the same numbers
    return pd.read_csv(path).drop(columns=["wall_time_s"], errors="ignore").rename(
        columns={"pgg_goal_distance": "pursued_goal_distance"})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Each cell trained once here, by (task, method)."""
    out = {}
    for task_name, method in CELLS:
        task = load_task(task_name)
        folder = tmp_path_factory.mktemp(f"{task_name}-{method}")
        train_cell(task, method, 0, small_config(task), folder, keep_checkpoint=False)
        out[task_name, method] = folder
    return out


@pytest.mark.parametrize("task_name, method", CELLS)
def test_metrics_equal_the_pinned_ones_of_this_machine(trained, task_name, method):
    pinned = PINNED / machine()
    if not pinned.is_dir():
        pytest.skip(f"no pinned set for this kind of machine ({machine()}): floating-point "
                    f"numbers differ between CPUs; make one with python {PINNED / 'make.py'}")
    for name in FILES:
        pd.testing.assert_frame_equal(read(trained[task_name, method] / name),
                                      read(pinned / task_name / method / name),
                                      check_exact=True)


@pytest.mark.parametrize("method", ["pgg", "her"])
def test_fetch_cells_match_the_first_machine_within_float32_rounding(trained, method):
    # the hand's contacts are chaotic (a last-bit difference grows to 1% within an episode), the
    # reaching arm's are not: on any machine its numbers stay within float32 rounding of c887b95's
    for name in FILES:
        ours = read(trained["fetch-reach-far", method] / name)
        first = read(FIRST / "fetch-reach-far" / method / name)
        assert list(ours.columns) == list(first.columns)
        assert len(ours) == len(first)
        for column in ours.columns:
            np.testing.assert_allclose(ours[column].to_numpy(float), first[column].to_numpy(float),
                                       rtol=1e-5, atol=1e-6, equal_nan=True, err_msg=column)
