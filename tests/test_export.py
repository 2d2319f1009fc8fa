"""`pggbench export RUN --to mlflow|tensorboard`, read back with each tracker's own reader.

One real small run is trained once for the module (two cells of the tiny task, 2 epochs each);
what MLflow (MlflowClient) and TensorBoard (its EventAccumulator) hold afterwards is compared
with metrics.csv as plain pandas reads it. Exporting again must add nothing, and a run exported
while it had one epoch must get its second epoch from the next export. The tests skip where the
extras (pip install 'pggbench[mlflow,tensorboard]') are not installed.
"""

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import error_line, invoke

EXPERIMENT = "pggbench"
TASKS = Path(__file__).resolve().parent.parent / "tasks"


def tiny_task_file(folder: Path) -> Path:
    """tests/conftest.py's tiny_task (2 epochs x 2 cycles), for a module-scoped run."""
    text = (
        (TASKS / "fetch-reach-far.toml")
        .read_text()
        .replace('name = "fetch-reach-far"', 'name = "tiny"')
    )
    quick = text.index("[presets.quick]")
    preset = (
        "[presets.quick]\nepochs = 2\ncycles = 2\nrollouts = 2\nbatches = 5\ntest_rollouts = 2\n\n"
    )
    text = text[:quick] + preset + text[text.index("[presets.paper]") :]
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(base folder, run directory) of a real run: ddpg and pgg, seed 0, 2 epochs."""
    base = tmp_path_factory.mktemp("export")
    result = invoke(
        "run",
        "--task",
        tiny_task_file(base),
        "--methods",
        "ddpg,pgg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--runs-dir",
        base / "runs",
        "--run-id",
        "r",
        "--quiet",
        "--workers",
        2,
    )
    assert result.exit_code == 0, result.output
    return base, base / "runs" / "r"


@pytest.fixture(autouse=True)
def no_outside_tracking(monkeypatch):
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")  # no network from the tests
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def cells_of(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "run.json").read_text())["cells"]


def expected_series(metrics: pd.DataFrame, column: str) -> list[tuple[int, float]]:
    """(env_steps, value) of a metrics.csv column, empty values left out."""
    return [
        (int(step), float(value))
        for step, value in zip(metrics["env_steps"], metrics[column])
        if not math.isnan(value)
    ]


# -- MLflow ---------------------------------------------------------------------------------------


def tracked(client, run_id: str) -> tuple[object, dict[str, object]]:
    """The parent MLflow run of a pggbench run and its nested runs by cell folder."""
    experiment = client.get_experiment_by_name(EXPERIMENT)
    runs = client.search_runs([experiment.experiment_id], f"tags.pggbench_run_id = '{run_id}'")
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    assert len(parents) == 1, [r.info.run_name for r in runs]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parents[0].info.run_id]
    assert len(children) == len(runs) - 1
    by_cell = {r.data.tags["pggbench_cell"]: r for r in children}
    assert len(by_cell) == len(children)  # one MLflow run per cell, never two
    return parents[0], by_cell


def histories(client, by_cell: dict, run_dir: Path) -> dict:
    return {
        (folder, column): [
            (m.step, m.value)
            for m in sorted(
                client.get_metric_history(child.info.run_id, column), key=lambda m: m.step
            )
        ]
        for folder, child in by_cell.items()
        for column in pd.read_csv(run_dir / folder / "metrics.csv").columns
    }


@pytest.mark.slow
def test_mlflow_export_reads_back_and_twice_adds_nothing(made, monkeypatch):
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    base, run_dir = made
    monkeypatch.chdir(base)  # the default store, ./mlflow.db, and its artifacts, ./mlruns
    first = invoke("export", "r", "--runs-dir", base / "runs", "--to", "mlflow")
    assert first.exit_code == 0, first.output
    assert "2 cell(s), 4 epoch(s) new, 0 already there" in first.output
    assert "mlflow ui --backend-store-uri sqlite:///mlflow.db" in first.output
    assert (base / "mlflow.db").is_file()

    client = MlflowClient(tracking_uri=f"sqlite:///{base / 'mlflow.db'}")
    record = json.loads((run_dir / "run.json").read_text())
    parent, by_cell = tracked(client, "r")
    assert parent.info.run_name == "r" and parent.info.status == "FINISHED"
    assert parent.data.tags["mlflow.source.git.commit"] == str(record["git"]["commit"])
    assert "run.json" in {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert set(by_cell) == {c["folder"] for c in record["cells"]}
    for cell in record["cells"]:
        child = by_cell[cell["folder"]]
        folder = run_dir / cell["folder"]
        config = json.loads((folder / "config.json").read_text())
        metrics = pd.read_csv(folder / "metrics.csv")
        assert len(metrics) == 2
        for column in metrics.columns:  # every column, values and steps exactly
            history = sorted(
                client.get_metric_history(child.info.run_id, column), key=lambda m: m.step
            )
            assert [(m.step, m.value) for m in history] == expected_series(metrics, column), (
                cell["folder"],
                column,
            )
        assert child.data.params == {k: str(v) for k, v in config["config"].items()}
        tags = child.data.tags
        assert (tags["task"], tags["method"], tags["method_label"], tags["seed"]) == (
            config["task"],
            config["method"],
            config["method_label"],
            str(config["seed"]),
        )
        assert tags["git_commit"] == str(record["git"]["commit"])
        assert tags["version.torch"] == record["versions"]["torch"]
        assert tags["version.pggbench"] == record["versions"]["pggbench"]
        assert child.info.status == "FINISHED"
        assert child.info.run_name == f"tiny {config['method_label']} seed 0"
        artifacts = {a.path for a in client.list_artifacts(child.info.run_id)}
        assert {"goals.rrd", "config.json"} <= artifacts
    assert (
        len(histories(client, by_cell, run_dir)[("tiny/pgg/seed_0", "pursued_goal_distance")]) == 2
    )
    assert histories(client, by_cell, run_dir)[("tiny/ddpg/seed_0", "pursued_goal_distance")] == []

    before = histories(client, by_cell, run_dir)
    again = invoke("export", run_dir, "--to", "mlflow")  # the run by its path this time
    assert again.exit_code == 0, again.output
    assert "0 epoch(s) new, 4 already there" in again.output
    parent_again, by_cell_again = tracked(client, "r")
    assert parent_again.info.run_id == parent.info.run_id
    assert {f: r.info.run_id for f, r in by_cell_again.items()} == {
        f: r.info.run_id for f, r in by_cell.items()
    }
    assert histories(client, by_cell_again, run_dir) == before


def test_mlflow_export_of_a_run_in_progress_gets_the_rest_later(made, tmp_path, monkeypatch):
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    base, run_dir = made
    live = tmp_path / "runs" / "live"
    shutil.copytree(run_dir, live, ignore=shutil.ignore_patterns("checkpoint.pt", "replay"))
    full = {c["folder"]: (live / c["folder"] / "metrics.csv").read_text() for c in cells_of(live)}
    for folder, text in full.items():  # the run as it was after its first epoch
        lines = text.splitlines(keepends=True)
        (live / folder / "metrics.csv").write_text("".join(lines[:2]))
    record = json.loads((live / "run.json").read_text())
    finished = {c["folder"]: c.pop("finished") for c in record["cells"]}
    for cell in record["cells"]:
        cell["status"] = "running"
    (live / "run.json").write_text(json.dumps(record))
    uri = f"sqlite:///{base / 'mlflow.db'}"  # the module's store: its tables exist already
    monkeypatch.chdir(tmp_path)

    first = invoke("export", live, "--to", "mlflow", "--tracking-uri", uri)
    assert first.exit_code == 0, first.output
    assert "2 cell(s), 2 epoch(s) new, 0 already there" in first.output
    client = MlflowClient(tracking_uri=uri)
    _, by_cell = tracked(client, "live")
    assert all(h == [] or len(h) == 1 for h in histories(client, by_cell, live).values())
    # nobody trains the copy (no lock held): its running cells are interrupted, as `ls` says
    assert {r.info.status for r in by_cell.values()} == {"KILLED"}

    for folder, text in full.items():  # the second epoch is written, the cells end
        (live / folder / "metrics.csv").write_text(text)
    for cell in record["cells"]:
        cell["status"], cell["finished"] = "done", finished[cell["folder"]]
    (live / "run.json").write_text(json.dumps(record))
    second = invoke("export", live, "--to", "mlflow", "--tracking-uri", uri)
    assert second.exit_code == 0, second.output
    assert "2 epoch(s) new, 2 already there" in second.output
    _, after = tracked(client, "live")
    assert {f: r.info.run_id for f, r in after.items()} == {
        f: r.info.run_id for f, r in by_cell.items()
    }
    for (folder, column), history in histories(client, after, live).items():
        metrics = pd.read_csv(live / folder / "metrics.csv")
        assert history == expected_series(metrics, column), (folder, column)
    assert {r.info.status for r in after.values()} == {"FINISHED"}


def test_mlflow_artifacts_go_beside_the_sqlite_store_not_the_working_folder(
    made, tmp_path, monkeypatch
):
    """An absolute sqlite:/// URI: MLflow alone would put a new experiment's artifacts in
    ./mlruns of the folder export ran in; they belong beside the database."""
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    _, run_dir = made
    store, elsewhere = tmp_path / "store", tmp_path / "elsewhere"
    store.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    uri = f"sqlite:///{store / 'tracking.db'}"
    result = invoke(
        "export", run_dir, "--to", "mlflow", "--tracking-uri", uri, "--experiment", "beside it"
    )
    assert result.exit_code == 0, result.output
    assert list(elsewhere.iterdir()) == []
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("beside it")
    folder = store / "mlruns" / "beside_it"
    assert Path(experiment.artifact_location) == folder
    parent = [
        r
        for r in client.search_runs([experiment.experiment_id])
        if r.data.tags.get("pggbench_kind") == "run"
    ]
    assert len(parent) == 1
    copied = folder / parent[0].info.run_id / "artifacts" / "run.json"
    assert copied.read_bytes() == (run_dir / "run.json").read_bytes()


# -- TensorBoard ----------------------------------------------------------------------------------


def read_events(cell_dir: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = list(cell_dir.glob("events.out.tfevents.*"))
    assert len(files) == 1, files  # one event file a cell, however often exported
    events = EventAccumulator(str(cell_dir))
    events.Reload()
    return events


def test_tensorboard_export_reads_back_and_twice_duplicates_nothing(made, tmp_path):
    pytest.importorskip("tensorboardX")
    pytest.importorskip("tensorboard")
    from tensorboard.plugins.hparams import plugin_data_pb2

    base, run_dir = made
    out = tmp_path / "tb"
    for attempt in range(2):
        result = invoke("export", "r", "--runs-dir", base / "runs", "--to", "tensorboard", out)
        assert result.exit_code == 0, result.output
        assert f"tensorboard --logdir {out}" in result.output
        assert sorted(p.name for p in out.iterdir()) == ["r"]  # no scratch left beside it
        for cell in cells_of(run_dir):
            metrics = pd.read_csv(run_dir / cell["folder"] / "metrics.csv")
            config = json.loads((run_dir / cell["folder"] / "config.json").read_text())
            events = read_events(out / "r" / cell["folder"])
            scalars = set(events.Tags()["scalars"])
            assert scalars == {c for c in metrics.columns if metrics[c].notna().any()}
            for column in scalars:  # TensorBoard keeps scalars as float32
                got = [(e.step, e.value) for e in events.Scalars(column)]
                want = [(s, float(np.float32(v))) for s, v in expected_series(metrics, column)]
                assert got == want, (attempt, cell["folder"], column)
            content = events.PluginTagToContent("hparams")
            start = plugin_data_pb2.HParamsPluginData.FromString(
                content["_hparams_/session_start_info"]
            ).session_start_info
            assert start.hparams["method"].string_value == cell["method"]
            assert start.hparams["seed"].number_value == cell["seed"]
            assert start.hparams["gamma"].number_value == config["config"]["gamma"]
            assert start.hparams["hidden"].string_value == str(config["config"]["hidden"])
            assert "_hparams_/session_end_info" in content  # the cell is done


def test_tensorboard_export_never_replaces_a_folder_it_did_not_write(made, tmp_path):
    pytest.importorskip("tensorboardX")
    base, run_dir = made
    (tmp_path / "tb" / "r").mkdir(parents=True)
    (tmp_path / "tb" / "r" / "mine.txt").write_text("keep")
    result = invoke("export", run_dir, "--to", "tensorboard", tmp_path / "tb")
    assert result.exit_code == 2
    assert "was not written by pggbench export" in error_line(result)
    assert (tmp_path / "tb" / "r" / "mine.txt").read_text() == "keep"
    inside = invoke("export", run_dir, "--to", "tensorboard", run_dir / "tb")
    assert inside.exit_code == 2 and "inside the run folder" in error_line(inside)
    assert not (run_dir / "tb").exists()


# -- bad input: one line, exit 2 ------------------------------------------------------------------


def test_bad_input_is_one_line_and_exit_2(made, tmp_path, monkeypatch):
    base, run_dir = made
    monkeypatch.chdir(tmp_path)
    bad_to = invoke("export", run_dir, "--to", "wandb")
    assert bad_to.exit_code == 2
    assert error_line(bad_to) == "error: unknown --to 'wandb'; valid choices: mlflow, tensorboard"
    no_to = invoke("export", run_dir)
    assert no_to.exit_code == 2 and "mlflow, tensorboard" in error_line(no_to)
    no_dir = invoke("export", run_dir, "--to", "tensorboard")
    assert no_dir.exit_code == 2 and "needs DIR" in error_line(no_dir)
    missing = invoke("export", "nope", "--runs-dir", base / "runs", "--to", "mlflow")
    assert missing.exit_code == 2 and "no run 'nope'" in error_line(missing)

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "run.json").write_text('{"cells": [')
    bad_json = invoke("export", corrupt, "--to", "mlflow")
    assert bad_json.exit_code == 2 and "run.json is corrupt" in error_line(bad_json)

    damaged = tmp_path / "damaged"
    shutil.copytree(run_dir, damaged, ignore=shutil.ignore_patterns("checkpoint.pt", "replay"))
    metrics = damaged / "tiny" / "pgg" / "seed_0" / "metrics.csv"
    metrics.write_text(metrics.read_text().replace(",0.0,", ",zero,", 1))
    bad_csv = invoke("export", damaged, "--to", "tensorboard", tmp_path / "tb")
    assert bad_csv.exit_code == 2
    assert "metrics.csv is corrupt: a value in column" in error_line(bad_csv)
    assert not (tmp_path / "tb").exists() and not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize("to, module", [("mlflow", "mlflow"), ("tensorboard", "tensorboardX")])
def test_a_missing_extra_names_its_install_command(made, tmp_path, monkeypatch, to, module):
    _, run_dir = made
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, module, None)  # import of it fails, as when not installed
    args = ["export", run_dir, "--to", to] + ([tmp_path / "tb"] if to == "tensorboard" else [])
    result = invoke(*args)
    assert result.exit_code == 2
    line = error_line(result)
    assert f"pip install 'pggbench[{to}]'" in line and module in line
    assert not (tmp_path / "tb").exists() and not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize("to", ["mlflow", "tensorboard"])
def test_a_linked_goals_rrd_is_refused_and_nothing_is_uploaded(made, tmp_path, monkeypatch, to):
    """A shared run whose goals.rrd links to a local file would upload that file as an
    artifact: refused in one line before any tracker is opened."""
    _, run_dir = made
    monkeypatch.chdir(tmp_path)
    copy = tmp_path / "shared"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("checkpoint.pt", "replay"))
    secret = tmp_path / "id_ed25519"
    secret.write_text("a private key\n")
    recording = copy / "tiny" / "pgg" / "seed_0" / "goals.rrd"
    recording.unlink(missing_ok=True)
    recording.symlink_to(secret)
    result = invoke("export", copy, "--to", to, *([tmp_path / "tb"] if to == "tensorboard" else []))
    assert result.exit_code == 2, result.output
    assert error_line(result) == (
        f"error: {recording} is a symbolic link (to {secret}) where "
        "pggbench keeps a file of its own, and pggbench never "
        "follows a link in a run or report folder; replace it with "
        "the file itself or remove it"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["id_ed25519", "shared"]
