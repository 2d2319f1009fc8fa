"""goals.rrd: built from a cell's plain files, read back with rerun's own reader."""

import dataclasses
import json
import math
import os
import shutil
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import pytest
from helpers import error_line, invoke
from rerun.chunk import RrdReader

from pggbench import recording
from pggbench.recording import (
    EGG_HALF_SIZES,
    egg_tips,
    keep_every,
    rerun_quaternion,
    rotation_matrices,
    write_cell_recording,
)
from pggbench.rundir import write_csv, write_json

RUN_ID = "20260101-000000-abcdef"
COMMIT = "0123456789abcdef0123456789abcdef01234567"
CELLS = [("hand-egg-rotate-easy", "pgg", 0), ("fetch-reach-far", "pgg", 0),
         ("fetch-reach-far", "her", 0)]


def tiny_cell(task_name: str, method: str, seed: int, cell_dir: Path) -> None:
    from pggbench.task import load_task
    from pggbench.train import resolve_config, train_cell

    task = load_task(task_name)
    config = dataclasses.replace(resolve_config(task, "quick"), epochs=2, cycles=3, batches=2,
                                 test_rollouts=2)
    train_cell(task, method, seed, config, cell_dir, keep_checkpoint=False)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """runs/<RUN_ID>/ with three small trained cells and one pending cell without files."""
    runs = tmp_path_factory.mktemp("runs")
    run_dir = runs / RUN_ID
    cells = []
    for task, method, seed in CELLS:
        folder = f"{task}/{method}/seed_{seed}"
        tiny_cell(task, method, seed, run_dir / folder)
        cells.append({"task": task, "method": method, "seed": seed, "folder": folder,
                      "status": "done"})
    cells.append({"task": "fetch-reach-far", "method": "ddpg", "seed": 0,
                  "folder": "fetch-reach-far/ddpg/seed_0", "status": "pending"})
    write_json(run_dir / "run.json", {"format": 1, "id": RUN_ID, "created": "2026-01-01T00:00:00",
                                      "git": {"commit": COMMIT, "dirty": False}, "cells": cells})
    return run_dir


@pytest.fixture
def run_copy(trained_run, tmp_path) -> Path:
    """A private copy of the trained run, without recordings."""
    runs = tmp_path / "runs"
    shutil.copytree(trained_run, runs / RUN_ID, ignore=shutil.ignore_patterns("*.rrd"))
    return runs / RUN_ID


def read_rrd(path: Path, store=None):
    """Rerun's reader: the store entry and {entity path: [record batches]} of one recording."""
    reader = RrdReader(path)
    if store is None:
        [store] = reader.recordings()
    entities = defaultdict(list)
    for chunk in reader.stream(store=store):
        entities[chunk.entity_path].append(chunk.to_record_batch())
    return store, entities


def rows_of(entities, path: str, temporal: bool = True) -> list[dict]:
    """Every logged row of one entity, ordered by the cycle timeline (temporal rows only)."""
    rows = [row for batch in entities[path] for row in batch.to_pylist()
            if ("cycle" in batch.schema.names) == temporal]
    return sorted(rows, key=lambda r: r["cycle"]) if temporal else rows


def static_value(entities, path: str, component: str):
    values = [row[component] for row in rows_of(entities, path, temporal=False)
              if row.get(component) is not None]
    assert values, f"{path} has no static {component}"
    return values[-1]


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


def test_rotation_matrices_agree_with_mujoco():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(20, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    ours = rotation_matrices(quats)
    for q, matrix in zip(quats, ours):
        expected = np.zeros(9)
        mujoco.mju_quat2Mat(expected, q)  # MuJoCo's own conversion of its (w, x, y, z) order
        np.testing.assert_allclose(matrix, expected.reshape(3, 3), atol=1e-12)


def xyzw_matrix(q):
    """Rotation matrix of a Rerun (x, y, z, w) quaternion, written out independently."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


# -- one cell -----------------------------------------------------------------------------------


def test_hand_cell_recording_holds_the_cells_values(run_copy):
    cell = run_copy / "hand-egg-rotate-easy/pgg/seed_0"
    out = write_cell_recording(cell)  # run.json found three folders up
    assert out == cell / "goals.rrd" and out.is_file()
    assert not list(cell.glob(".goals.rrd*"))  # no temporary file left behind
    store, entities = read_rrd(out)
    assert store.application_id == "pggbench"

    for path in ["/distance/eval_final", "/distance/pursued_goal", "/distance/her_goals",
                 "/distance/threshold", "/success_rate", "/learner/critic_loss",
                 "/learner/mean_q", "/world", "/world/target/egg", "/world/target/tips",
                 "/world/initial/egg", "/world/pursued_goal/egg", "/world/pursued_goal/axes",
                 "/world/pursued_goal/tips", "/world/achieved/egg", "/world/achieved/tips",
                 "/world/eval_path"]:
        assert path in entities, path

    cycles = pd.read_csv(cell / "cycles.csv")
    metrics = pd.read_csv(cell / "metrics.csv")
    for path, column in [("/distance/pursued_goal", "pursued_goal_distance"),
                         ("/distance/her_goals", "her_goal_distance"),
                         ("/learner/critic_loss", "critic_loss"), ("/learner/mean_q", "mean_q")]:
        rows = rows_of(entities, path)
        assert [r["cycle"] for r in rows] == list(range(len(cycles)))
        assert [r["epoch"] for r in rows] == cycles["epoch"].tolist()
        assert [r["env_steps"] for r in rows] == cycles["env_steps"].tolist()
        np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], cycles[column])
    per_epoch_cycle = [len(cycles[cycles["epoch"] <= e]) - 1 for e in metrics["epoch"]]
    for path, column in [("/distance/eval_final", "final_distance"),
                         ("/success_rate", "success_rate")]:
        rows = rows_of(entities, path)
        assert [r["epoch"] for r in rows] == metrics["epoch"].tolist()
        assert [r["cycle"] for r in rows] == per_epoch_cycle
        assert [r["env_steps"] for r in rows] == metrics["env_steps"].tolist()
        np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], metrics[column])

    # the selected goals: Rerun holds x, y, z, w of the file's w, x, y, z ...
    wxyz = cycles[[f"pursued_goal_{i}" for i in range(4)]].to_numpy()
    stored = np.array([r["Ellipsoids3D:quaternions"][0] for r in rows_of(entities,
                                                                         "/world/pursued_goal/egg")])
    np.testing.assert_allclose(stored, wxyz[:, [1, 2, 3, 0]] / np.linalg.norm(wxyz, axis=1,
                                                                               keepdims=True),
                               rtol=1e-6, atol=1e-7)
    # ... and the tips are those quaternions (read as Rerun reads them) applied to the egg's axes
    tips = np.array([r["Points3D:positions"] for r in rows_of(entities, "/world/pursued_goal/tips")])
    for q, (z_tip, x_tip) in zip(stored, tips):
        np.testing.assert_allclose(z_tip, xyzw_matrix(q) @ [0, 0, EGG_HALF_SIZES[2]], atol=1e-6)
        np.testing.assert_allclose(x_tip, xyzw_matrix(q) @ [EGG_HALF_SIZES[0], 0, 0], atol=1e-6)
    np.testing.assert_allclose(
        static_value(entities, "/world/target/egg", "Ellipsoids3D:half_sizes"),
        [EGG_HALF_SIZES], rtol=1e-6)
    target = json.loads((cell / "config.json").read_text())["target"]
    np.testing.assert_allclose(
        static_value(entities, "/world/target/egg", "Ellipsoids3D:quaternions")[0],
        np.array(target)[[1, 2, 3, 0]], rtol=1e-6, atol=1e-7)

    # every evaluation episode's final orientation, grouped by epoch
    episodes = pd.read_csv(cell / "eval_episodes.csv")
    achieved = rows_of(entities, "/world/achieved/egg")
    assert [r["epoch"] for r in achieved] == metrics["epoch"].tolist()
    for row, (_, group) in zip(achieved, episodes.groupby("epoch")):
        expected = group[[f"final_goal_{i}" for i in (1, 2, 3, 0)]].to_numpy()
        np.testing.assert_allclose(row["Ellipsoids3D:quaternions"], expected, rtol=1e-6,
                                   atol=1e-7)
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
            np.testing.assert_allclose(point, matrix.reshape(3, 3) @ [0, 0, EGG_HALF_SIZES[2]],
                                       atol=1e-6)

    # the cell's properties
    props = rows_of(entities, "/__properties/cell", temporal=False)[0]
    assert props["task"] == ["hand-egg-rotate-easy"] and props["method"] == ["pgg"]
    assert props["seed"] == [0] and props["run_id"] == [RUN_ID]
    assert props["git_commit"] == [COMMIT] and props["method_label"] == ["DDPG+HER+PGG"]
    [layout] = RrdReader(out).blueprints()
    views = {}
    for chunk in RrdReader(out).stream(store=layout):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            row = batch.to_pylist()[0]
            views[row["ViewBlueprint:display_name"][0]] = row["ViewBlueprint:class_identifier"][0]
    assert views == {"distance to the target": "TimeSeries", "evaluation success rate":
                     "TimeSeries", "critic loss": "TimeSeries", "mean Q": "TimeSeries",
                     "now": "3D", "goal trail": "3D"}


def test_recording_id_is_stable_per_cell_and_distinct_between_cells(run_copy):
    hand = run_copy / "hand-egg-rotate-easy/pgg/seed_0"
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
    np.testing.assert_allclose([r["Points3D:positions"][0] for r in points],
                               cycles[["pursued_goal_0", "pursued_goal_1", "pursued_goal_2"]],
                               rtol=1e-6)
    target = json.loads((cell / "config.json").read_text())["target"]
    np.testing.assert_allclose(static_value(entities, "/world/target/point", "Points3D:positions"),
                               [target], rtol=1e-6)
    np.testing.assert_allclose(
        static_value(entities, "/world/target/region", "Ellipsoids3D:half_sizes"), [[0.05] * 3],
        rtol=1e-6)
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
    assert not any(path.startswith(("/distance/pursued_goal", "/world/pursued_goal"))
                   for path in entities)
    her_cycles = pd.read_csv(her / "cycles.csv")
    np.testing.assert_allclose(
        [r["Scalars:scalars"][0] for r in rows_of(entities, "/distance/her_goals")],
        her_cycles["her_goal_distance"])


def test_rewriting_every_epoch_leaves_no_threads_behind(run_copy):
    import psutil

    cell = run_copy / "hand-egg-rotate-easy/pgg/seed_0"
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
    cell = run_copy / "hand-egg-rotate-easy/pgg/seed_0"
    _, entities = read_rrd(write_cell_recording(cell))
    cycles = pd.read_csv(cell / "cycles.csv")
    kept = keep_every(len(cycles), 2)
    for path in ["/distance/pursued_goal", "/learner/critic_loss", "/world/pursued_goal/egg"]:
        assert [r["cycle"] for r in rows_of(entities, path)] == kept.tolist()
    np.testing.assert_allclose(
        [r["Scalars:scalars"][0] for r in rows_of(entities, "/learner/critic_loss")],
        cycles["critic_loss"].to_numpy()[kept])


def synthetic_cell(cell_dir: Path, template: Path, epochs: int, cycles: int, episodes: int,
                   steps: int) -> None:
    """A cell folder of the given size with random orientations (the worst case to compress)."""
    rng = np.random.default_rng(0)
    config = json.loads((template / "config.json").read_text())
    config["config"].update(epochs=epochs, cycles=cycles, test_rollouts=episodes)
    write_json(cell_dir / "config.json", config)

    def quats(n):
        q = rng.normal(size=(n, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    cycle_rows = [{"epoch": i // cycles + 1, "cycle": i % cycles, "env_steps": (i + 1) * 200,
                   "pursued_goal_distance": rng.uniform(0, 3), "pursued_success_rate": 0.0,
                   "train_final_distance": rng.uniform(0, 3), "train_drop_rate": 0.0,
                   "her_goal_distance": rng.uniform(0, 3), "critic_loss": rng.uniform(),
                   "actor_loss": rng.uniform(), "mean_q": -rng.uniform(0, 50),
                   **{f"pursued_goal_{j}": v for j, v in enumerate(q)}}
                  for i, q in enumerate(quats(epochs * cycles))]
    metrics, episode_rows, paths = [], [], []
    for e in range(1, epochs + 1):
        metrics.append({"epoch": e, "env_steps": e * cycles * 200, "updates": e * cycles * 40,
                        "wall_time_s": 40.0 * e, "final_distance": rng.uniform(0, 3),
                        "final_distance_std": 0.0, "success_rate": rng.uniform(),
                        "drop_rate": 0.0, "train_final_distance": 1.0, "train_drop_rate": 0.0,
                        "pgg_goal_distance": 1.0, "her_goal_distance": 1.0, "critic_loss": 0.5,
                        "actor_loss": 0.5, "mean_q": -3.0})
        episode_rows += [{"epoch": e, "episode": k, "final_distance": rng.uniform(0, 3),
                          "success": 0, "dropped": 0,
                          **{f"final_goal_{j}": v for j, v in enumerate(q)}}
                         for k, q in enumerate(quats(episodes))]
        paths += [{"epoch": e, "t": t, **{f"goal_{j}": v for j, v in enumerate(q)}}
                  for t, q in enumerate(quats(steps + 1))]
    write_csv(cell_dir / "cycles.csv", cycle_rows)
    write_csv(cell_dir / "metrics.csv", metrics)
    write_csv(cell_dir / "eval_episodes.csv", episode_rows)
    write_csv(cell_dir / "eval_paths.csv", paths)


def test_a_paper_size_hand_cell_stays_under_20_mb(trained_run, tmp_path):
    # the paper preset of hand-egg-rotate-easy: 200 epochs x 50 cycles, 10 evaluation episodes
    # of 100 steps
    cell = tmp_path / "hand-egg-rotate-easy/pgg/seed_0"
    synthetic_cell(cell, trained_run / "hand-egg-rotate-easy/pgg/seed_0", 200, 50, 10, 100)
    started = time.perf_counter()
    out = write_cell_recording(cell)
    seconds = time.perf_counter() - started
    size = out.stat().st_size
    print(f"paper-size hand cell: {size / 1e6:.1f} MB in {seconds:.2f} s")
    assert size < 20e6
    _, entities = read_rrd(out)
    assert len(rows_of(entities, "/world/pursued_goal/egg")) == 10_000  # nothing dropped
    assert len(rows_of(entities, "/world/eval_path")) == 200


# -- pggbench view ------------------------------------------------------------------------------


def files_under(path: Path) -> dict[str, int]:
    return {str(p.relative_to(path)): p.stat().st_mtime_ns for p in path.rglob("*")}


@pytest.fixture
def no_display(monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)  # view's default output goes to ./reports/<run-id>/


def test_view_save_writes_one_rrd_with_every_cell(run_copy, tmp_path, no_display):
    out = tmp_path / "all.rrd"
    before = files_under(run_copy)
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--save", out)
    assert result.exit_code == 0, result.output
    assert f"rerun {out}" in result.output or f"/rerun {out}" in result.output
    assert files_under(run_copy) == before  # recorded on the way, outside the run
    ids = {}
    for task, method, seed in CELLS:
        cell = run_copy / f"{task}/{method}/seed_{seed}"
        reference = write_cell_recording(cell, out=tmp_path / f"{task}-{method}-{seed}.rrd")
        ids[read_rrd(reference)[0].recording_id] = (task, method, seed)
    stores = RrdReader(out).recordings()
    assert {s.recording_id for s in stores} == set(ids)
    for store in stores:
        task, method, seed = ids[store.recording_id]
        _, entities = read_rrd(out, store)
        props = rows_of(entities, "/__properties/cell", temporal=False)[0]
        assert (props["task"], props["method"], props["seed"]) == ([task], [method], [seed])
    assert not (run_copy / "fetch-reach-far/ddpg/seed_0").exists()  # the pending cell


def test_view_defaults_to_the_latest_run_and_writes_view_rrd(run_copy, tmp_path, no_display):
    older = run_copy.parent / "older"
    shutil.copytree(run_copy, older)
    record = json.loads((older / "run.json").read_text())
    write_json(older / "run.json", {**record, "id": "older", "created": "2025-01-01T00:00:00"})
    before = files_under(run_copy.parent)
    result = invoke("view", "--runs-dir", run_copy.parent, "--method", "pgg", "--task",
                    "fetch-reach-far", "--seed", "0")
    assert result.exit_code == 0, result.output
    out = Path("reports") / RUN_ID / "view.rrd"
    assert f"wrote {out}:" in result.output
    cell = run_copy / "fetch-reach-far/pgg/seed_0"
    assert [s.recording_id for s in RrdReader(tmp_path / out).recordings()] == [
        read_rrd(write_cell_recording(cell, out=tmp_path / "ref.rrd"))[0].recording_id]
    assert files_under(run_copy.parent) == before
    assert not (tmp_path / "reports" / "older").exists()


def test_view_opens_the_viewer_where_there_is_a_display(run_copy, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DISPLAY", ":0")
    opened = []
    monkeypatch.setattr(recording, "spawn_viewer", opened.extend)
    cell = run_copy / "fetch-reach-far/her/seed_0"
    before = files_under(run_copy)
    # no goals.rrd in the cell: recorded outside the run, merged beside its report, opened
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--method", "her")
    assert result.exit_code == 0, result.output
    assert opened == [Path("reports") / RUN_ID / "view.rrd"]
    assert (tmp_path / opened[0]).is_file() and files_under(run_copy) == before
    # a current goals.rrd (training writes one): opened as it is, nothing written
    write_cell_recording(cell)
    (tmp_path / opened[0]).unlink()
    opened.clear()
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--method", "her")
    assert result.exit_code == 0, result.output
    assert opened == [cell / "goals.rrd"]
    assert not (tmp_path / "reports" / RUN_ID / "view.rrd").exists()


def test_view_rebuilds_a_stale_recording_outside_the_cell(run_copy, tmp_path):
    cell = run_copy / "fetch-reach-far/her/seed_0"
    scratch = tmp_path / "scratch"
    first = recording.ensure_recording(cell, None, scratch)  # none yet: built in scratch
    assert first.parent == scratch and not (cell / "goals.rrd").exists()
    own = write_cell_recording(cell)  # as training writes it
    assert recording.ensure_recording(cell, None, scratch) == own  # current: used as it is
    later = time.time() + 5
    os.utime(cell / "metrics.csv", (later, later))  # a new epoch was written
    before = files_under(cell)
    rebuilt = recording.ensure_recording(cell, None, scratch)
    assert rebuilt.parent == scratch and rebuilt != first
    assert files_under(cell) == before
    assert read_rrd(rebuilt)[0].recording_id == read_rrd(own)[0].recording_id


def test_view_never_writes_inside_the_run_folder(run_copy, tmp_path, no_display, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where view records stale cells
    # one cell with a current goals.rrd, one whose goals.rrd is stale, the others without one
    hand = run_copy / "hand-egg-rotate-easy/pgg/seed_0"
    write_cell_recording(hand)
    fetch = run_copy / "fetch-reach-far/pgg/seed_0"
    write_cell_recording(fetch)
    metrics = pd.read_csv(fetch / "metrics.csv")
    metrics.loc[metrics.index[-1], "final_distance"] = 0.123  # a new value after goals.rrd
    write_csv(fetch / "metrics.csv", metrics.to_dict("records"))
    later = time.time() + 5
    os.utime(fetch / "metrics.csv", (later, later))
    before = files_under(run_copy)
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--task", "fetch-reach-far")
    assert result.exit_code == 0, result.output
    assert files_under(run_copy) == before
    out = tmp_path / "reports" / RUN_ID / "view.rrd"
    stores = {store.recording_id: store for store in RrdReader(out).recordings()}
    _, entities = read_rrd(out, stores[read_rrd(fetch / "goals.rrd")[0].recording_id])
    assert rows_of(entities, "/distance/eval_final")[-1]["Scalars:scalars"] == [0.123]
    assert not list(scratch.iterdir())  # the temporary recordings are gone
    # --save into the run folder is refused: the run is only read
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--save",
                    run_copy / "view.rrd")
    assert result.exit_code == 2
    assert f"{run_copy / 'view.rrd'} is inside the run folder" in error_line(result)
    assert files_under(run_copy) == before


def _break(run_dir: Path, name: str, edit) -> None:
    path = run_dir / name
    path.write_text(edit(path.read_text()))


def _cell_2(change):
    """An edit of run.json's third cell (fetch-reach-far her seed 0)."""
    def edit(text: str) -> str:
        record = json.loads(text)
        change(record["cells"][2])
        return json.dumps(record)
    return edit


@pytest.mark.parametrize("name, edit, expected", [
    ("run.json", lambda t: "[]", "run.json is corrupt: not a JSON object"),
    ("run.json", lambda t: "{}", "run.json is corrupt: no 'cells' list"),
    ("run.json", lambda t: "not json", "run.json is corrupt: Expecting value"),
    ("run.json", _cell_2(lambda cell: cell.pop("folder")),
     "run.json is corrupt: cell 2 lacks 'folder'"),
    ("run.json", _cell_2(lambda cell: cell.update(folder="../elsewhere")),
     "run.json is corrupt: cell 2 has a folder outside the run (../elsewhere)"),
    ("fetch-reach-far/her/seed_0/config.json", lambda t: t[:20],
     "fetch-reach-far/her/seed_0/config.json is corrupt: "),
    ("fetch-reach-far/her/seed_0/config.json", lambda t: "[]",
     "fetch-reach-far/her/seed_0/config.json is corrupt: not a JSON object"),
    ("fetch-reach-far/her/seed_0/metrics.csv", lambda t: t[:-4],
     "fetch-reach-far/her/seed_0/metrics.csv is corrupt: its last line is cut short"),
    ("fetch-reach-far/her/seed_0/metrics.csv",
     lambda t: "\n".join(t.splitlines()[:-1] + [t.splitlines()[-1].rsplit(",", 2)[0]]) + "\n",
     "fetch-reach-far/her/seed_0/metrics.csv is corrupt: line 3 has "),
    ("fetch-reach-far/her/seed_0/cycles.csv",
     lambda t: t.replace("\n1,", "\nx,", 1),
     "fetch-reach-far/her/seed_0/cycles.csv is corrupt: a value in column 'epoch' is not a "
     "number (line 2: 'x')"),
    ("fetch-reach-far/her/seed_0/eval_paths.csv", lambda t: t.replace("epoch,t,", "epoch,step,"),
     "fetch-reach-far/her/seed_0/eval_paths.csv is corrupt: no column 't'"),
])
def test_view_of_a_corrupt_run_is_one_line_exit_2_and_writes_nothing(run_copy, tmp_path,
                                                                    no_display, name, edit,
                                                                    expected):
    _break(run_copy, name, edit)
    runs = run_copy.parent
    before = files_under(tmp_path)
    result = invoke("view", RUN_ID, "--runs-dir", runs, "--method", "her")
    assert result.exit_code == 2, result.output
    line = error_line(result)
    assert f"{run_copy / name}" in line and expected in line, line
    assert files_under(tmp_path) == before


def test_a_corrupt_run_beside_does_not_stop_view(run_copy, tmp_path, no_display):
    broken = run_copy.parent / "zz-broken"
    broken.mkdir()
    (broken / "run.json").write_text("[]")
    result = invoke("view", "--runs-dir", run_copy.parent, "--method", "her")  # the latest
    assert result.exit_code == 0, result.output
    assert (tmp_path / "reports" / RUN_ID / "view.rrd").is_file()


@pytest.mark.parametrize("args, expected", [
    (["missing"], f"no run 'missing' (neither a run id in {{runs}} nor a directory); valid runs "
                  f"in {{runs}}: {RUN_ID}"),
    ([RUN_ID, "--method", "sac"], "unknown method 'sac'; valid methods: ddpg, her, pgg, pgg-noher"),
    ([RUN_ID, "--method", "pgg-noher"],
     f"no cell of run '{RUN_ID}' has --method pgg-noher; valid: her, pgg"),
    ([RUN_ID, "--task", "hand-egg-rotate-hard"],
     f"no cell of run '{RUN_ID}' has --task hand-egg-rotate-hard; valid: fetch-reach-far, "
     "hand-egg-rotate-easy"),
    ([RUN_ID, "--task", "hand-egg-rotate-easy", "--method", "her"],
     f"no cell of run '{RUN_ID}' has --method her; valid: pgg"),
    ([RUN_ID, "--seed", "3"], f"no cell of run '{RUN_ID}' has --seed 3; valid: 0"),
    ([RUN_ID, "--save", "out.txt"], "--save must name a .rrd file"),
])
def test_view_bad_input_is_one_line_exit_2_and_writes_nothing(run_copy, no_display, args,
                                                              expected):
    runs = run_copy.parent
    before = files_under(runs)
    result = invoke("view", *args, "--runs-dir", runs)
    assert result.exit_code == 2, result.output
    assert expected.format(runs=runs) in error_line(result)
    assert files_under(runs) == before


def test_view_without_runs_says_so(tmp_path, no_display):
    result = invoke("view", "--runs-dir", tmp_path / "nothing")
    assert result.exit_code == 2
    assert "no runs in" in error_line(result)
    assert not (tmp_path / "nothing").exists()
