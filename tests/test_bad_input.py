"""Bad input refused before anything is written (docs/faults.md, Validation): one line on
stderr naming the problem and what is valid, exit 2, and no run folder."""

from pathlib import Path

import pytest
from helpers import error_line, invoke

TASKS = Path(__file__).resolve().parent.parent / "tasks"


# -- a task's numbers are finite ----------------------------------------------------------------

@pytest.mark.parametrize("base, edit, field", [
    ("fetch-reach-far", ("threshold = 0.05", "threshold = inf"), "goal.threshold"),
    ("fetch-reach-far", ("threshold = 0.05", "threshold = nan"), "goal.threshold"),
    ("fetch-reach-far", ("goal = [1.162, 0.929, 0.685]", "goal = [1.162, nan, 0.685]"),
     "target.goal.1"),
    ("fetch-reach-far", ("goal = [1.162, 0.929, 0.685]", "goal = [1.162, 0.929, -inf]"),
     "target.goal.2"),
    ("fetch-reach-far", ('unit = "m"', 'unit = "m"\nreward = "dense"\nmax_distance = inf'),
     "goal.max_distance"),
    ("hand-egg-spin-z-easy", ("angle = 1.5707963267948966", "angle = nan"), "target.angle"),
    ("hand-egg-spin-z-easy", ("axis = [0.0, 0.0, 1.0]", "axis = [0.0, inf, 1.0]"), "target.axis.1"),
])
def test_a_task_with_nan_or_inf_is_refused_and_writes_nothing(tmp_path, base, edit, field):
    text = (TASKS / f"{base}.toml").read_text()
    assert edit[0] in text
    task_file = tmp_path / "bad.toml"
    task_file.write_text(text.replace(edit[0], edit[1], 1))
    runs = tmp_path / "runs"
    result = invoke("run", "--task", task_file, "--preset", "quick", "--runs-dir", runs)
    assert result.exit_code == 2, result.output
    assert error_line(result) == \
        f"error: task file {task_file}: field '{field}': Input should be a finite number"
    assert not runs.exists()
