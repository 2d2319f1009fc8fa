"""The authors' tasks (GitHub arielkuong/HER_PGG, gym_fixed_tasks) as pggbench builds them: the
start and target quaternions recomputed with MuJoCo's own functions from the numbers in their
XML and manipulate.py, their distance, and the egg on the palm after the settle."""

import csv
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pggbench.env import TaskEnv, original_target
from pggbench.quaternion import env_rotation_distance, rotation_distance
from pggbench.task import load_task


def _euler(a, b, c):
    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.array([a, b, c], dtype=np.float64), "xyz")
    return q


def _axis_angle(axis, angle):
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.array(axis, dtype=np.float64), angle)
    return q


def _mul(a, b):
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, a, b)
    return q


def _joint_quat(env, name):
    raw = env.raw
    address = raw.model.joint(name).qposadr[0]
    return raw.data.qpos[address + 3 : address + 7].copy()


@pytest.mark.parametrize(
    "name, turn",
    [
        ("hand-egg-rotate-fixed-easy", math.pi * 0.33),
        ("hand-egg-rotate-fixed-hard", math.pi * 0.999),
        ("hand-egg-rotate-fixed-easy-dense", math.pi * 0.33),
        ("hand-egg-rotate-fixed-hard-dense", math.pi * 0.999),
    ],
)
def test_the_egg_starts_and_its_target_turns_as_in_the_authors_xml_and_manipulate_py(name, turn):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    try:
        # the initial state the env's reset starts from: manipulate_egg.xml's body orientations
        raw = env.raw
        obj = raw.model.joint("object:joint").qposadr[0]
        tgt = raw.model.joint("target:joint").qposadr[0]
        np.testing.assert_allclose(
            raw.initial_qpos[obj + 3 : obj + 7], _euler(-1, 1, 0), atol=1e-12
        )
        np.testing.assert_allclose(
            raw.initial_qpos[tgt + 3 : tgt + 7], _axis_angle([0, 1, 0], 1.57), atol=1e-12
        )
        first = env.reset()
        # _sample_goal: quat_mul(target joint's quaternion, rotation about x), after the settle
        expected = _mul(_joint_quat(env, "target:joint"), _axis_angle([1, 0, 0], turn))
        np.testing.assert_allclose(original_target(task, first), expected, atol=1e-12)
        # the target joint does not turn while the hand settles
        np.testing.assert_allclose(
            _joint_quat(env, "target:joint"), _axis_angle([0, 1, 0], 1.57), atol=1e-12
        )
    finally:
        env.close()


def test_the_tilted_egg_is_on_the_palm_after_the_settle():
    task = load_task("hand-egg-rotate-fixed-easy")
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        centre = env.raw.data.site("object:center").xpos
        assert first.on_palm and centre[2] > 0.04
        # settled, not where the XML put it: it fell from z = 0.2 onto the palm, and tipped
        assert centre[2] < 0.19
        assert rotation_distance(first.achieved_goal, _euler(-1, 1, 0)) > 0.01
        # and it stays there when the hand does nothing for a whole episode
        for _ in range(task.env.episode_length):
            step = env.step(np.zeros(env.action_dim))
        assert step.on_palm
    finally:
        env.close()


def test_the_authors_distance_has_no_abs_and_the_true_angle_does():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 4))
    b = rng.normal(size=(50, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    # the authors' formula on MuJoCo's product: 2*arccos(clip(w of a * conj(b)))
    expected = []
    for qa, qb in zip(a, b):
        conj = qb * np.array([1, -1, -1, -1])
        expected.append(2 * math.acos(max(-1.0, min(1.0, _mul(qa, conj)[0]))))
    np.testing.assert_allclose(env_rotation_distance(a, b), expected, atol=1e-9)
    # q and -q: one orientation, 2 pi apart by their distance, 0 by the true angle
    np.testing.assert_allclose(env_rotation_distance(a, -a), 2 * math.pi, atol=1e-6)
    np.testing.assert_allclose(rotation_distance(a, -a), 0.0, atol=1e-6)


def test_the_hard_egg_starts_farther_than_pi_by_the_authors_distance():
    # the settled egg against the Hard target: 3.49 rad by their distance, 2.80 by the true
    # angle; the sparse reward and success are theirs
    task = load_task("hand-egg-rotate-fixed-hard")
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        target = original_target(task, first)
        d = float(task.distance(first.achieved_goal, target))
        assert d == pytest.approx(float(env_rotation_distance(first.achieved_goal, target)))
        assert d > math.pi > float(rotation_distance(first.achieved_goal, target))
        assert task.reward(target, target) == 0.0 and task.reward(-target, target) == -1.0
    finally:
        env.close()


@pytest.mark.parametrize(
    "name, turn",
    [
        ("hand-block-rotate-fixed-easy", math.pi * 0.33),
        ("hand-block-rotate-fixed-hard", math.pi * 0.999),
    ],
)
def test_the_block_target_turns_the_stock_target_joint_about_x(name, turn):
    task = load_task(name)
    env = TaskEnv(task, seed=0)
    try:
        first = env.reset()
        # gym's stock manipulate_block.xml: the target body is not turned
        np.testing.assert_allclose(_joint_quat(env, "target:joint"), [1, 0, 0, 0], atol=1e-12)
        expected = _axis_angle([1, 0, 0], turn)
        np.testing.assert_allclose(original_target(task, first), expected, atol=1e-12)
    finally:
        env.close()


def test_the_authors_dense_reward_is_minus_their_distance():
    task = load_task("hand-egg-rotate-fixed-easy-dense")
    goal = _axis_angle([0, 0, 1], 0.0)
    achieved = np.stack([_axis_angle([0, 0, 1], a) for a in (0.0, 1.0, 3.0)] + [-goal])
    np.testing.assert_allclose(
        task.reward(achieved, goal), [0.0, -1.0, -3.0, -2 * math.pi], atol=1e-6
    )


# The authors' fixed Fetch tasks (gym_fixed_tasks/envs/fetch_env.py with fix_task=True, and
# fetch/push.py, pick_and_place.py, slide.py): their obj_range, target_range, target_offset and
# target_in_the_air, which gymnasium-robotics' envs hard-code alike; and how much higher the
# gripper starts than in gymnasium-robotics' own env (measured, below).
AUTHORS_FETCH = [
    ("fetch-push-fixed-task", 0.15, 0.15, (0.0, 0.0, 0.0), False),
    ("fetch-pick-and-place-fixed-task", 0.15, 0.15, (0.0, 0.0, 0.0), True),
    ("fetch-slide-fixed-task", 0.1, 0.3, (0.4, 0.0, 0.0), False),
]


def _authors_fetch(env_class):
    """gymnasium-robotics' own env, built as the authors' FetchEnv(fix_task=True) builds theirs:
    the constructor's own setup with the gripper's target 0.15 m higher (_env_setup's
    extra_height), nothing of pggbench's."""

    class FixedTask(env_class):
        def _env_setup(self, initial_qpos):
            self.gripper_extra_height += 0.15
            super()._env_setup(initial_qpos)

    return FixedTask()


@pytest.mark.parametrize("name, obj_range, target_range, target_offset, in_the_air", AUTHORS_FETCH)
def test_the_authors_fetch_tasks_start_and_aim_as_their_fix_task(
    name, obj_range, target_range, target_offset, in_the_air
):
    import gymnasium

    task = load_task(name)
    assert task.goal.threshold == 0.02 and task.goal.reward == "sparse"
    assert task.env.episode_length == 50 and task.start.gripper_raise == 0.15
    env = TaskEnv(task, seed=0)
    stock = gymnasium.make(task.env.id).unwrapped
    authors = _authors_fetch(type(stock))
    try:
        assert (authors.obj_range, authors.target_range, authors.target_in_the_air) == (
            obj_range,
            target_range,
            in_the_air,
        )
        np.testing.assert_array_equal(np.broadcast_to(authors.target_offset, 3), target_offset)
        # the raised setup's target is 0.15 m above the stock setup's
        np.testing.assert_allclose(
            authors.data.mocap_pos - stock.data.mocap_pos, [[0.0, 0.0, 0.15]], atol=1e-12
        )
        # pggbench's setup run again is the constructor's: the same initial state to the bit,
        # so setup_qpos is the constructor's initial_qpos
        raw = env.raw
        assert raw.initial_time == authors.initial_time
        np.testing.assert_array_equal(raw.initial_qpos, authors.initial_qpos)
        np.testing.assert_array_equal(raw.initial_qvel, authors.initial_qvel)
        np.testing.assert_array_equal(raw.initial_gripper_xpos, authors.initial_gripper_xpos)
        assert raw.height_offset == authors.height_offset
        assert raw.gripper_extra_height == stock.gripper_extra_height  # only the setup's is raised

        first = env.reset()
        grip = authors.initial_gripper_xpos
        # the gripper after a reset is where the raised setup left it (float32 observation;
        # _env_setup reads the site before the last substep's integration: 1.1e-6 m measured)
        np.testing.assert_allclose(first.observation[:3], grip, atol=3e-6)
        # In free air the mocap pulls the grip site to 0.0203 m below its target (measured:
        # 0.02025 to 0.02028 m in the four free-air setups). Every raised gripper hangs there; so
        # does the stock
        # FetchPickAndPlace-v4's, 0.15 m lower, while the stock FetchPush-v4's and FetchSlide-v4's
        # targets lie below the table top, so their grippers rest on it and the raised ones start
        # only 0.069 and 0.049 m higher.
        lag = authors.data.mocap_pos[0, 2] - grip[2]
        assert lag == pytest.approx(0.0203, abs=1e-4)
        rise = grip[2] - stock.initial_gripper_xpos[2]
        rises = {
            "fetch-push-fixed-task": 0.0687,
            "fetch-pick-and-place-fixed-task": 0.15,
            "fetch-slide-fixed-task": 0.0492,
        }
        assert rise == pytest.approx(rises[name], abs=1e-4)

        # _reset_sim, fix_task: the object at initial_gripper_xpos[:2] + [0, -obj_range/2], its
        # height as the setup left it
        obj = authors.model.joint("object0:joint").qposadr[0]
        expected_start = np.append(grip[:2] + [0.0, -obj_range / 2], authors.initial_qpos[obj + 2])
        np.testing.assert_allclose(first.achieved_goal, expected_start, atol=1e-8)
        # _sample_goal, fix_task: initial_gripper_xpos + [0, target_range, 0] + target_offset at
        # the table's height, + target_range/2 in the air
        expected_goal = grip + [0.0, target_range, 0.0] + np.asarray(target_offset)
        expected_goal[2] = authors.height_offset + (target_range / 2 if in_the_air else 0.0)
        np.testing.assert_allclose(original_target(task, first), expected_goal, atol=1e-8)

        # what the authors' reset observes: their env's reset, the object's x, y set as theirs
        authors.reset(seed=0)
        authors.data.qpos[obj : obj + 2] = expected_start[:2]
        mujoco.mj_forward(authors.model, authors.data)
        # the file rounds to 1e-8 m, and writes the object unturned and at rest, where the setup
        # leaves it turned by up to 1e-5 rad and moving by up to 4e-5 rad/s (FetchSlide-v4)
        np.testing.assert_allclose(first.observation, authors._get_obs()["observation"], atol=3e-5)

        # every reset starts in that same state, whatever came before and whatever the seed
        assert env.fixed_start
        rng = np.random.default_rng(0)
        for _ in range(2):
            for _ in range(20):
                env.step(rng.uniform(-1, 1, env.action_dim))
            np.testing.assert_array_equal(env.reset().observation, first.observation)
        other = TaskEnv(task, seed=7)
        np.testing.assert_array_equal(other.reset().observation, first.observation)
        other.close()
    finally:
        for e in (env, stock, authors):
            e.close()


AUTHORS_RESULTS = Path(__file__).parent.parent / "benchmarks" / "results" / "authors-fig3"


def _final_angle(episode, target, true_angle):
    """One evaluation rollout's final distance to the target, recomputed from its final achieved
    goal: 2*arccos(w) of q_a*conj(q_b) (the authors'), or with abs(w) (the true angle)."""
    achieved = np.array([float(episode[f"final_goal_{i}"]) for i in range(4)])
    conj = np.asarray(target, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])
    w = _mul(achieved, conj)[0]
    w = abs(w) if true_angle else w  # q and -q one orientation
    return 2 * math.acos(min(1.0, max(-1.0, w)))


def _finished_cells():
    cells = []
    for run_json in sorted(AUTHORS_RESULTS.glob("*/run.json")):
        record = json.loads(run_json.read_text())
        cells += [run_json.parent / c["folder"] for c in record["cells"] if c["status"] == "done"]
    return cells


def test_the_committed_authors_cells_recount_by_their_distance():
    """Each finished cell of Figure 3 on the authors' tasks (benchmarks/results/authors-fig3)
    recounted from its evaluation rollouts' final achieved goals: the authors' goal_distance,
    2*arccos(clip(w)) of q_a*conj(q_b) with no abs(), written here with MuJoCo's quaternion
    product, against config.json's target; the epoch's final distance is the mean over its 100
    rollouts, success is that distance under 0.1 at the last step; 15 evaluations (before
    training, then after each of 14 epochs of 2,000 episodes). A cell of a -true-angle twin
    (its task's distance "rotation") is recounted by the true angle, 2*arccos(|w|)."""
    cells = _finished_cells()
    assert cells, f"no finished cell under {AUTHORS_RESULTS}"
    for folder in cells:
        config = json.loads((folder / "config.json").read_text())
        distance = config["task_spec"]["goal"]["distance"]
        assert distance in ("env_rotation", "rotation"), (folder, distance)
        with (folder / "eval_episodes.csv").open() as f:
            episodes = list(csv.DictReader(f))
        with (folder / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert [int(r["epoch"]) for r in rows] == list(range(15)), folder
        assert [int(r["env_steps"]) for r in rows] == [k * 2000 * 100 for k in range(15)], folder
        for row in rows:
            mine = [e for e in episodes if e["epoch"] == row["epoch"]]
            assert len(mine) == 100, (folder, row["epoch"])
            distances = []
            for e in mine:
                distances.append(_final_angle(e, config["target"], distance == "rotation"))
                assert float(e["final_distance"]) == pytest.approx(distances[-1], abs=1e-9)
                assert int(e["success"]) == (distances[-1] < 0.1)
            assert float(row["final_distance"]) == pytest.approx(np.mean(distances), abs=1e-9)
            # one fixed start, a noiseless actor, deterministic physics: one rollout 100 times
            assert max(distances) - min(distances) < 1e-12, (folder, row["epoch"])
            assert float(row["success_rate"]) == pytest.approx(np.mean(np.array(distances) < 0.1))


# README's Hard cells (trained by the authors' distance) read by the true angle at epoch 14:
# per method the mean and std (ddof 1) over 5 seeds of each seed's mean over 100 rollouts
HARD_BY_TRUE_ANGLE = {"pgg": (2.125, 0.878), "her": (2.675, 0.085), "ddpg": (2.702, 0.006)}


def test_the_committed_authors_hard_cells_read_by_the_true_angle_as_the_readme_says():
    """The same final achieved goals, against the same target, by 2*arccos(|w|): the numbers
    README gives beside the authors' (their w is cos(d/2), so an orientation past pi reads
    2*pi - d there); and before training every cell's egg already sits 2.67-2.71 rad away by
    the true angle, nearer than the task's start (2*pi - 3.487 = 2.796)."""
    run = AUTHORS_RESULTS / "authors-hard"
    record = json.loads((run / "run.json").read_text())
    finals: dict[str, list[float]] = {}
    for cell in record["cells"]:
        folder = run / cell["folder"]
        config = json.loads((folder / "config.json").read_text())
        with (folder / "eval_episodes.csv").open() as f:
            episodes = list(csv.DictReader(f))
        by_epoch: dict[int, list[float]] = {}
        for e in episodes:
            angle = _final_angle(e, config["target"], true_angle=True)
            by_epoch.setdefault(int(e["epoch"]), []).append(angle)
        assert 2.67 < np.mean(by_epoch[0]) < 2.71, folder
        finals.setdefault(cell["method"], []).append(float(np.mean(by_epoch[14])))
    assert {m: len(v) for m, v in finals.items()} == {"pgg": 5, "her": 5, "ddpg": 5}
    for method, (mean, std) in HARD_BY_TRUE_ANGLE.items():
        assert np.mean(finals[method]) == pytest.approx(mean, abs=5e-4), method
        assert np.std(finals[method], ddof=1) == pytest.approx(std, abs=5e-4), method


# README, the twins' Hard: the last epoch's training episodes' final distance (noisy, pursuing
# the method's goal), per seed, to the target by the true angle
HARD_TWIN_TRAINING = {
    "pgg": [1.475, 0.497, 0.933],
    "her": [2.612, 2.594, 2.646],
    "ddpg": [2.554, 2.573, 2.543],
}


def test_the_twins_hard_training_episodes_end_where_the_readme_says():
    """Each cycle of the last epoch (cycles.csv: 50 cycles of 40 episodes) averaged by hand, per
    seed: PGG's exploration ends far nearer the target (0.97 on average) than its deterministic
    test rollout (2.49), HER's and DDPG's where theirs do; the report's exploration curve
    (curves.csv from metrics.csv) is the mean of the same numbers."""
    from pggbench import report

    run = AUTHORS_RESULTS / "authors-hard-true-angle"
    for method, expected in HARD_TWIN_TRAINING.items():
        measured = []
        for seed in range(3):
            folder = run / "hand-egg-rotate-fixed-hard-true-angle" / method / f"seed_{seed}"
            with (folder / "cycles.csv").open() as f:
                last = [
                    float(r["train_final_distance"])
                    for r in csv.DictReader(f)
                    if r["epoch"] == "14"
                ]
            assert len(last) == 50
            measured.append(sum(last) / len(last))
        assert measured == pytest.approx(expected, abs=5e-4), method
    curves = report.build_report(report.load_runs([run]), reps=50).curves
    pgg = curves[(curves["method"] == "pgg") & (curves["epoch"] == 14)]
    assert float(pgg["train_final_distance_mean"].iloc[0]) == pytest.approx(0.968, abs=5e-4)
    assert float(pgg["final_distance_mean"].iloc[0]) == pytest.approx(2.493, abs=5e-4)


def test_the_committed_authors_run_is_drawn_against_episodes_while_cells_are_pending():
    """The authors' plots count episodes (100 steps each on the egg, their T); so do the
    report's figures for a task trained in their loop, also while some of its cells have not
    started and have no files yet (they take the run's config for their task)."""
    from pggbench import report

    run = AUTHORS_RESULTS / "authors-easy"
    data = report.load_runs([run])
    assert data.episode_length("hand-egg-rotate-fixed-easy") == 100.0


def test_every_figure_of_a_committed_authors_run_counts_episodes():
    """The distance, pursued-goal and exploration figures of the twins' Hard run all draw
    against episodes, ending at 14 epochs x 2,000 episodes (the authors' budget)."""
    from pggbench import report

    data = report.load_runs([AUTHORS_RESULTS / "authors-hard-true-angle"])
    built = report.build_report(data, reps=50)
    for figure in (
        report.figure_distance(data, built.curves),
        report.figure_pursued(data, built.goals, built.curves),
        report.figure_exploration(data, built.curves),
    ):
        axes = [ax for ax in figure.axes if ax.get_visible() and ax.lines]
        assert axes
        for ax in axes:
            assert ax.get_xlabel() == "episodes"
            ends = [line.get_xdata()[-1] for line in ax.lines if len(line.get_xdata()) > 2]
            assert max(ends) == pytest.approx(14 * 2000)
    blocks = report.report_blocks(built, 50, ["distance_steps"])
    figures = [c for b in blocks for c in [b, *b.children] if c.kind == "figure"]
    (caption,) = [f.text for f in figures if f.figure == "distance_steps"]
    assert caption.startswith("Final distance to the original target against episodes (")


def test_the_desired_normalizer_task_is_the_authors_easy_but_for_the_goal_normaliser():
    """hand-egg-rotate-fixed-easy-desired-normalizer trains as the authors' Easy at every preset,
    except that its goal normaliser learns from the pursued goals only, as their
    ddpg_agent._update_normalizer (sample_normal_transitions)."""
    from pggbench.config import as_dict, resolve_config

    easy, theirs = (
        load_task("hand-egg-rotate-fixed-easy"),
        load_task("hand-egg-rotate-fixed-easy-desired-normalizer"),
    )
    assert theirs.presets.keys() == easy.presets.keys()
    for preset in easy.presets:
        a, b = as_dict(resolve_config(easy, preset)), as_dict(resolve_config(theirs, preset))
        assert {k: (a[k], b[k]) for k in a if a[k] != b[k]} == {
            "goal_normalizer": ("training", "desired")
        }, preset
    assert (theirs.goal, theirs.target, theirs.start, theirs.method) == (
        easy.goal,
        easy.target,
        easy.start,
        easy.method,
    )


@pytest.mark.parametrize(
    "suite, refused",
    [
        ("authors-fig3.toml", None),
        ("authors-fig3-twins.toml", None),
        ("authors-normalizer.toml", "goal_normalizer = 'training'"),
    ],
)
def test_the_authors_suites_judge_the_committed_easy_only_with_its_normaliser(suite, refused):
    """The committed authors-easy cells trained with pggbench's goal normaliser: the Figure 3
    suites judge them; the normaliser suite, which pins the authors' normaliser, refuses them."""
    from pggbench import check, report

    rules = check.load_rules(Path(__file__).parent.parent / "benchmarks" / suite)
    problem = check.pin_problem(rules, report.load_run(AUTHORS_RESULTS / "authors-easy"))
    if refused is None:
        assert problem is None
    else:
        assert problem is not None and refused in problem and "not judged" in problem


@pytest.mark.parametrize("suite", ["authors-fig3.toml", "authors-fig3-twins.toml"])
def test_the_figure_3_suites_refuse_a_cell_trained_with_the_authors_normaliser(suite, tmp_path):
    """A copy of the committed Easy run with one cell's config.json saying it trained with
    goal_normalizer = "desired" is not judged by the Figure 3 suites, which pin pggbench's."""
    import shutil

    from pggbench import check, report

    run = tmp_path / "authors-easy"
    shutil.copytree(AUTHORS_RESULTS / "authors-easy", run)
    cell = run / "hand-egg-rotate-fixed-easy" / "her" / "seed_3" / "config.json"
    config = json.loads(cell.read_text())
    config["config"]["goal_normalizer"] = "desired"
    cell.write_text(json.dumps(config))
    rules = check.load_rules(Path(__file__).parent.parent / "benchmarks" / suite)
    problem = check.pin_problem(rules, report.load_run(run))
    assert problem is not None
    assert "her seed 3" in problem and "goal_normalizer = 'desired'" in problem
