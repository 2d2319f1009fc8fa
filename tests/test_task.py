import math
from pathlib import Path

import numpy as np
import pytest

from pggbench.task import TaskError, load_task, rotation_distance, task_names


def axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


@pytest.mark.parametrize("angle", [0.0, 0.05, 0.1, math.pi / 4, math.pi / 2, 2.0, math.pi])
def test_rotation_distance_of_known_angles(angle):
    identity = np.array([1.0, 0, 0, 0])
    assert rotation_distance(identity, axis_angle([0, 0, 1], angle)) == pytest.approx(angle, abs=1e-7)
    assert rotation_distance(axis_angle([1, 2, 3], 0.3), axis_angle([1, 2, 3], 0.3 + angle)) == \
        pytest.approx(angle, abs=1e-6)


def test_rotation_distance_double_cover():
    q = axis_angle([0.3, -1, 2], 1.2)
    assert rotation_distance(q, -q) == pytest.approx(0.0, abs=1e-6)
    # a 3pi/2 turn is a pi/2 turn the other way: never more than pi
    assert rotation_distance(np.array([1.0, 0, 0, 0]), axis_angle([0, 0, 1], 1.5 * math.pi)) == \
        pytest.approx(math.pi / 2, abs=1e-7)


def test_rotation_distance_is_vectorised():
    a = np.stack([axis_angle([0, 0, 1], x) for x in (0.1, 0.2, 0.3)])
    b = np.tile([1.0, 0, 0, 0], (3, 1))
    np.testing.assert_allclose(rotation_distance(a, b), [0.1, 0.2, 0.3], atol=1e-7)


def test_sparse_reward_uses_task_distance_and_threshold():
    task = load_task("hand-egg-rotate-easy")
    identity = np.array([1.0, 0, 0, 0])
    near, far = axis_angle([0, 0, 1], 0.09), axis_angle([0, 0, 1], 0.11)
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
