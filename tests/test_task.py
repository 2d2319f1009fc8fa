import re
from pathlib import Path

import numpy as np
import pytest

from pggbench.quaternion import about_axis
from pggbench.task import TaskError, load_task, task_names


def test_sparse_reward_uses_task_distance_and_threshold():
    task = load_task("hand-egg-spin-z-easy")
    identity = np.array([1.0, 0, 0, 0])
    near, far = about_axis((0, 0, 1), 0.09), about_axis((0, 0, 1), 0.11)
    np.testing.assert_array_equal(task.reward(np.stack([near, far, -near]), identity), [0, -1, 0])


def test_every_shipped_task_loads():
    assert {"hand-egg-spin-z-easy", "hand-egg-spin-z-hard", "fetch-reach-far"} <= set(task_names())
    for name in task_names():
        task = load_task(name)
        assert {"quick", "paper"} <= set(task.presets)


def test_unknown_task_names_the_valid_ones():
    with pytest.raises(TaskError, match="unknown task 'nope'.*hand-egg-spin-z-easy"):
        load_task("nope")


GOOD = Path(__file__).resolve().parent.parent / "tasks" / "hand-egg-spin-z-easy.toml"


@pytest.mark.parametrize(
    "edit, field",
    [
        (("threshold = 0.1", "threshold = -1"), "goal.threshold"),
        (("threshold = 0.1", "threshold = 0.1\ncolour = 1"), "goal.colour"),
        (('kind = "orientation"', 'kind = "banana"'), "goal.kind"),
        (("epochs = 200", "epochs = 0"), "presets.paper.epochs"),
        (('id = "HandManipulateEggRotate-v1"', ""), "env.id"),
    ],
)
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


def test_dense_reward_is_minus_the_distance_as_a_share_of_pi():
    task = load_task("hand-egg-spin-z-easy-dense")
    assert task.goal.reward == "dense"
    identity = np.array([1.0, 0, 0, 0])
    angles = np.array([0.0, 0.05, 0.5, 2.0, 3.0])
    turned = np.stack([about_axis((0, 1, 0), a) for a in angles])
    # the angle of each turn, written from the angles themselves: -angle / pi
    np.testing.assert_allclose(task.reward(turned, identity), -angles / np.pi, atol=1e-6)
    assert task.reward(turned, identity).dtype == np.float32
    # success stays the sparse task's threshold: the dense twin differs in its reward alone
    sparse = load_task("hand-egg-spin-z-easy")
    assert task.goal.threshold == sparse.goal.threshold
    assert task.model_dump(exclude={"name", "description", "goal", "source"}) == sparse.model_dump(
        exclude={"name", "description", "goal", "source"}
    )


def test_dense_reward_on_positions_is_capped_at_max_distance(tmp_path):
    base = (Path(__file__).resolve().parent.parent / "tasks" / "fetch-reach-far.toml").read_text()
    bad = tmp_path / "dense.toml"
    bad.write_text(base.replace('unit = "m"', 'unit = "m"\nreward = "dense"'))
    with pytest.raises(TaskError, match="dense reward on positions needs max_distance"):
        load_task(bad)
    bad.write_text(base.replace('unit = "m"', 'unit = "m"\nreward = "dense"\nmax_distance = 0.5'))
    task = load_task(bad)
    goals = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.3, 0.4], [0, 0, 2.0]])
    np.testing.assert_allclose(task.reward(goals, np.zeros(3)), [0, -0.2, -1.0, -1.0], atol=1e-7)


def test_a_task_extends_another_and_changes_only_what_it_gives(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text(
        'name = "mine"\nextends = "hand-egg-spin-z-easy"\ndescription = "x"\n'
        "[goal]\nthreshold = 0.2\n[presets.quick]\nepochs = 7\n"
    )
    task, base = load_task(mine), load_task("hand-egg-spin-z-easy")
    assert (task.name, task.goal.threshold, task.presets["quick"].epochs) == ("mine", 0.2, 7)
    # tables merge key by key: the rest of goal and of presets.quick is the base's
    assert task.goal.unit == "rad" and task.presets["quick"].cycles == base.presets["quick"].cycles
    assert task.presets["paper"] == base.presets["paper"] and task.target == base.target
    assert task.source == str(mine)
    # a path is relative to the file that extends it
    (tmp_path / "child.toml").write_text('name = "child"\nextends = "mine.toml"\n')
    assert load_task(tmp_path / "child.toml").goal.threshold == 0.2


@pytest.mark.parametrize(
    "extends, message",
    [
        ('"nope"', "field 'extends': unknown task 'nope'; valid tasks: fetch"),
        ('"loop.toml"', "'extends' goes round in a circle"),
        ("3", "field 'extends': a task name or a .toml path"),
    ],
)
def test_bad_extends_is_named(tmp_path, extends, message):
    loop = tmp_path / "loop.toml"
    loop.write_text(f'name = "loop"\nextends = {extends}\n')
    with pytest.raises(TaskError, match=message) as info:
        load_task(loop)
    assert str(loop) in str(info.value)


@pytest.mark.parametrize(
    "joints, message",
    [
        (
            '{ "objct0:joint" = [1.25, 0.65, 0.425, 1, 0, 0, 0] }',
            "start.joints 'objct0:joint' is not a joint of FetchPush-v4; its joints: robot0:slide0",
        ),
        (
            '{ "object0:joint" = [1.25, 0.65, 0.425] }',
            "start.joints 'object0:joint' takes 7 values \\(its qpos\\), not 3",
        ),
    ],
)
def test_a_bad_start_is_one_line_before_a_run_writes_anything(tmp_path, joints, message):
    from helpers import error_line, invoke

    bad = tmp_path / "push.toml"
    bad.write_text(f'extends = "fetch-push-fixed"\nname = "push"\n[start]\njoints = {joints}\n')
    runs = tmp_path / "runs"
    result = invoke("run", "--runs-dir", runs, "--task", bad, "--methods", "her", "--seeds", "1")
    assert result.exit_code == 2
    assert re.search(message, error_line(result)), error_line(result)
    assert not runs.exists()


SETUP = '{ "robot0:slide0" = 0.405, "robot0:slide1" = 0.48, "robot0:slide2" = 0.0 }'


@pytest.mark.parametrize(
    "base, start, message",
    [
        (
            "hand-egg-spin-z-easy",
            f"gripper_raise = 0.15\nsetup_qpos = {SETUP}",
            "task raised: start.gripper_raise needs a gymnasium-robotics Fetch env \\(MujocoFetchEnv\\); "
            "HandManipulateEggRotate-v1 is none",
        ),
        (
            "fetch-push-fixed-task",
            'setup_qpos = { "robot0:slide9" = 0.405 }',
            "start.setup_qpos 'robot0:slide9' is not a joint of FetchPush-v4; its joints: robot0:slide0",
        ),
        (
            "fetch-push-fixed-task",
            'setup_qpos = { "object0:joint" = [1.25, 0.53, 0.4] }',
            "start.setup_qpos 'object0:joint' takes 7 values \\(its qpos\\), not 3",
        ),
    ],
)
def test_a_bad_gripper_raise_is_one_line(tmp_path, base, start, message):
    from pggbench.env import probe

    bad = tmp_path / "raised.toml"
    bad.write_text(f'extends = "{base}"\nname = "raised"\n[start]\n{start}\n')
    with pytest.raises(TaskError, match=message) as info:
        probe(load_task(bad))
    assert "\n" not in str(info.value)


def test_gripper_raise_needs_the_setup_qpos(tmp_path):
    bad = tmp_path / "raised.toml"
    bad.write_text('extends = "fetch-push-fixed"\nname = "raised"\n[start]\ngripper_raise = 0.15\n')
    with pytest.raises(
        TaskError, match="field 'start': Value error, gripper_raise and setup_qpos go together"
    ):
        load_task(bad)
