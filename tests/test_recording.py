"""goals.rrd: built from a cell's plain files, read back with rerun's own reader."""

import json
import math
import time
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import pytest
from helpers import COMMIT, RUN_ID, read_rrd, rows_of, static_value
from rerun.chunk import RrdReader

from pggbench import recording
from pggbench.recording import (
    EGG_HALF_SIZES,
    egg_tips,
    keep_every,
    rerun_quaternion,
    write_cell_recording,
)
from pggbench.rundir import write_csv, write_json

# -- quaternions --------------------------------------------------------------------------------


def test_quaternion_order_and_rotation_of_a_known_quaternion():
    # a quarter turn about x, MuJoCo order (w, x, y, z): it takes body z to world -y
    half = math.sqrt(0.5)
    q = np.array([half, half, 0.0, 0.0])
    np.testing.assert_allclose(rerun_quaternion(q), [half, 0.0, 0.0, half])
    z_tip, x_tip = egg_tips(q)
    np.testing.assert_allclose(z_tip[0], [0.0, -EGG_HALF_SIZES[2], 0.0], atol=1e-12)
    np.testing.assert_allclose(x_tip[0], [EGG_HALF_SIZES[0], 0.0, 0.0], atol=1e-12)
    # a half turn about z keeps z and reverses x
    z_tip, x_tip = egg_tips(np.array([0.0, 0.0, 0.0, 1.0]))
    np.testing.assert_allclose(z_tip[0], [0.0, 0.0, EGG_HALF_SIZES[2]], atol=1e-12)
    np.testing.assert_allclose(x_tip[0], [-EGG_HALF_SIZES[0], 0.0, 0.0], atol=1e-12)


def xyzw_matrix(q):
    """Rotation matrix of a Rerun (x, y, z, w) quaternion, written out independently."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


# -- one cell -----------------------------------------------------------------------------------


def test_hand_cell_recording_holds_the_cells_values(run_copy):
    cell = run_copy / "hand-egg-spin-z-easy/pgg/seed_0"
    out = write_cell_recording(cell)  # run.json found three folders up
    assert out == cell / "goals.rrd" and out.is_file()
    assert not list(cell.glob(".goals.rrd*"))  # no temporary file left behind
    store, entities = read_rrd(out)
    assert store.application_id == "pggbench"

    for path in [
        "/distance/eval_final",
        "/distance/pursued_goal",
        "/distance/her_goals",
        "/distance/threshold",
        "/success_rate",
        "/learner/critic_loss",
        "/learner/mean_q",
        "/world",
        "/world/target/egg",
        "/world/target/tips",
        "/world/initial/egg",
        "/world/pursued_goal/egg",
        "/world/pursued_goal/axes",
        "/world/pursued_goal/tips",
        "/world/achieved/egg",
        "/world/achieved/tips",
        "/world/eval_path",
    ]:
        assert path in entities, path

    cycles = pd.read_csv(cell / "cycles.csv")
    metrics = pd.read_csv(cell / "metrics.csv")
    for path, column in [
        ("/distance/pursued_goal", "pursued_goal_distance"),
        ("/distance/her_goals", "her_goal_distance"),
        ("/learner/critic_loss", "critic_loss"),
        ("/learner/mean_q", "mean_q"),
    ]:
        rows = rows_of(entities, path)
        assert [r["cycle"] for r in rows] == list(range(len(cycles)))
        assert [r["epoch"] for r in rows] == cycles["epoch"].tolist()
        assert [r["env_steps"] for r in rows] == cycles["env_steps"].tolist()
        np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], cycles[column])
    per_epoch_cycle = [len(cycles[cycles["epoch"] <= e]) - 1 for e in metrics["epoch"]]
    for path, column in [
        ("/distance/eval_final", "final_distance"),
        ("/success_rate", "success_rate"),
    ]:
        rows = rows_of(entities, path)
        assert [r["epoch"] for r in rows] == metrics["epoch"].tolist()
        assert [r["cycle"] for r in rows] == per_epoch_cycle
        assert [r["env_steps"] for r in rows] == metrics["env_steps"].tolist()
        np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], metrics[column])

    # the selected goals: Rerun holds x, y, z, w of the file's w, x, y, z ...
    wxyz = cycles[[f"pursued_goal_{i}" for i in range(4)]].to_numpy()
    stored = np.array(
        [r["Ellipsoids3D:quaternions"][0] for r in rows_of(entities, "/world/pursued_goal/egg")]
    )
    np.testing.assert_allclose(
        stored,
        wxyz[:, [1, 2, 3, 0]] / np.linalg.norm(wxyz, axis=1, keepdims=True),
        rtol=1e-6,
        atol=1e-7,
    )
    # ... and the tips are those quaternions (read as Rerun reads them) applied to the egg's axes
    tips = np.array(
        [r["Points3D:positions"] for r in rows_of(entities, "/world/pursued_goal/tips")]
    )
    for q, (z_tip, x_tip) in zip(stored, tips):
        np.testing.assert_allclose(z_tip, xyzw_matrix(q) @ [0, 0, EGG_HALF_SIZES[2]], atol=1e-6)
        np.testing.assert_allclose(x_tip, xyzw_matrix(q) @ [EGG_HALF_SIZES[0], 0, 0], atol=1e-6)
    np.testing.assert_allclose(
        static_value(entities, "/world/target/egg", "Ellipsoids3D:half_sizes"),
        [EGG_HALF_SIZES],
        rtol=1e-6,
    )
    target = json.loads((cell / "config.json").read_text())["target"]
    np.testing.assert_allclose(
        static_value(entities, "/world/target/egg", "Ellipsoids3D:quaternions")[0],
        np.array(target)[[1, 2, 3, 0]],
        rtol=1e-6,
        atol=1e-7,
    )

    # every evaluation episode's final orientation, grouped by epoch
    episodes = pd.read_csv(cell / "eval_episodes.csv")
    achieved = rows_of(entities, "/world/achieved/egg")
    assert [r["epoch"] for r in achieved] == metrics["epoch"].tolist()
    for row, (_, group) in zip(achieved, episodes.groupby("epoch")):
        expected = group[[f"final_goal_{i}" for i in (1, 2, 3, 0)]].to_numpy()
        np.testing.assert_allclose(row["Ellipsoids3D:quaternions"], expected, rtol=1e-6, atol=1e-7)
    # one path an epoch: the long-axis (body z) tip of every step, then the body-x tip
    paths = pd.read_csv(cell / "eval_paths.csv")
    strips = rows_of(entities, "/world/eval_path")
    assert len(strips) == len(metrics)
    for row, (_, group) in zip(strips, paths.groupby("epoch")):
        z_strip, x_strip = row["LineStrips3D:strips"]
        quats = group[[f"goal_{i}" for i in range(4)]].to_numpy()
        assert len(z_strip) == len(group)
        for q, point in zip(quats, z_strip):
            matrix = np.zeros(9)
            mujoco.mju_quat2Mat(matrix, q / np.linalg.norm(q))
            np.testing.assert_allclose(
                point, matrix.reshape(3, 3) @ [0, 0, EGG_HALF_SIZES[2]], atol=1e-6
            )

    # the cell's properties
    props = rows_of(entities, "/__properties/cell", temporal=False)[0]
    assert props["task"] == ["hand-egg-spin-z-easy"] and props["method"] == ["pgg"]
    assert props["seed"] == [0] and props["run_id"] == [RUN_ID]
    assert props["git_commit"] == [COMMIT] and props["method_label"] == ["DDPG+HER+PGG"]
    # the layout is view's to add (a blueprint in every file leaks threads in rerun 0.41)
    assert RrdReader(out).blueprints() == []


def test_recording_id_is_stable_per_cell_and_distinct_between_cells(run_copy):
    hand = run_copy / "hand-egg-spin-z-easy/pgg/seed_0"
    first = read_rrd(write_cell_recording(hand))[0].recording_id
    again = read_rrd(write_cell_recording(hand))[0].recording_id
    other = read_rrd(write_cell_recording(run_copy / "fetch-reach-far/pgg/seed_0"))[0]
    assert first == again != other.recording_id


def test_fetch_cells_record_positions(run_copy):
    cell = run_copy / "fetch-reach-far/pgg/seed_0"
    record = json.loads((run_copy / "run.json").read_text())
    _, entities = read_rrd(write_cell_recording(cell, record))
    cycles = pd.read_csv(cell / "cycles.csv")
    points = rows_of(entities, "/world/pursued_goal/point")
    np.testing.assert_allclose(
        [r["Points3D:positions"][0] for r in points],
        cycles[["pursued_goal_0", "pursued_goal_1", "pursued_goal_2"]],
        rtol=1e-6,
    )
    target = json.loads((cell / "config.json").read_text())["target"]
    np.testing.assert_allclose(
        static_value(entities, "/world/target/point", "Points3D:positions"), [target], rtol=1e-6
    )
    np.testing.assert_allclose(
        static_value(entities, "/world/target/region", "Ellipsoids3D:half_sizes"),
        [[0.05] * 3],
        rtol=1e-6,
    )
    paths = pd.read_csv(cell / "eval_paths.csv")
    strips = rows_of(entities, "/world/eval_path")
    for row, (_, group) in zip(strips, paths.groupby("epoch")):
        [strip] = row["LineStrips3D:strips"]
        np.testing.assert_allclose(strip, group[["goal_0", "goal_1", "goal_2"]], rtol=1e-6)
    assert "/world/egg" not in entities and "/world/pursued_goal/egg" not in entities

    # HER alone: HER's goal distances, no PGG goals
    her = run_copy / "fetch-reach-far/her/seed_0"
    _, entities = read_rrd(write_cell_recording(her, record))
    assert "/distance/her_goals" in entities and "/world/achieved/point" in entities
    assert not any(
        path.startswith(("/distance/pursued_goal", "/world/pursued_goal")) for path in entities
    )
    her_cycles = pd.read_csv(her / "cycles.csv")
    np.testing.assert_allclose(
        [r["Scalars:scalars"][0] for r in rows_of(entities, "/distance/her_goals")],
        her_cycles["her_goal_distance"],
    )


def test_rewriting_every_epoch_leaves_no_threads_behind(run_copy):
    import psutil

    cell = run_copy / "hand-egg-spin-z-easy/pgg/seed_0"
    write_cell_recording(cell)
    threads = psutil.Process().num_threads()
    for _ in range(5):
        write_cell_recording(cell)
    assert psutil.Process().num_threads() <= threads


def test_a_failed_write_keeps_the_previous_recording(run_copy, monkeypatch):
    cell = run_copy / "fetch-reach-far/pgg/seed_0"
    before = write_cell_recording(cell).read_bytes()

    def broken(self, pgg):
        raise RuntimeError("disk full")

    monkeypatch.setattr(recording._Writer, "world", broken)
    with pytest.raises(RuntimeError):
        write_cell_recording(cell)
    assert (cell / "goals.rrd").read_bytes() == before
    assert sorted(p.name for p in cell.iterdir() if p.name.startswith(".")) == []


def test_subsampling_keeps_every_kth_row_and_the_last():
    kept = keep_every(25_000, 10_000)
    assert len(kept) <= 10_000 and kept[0] == 0 and kept[-1] == 24_999
    assert set(np.diff(kept[:-1])) == {3}
    np.testing.assert_array_equal(keep_every(7, 10), np.arange(7))
    kept = keep_every(10, 4)
    assert len(kept) <= 4 and kept[-1] == 9


def test_long_cells_are_subsampled_consistently(run_copy, monkeypatch):
    monkeypatch.setattr(recording, "MAX_CYCLE_ROWS", 2)
    cell = run_copy / "hand-egg-spin-z-easy/pgg/seed_0"
    _, entities = read_rrd(write_cell_recording(cell))
    cycles = pd.read_csv(cell / "cycles.csv")
    kept = keep_every(len(cycles), 2)
    for path in ["/distance/pursued_goal", "/learner/critic_loss", "/world/pursued_goal/egg"]:
        assert [r["cycle"] for r in rows_of(entities, path)] == kept.tolist()
    np.testing.assert_allclose(
        [r["Scalars:scalars"][0] for r in rows_of(entities, "/learner/critic_loss")],
        cycles["critic_loss"].to_numpy()[kept],
    )


def synthetic_cell(
    cell_dir: Path, template: Path, epochs: int, cycles: int, episodes: int, steps: int
) -> None:
    """A cell folder of the given size with random orientations (the worst case to compress)."""
    rng = np.random.default_rng(0)
    config = json.loads((template / "config.json").read_text())
    config["config"].update(epochs=epochs, cycles=cycles, test_rollouts=episodes)
    write_json(cell_dir / "config.json", config)

    def quats(n):
        q = rng.normal(size=(n, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    cycle_rows = [
        {
            "epoch": i // cycles + 1,
            "cycle": i % cycles,
            "env_steps": (i + 1) * 200,
            "pursued_goal_distance": rng.uniform(0, 3),
            "pursued_success_rate": 0.0,
            "train_final_distance": rng.uniform(0, 3),
            "train_drop_rate": 0.0,
            "her_goal_distance": rng.uniform(0, 3),
            "critic_loss": rng.uniform(),
            "actor_loss": rng.uniform(),
            "mean_q": -rng.uniform(0, 50),
            **{f"pursued_goal_{j}": v for j, v in enumerate(q)},
        }
        for i, q in enumerate(quats(epochs * cycles))
    ]
    metrics, episode_rows, paths = [], [], []
    for e in range(1, epochs + 1):
        metrics.append(
            {
                "epoch": e,
                "env_steps": e * cycles * 200,
                "updates": e * cycles * 40,
                "wall_time_s": 40.0 * e,
                "final_distance": rng.uniform(0, 3),
                "final_distance_std": 0.0,
                "success_rate": rng.uniform(),
                "drop_rate": 0.0,
                "train_final_distance": 1.0,
                "train_drop_rate": 0.0,
                "pgg_goal_distance": 1.0,
                "her_goal_distance": 1.0,
                "critic_loss": 0.5,
                "actor_loss": 0.5,
                "mean_q": -3.0,
            }
        )
        episode_rows += [
            {
                "epoch": e,
                "episode": k,
                "final_distance": rng.uniform(0, 3),
                "success": 0,
                "dropped": 0,
                **{f"final_goal_{j}": v for j, v in enumerate(q)},
            }
            for k, q in enumerate(quats(episodes))
        ]
        paths += [
            {"epoch": e, "t": t, **{f"goal_{j}": v for j, v in enumerate(q)}}
            for t, q in enumerate(quats(steps + 1))
        ]
    write_csv(cell_dir / "cycles.csv", cycle_rows)
    write_csv(cell_dir / "metrics.csv", metrics)
    write_csv(cell_dir / "eval_episodes.csv", episode_rows)
    write_csv(cell_dir / "eval_paths.csv", paths)


def test_a_paper_size_hand_cell_stays_under_20_mb(trained_run, tmp_path):
    # the paper preset of hand-egg-spin-z-easy: 200 epochs x 50 cycles, 10 evaluation episodes
    # of 100 steps
    cell = tmp_path / "hand-egg-spin-z-easy/pgg/seed_0"
    synthetic_cell(cell, trained_run / "hand-egg-spin-z-easy/pgg/seed_0", 200, 50, 10, 100)
    started = time.perf_counter()
    out = write_cell_recording(cell)
    seconds = time.perf_counter() - started
    size = out.stat().st_size
    print(f"paper-size hand cell: {size / 1e6:.1f} MB in {seconds:.2f} s")
    assert size < 20e6
    _, entities = read_rrd(out)
    assert len(rows_of(entities, "/world/pursued_goal/egg")) == 10_000  # nothing dropped
    assert len(rows_of(entities, "/world/eval_path")) == 200
