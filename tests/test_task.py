from pathlib import Path

import numpy as np
import pytest

from pggbench.quaternion import about_axis
from pggbench.task import TaskError, load_task, task_names


def test_sparse_reward_uses_task_distance_and_threshold():
    task = load_task("hand-egg-rotate-easy")
    identity = np.array([1.0, 0, 0, 0])
    near, far = about_axis((0, 0, 1), 0.09), about_axis((0, 0, 1), 0.11)
    np.testing.assert_array_equal(task.reward(np.stack([near, far, -near]), identity), [0, -1, 0])


def test_every_shipped_task_loads():
    assert {"hand-egg-rotate-easy", "hand-egg-rotate-hard", "fetch-reach-far"} <= set(task_names())
    for name in task_names():
        task = load_task(name)
        assert {"quick", "paper"} <= set(task.presets)


def test_unknown_task_names_the_valid_ones():
    with pytest.raises(TaskError, match="unknown task 'nope'.*hand-egg-rotate-easy"):
        load_task("nope")


GOOD = Path(__file__).resolve().parent.parent / "tasks" / "hand-egg-rotate-easy.toml"


@pytest.mark.parametrize("edit, field", [
    (("threshold = 0.1", "threshold = -1"), "goal.threshold"),
    (("threshold = 0.1", "threshold = 0.1\ncolour = 1"), "goal.colour"),
    (('kind = "orientation"', 'kind = "banana"'), "goal.kind"),
    (("epochs = 200", "epochs = 0"), "presets.paper.epochs"),
    (('id = "HandManipulateEggRotate-v1"', ""), "env.id"),
])
def test_malformed_file_names_file_and_field(tmp_path, edit, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.read_text().replace(*edit, 1))
    with pytest.raises(TaskError) as info:
        load_task(bad)
    assert str(bad) in str(info.value) and f"'{field}'" in str(info.value)


def test_invalid_toml_is_named(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n")
    with pytest.raises(TaskError, match="broken.toml: not valid TOML"):
        load_task(bad)
