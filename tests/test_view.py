"""pggbench view: the run's recordings opened or merged, the run folder only read."""

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest
from helpers import CELLS, RUN_ID, error_line, files_under, invoke, read_rrd, rows_of
from rerun.chunk import RrdReader

from pggbench import view
from pggbench.recording import write_cell_recording
from pggbench.rundir import write_csv, write_json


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
    # and the layout: the recording module's blueprint, its views by name
    [layout] = RrdReader(out).blueprints()
    views = {}
    for chunk in RrdReader(out).stream(store=layout):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            row = batch.to_pylist()[0]
            views[row["ViewBlueprint:display_name"][0]] = row["ViewBlueprint:class_identifier"][0]
    assert views == {
        "distance to the target": "TimeSeries",
        "evaluation success rate": "TimeSeries",
        "critic loss": "TimeSeries",
        "mean Q": "TimeSeries",
        "now": "3D",
        "goal trail": "3D",
    }


def test_view_defaults_to_the_latest_run_and_writes_view_rrd(run_copy, tmp_path, no_display):
    older = run_copy.parent / "older"
    shutil.copytree(run_copy, older)
    record = json.loads((older / "run.json").read_text())
    write_json(older / "run.json", {**record, "id": "older", "created": "2025-01-01T00:00:00"})
    before = files_under(run_copy.parent)
    result = invoke(
        "view",
        "--runs-dir",
        run_copy.parent,
        "--method",
        "pgg",
        "--task",
        "fetch-reach-far",
        "--seed",
        "0",
    )
    assert result.exit_code == 0, result.output
    out = Path("reports") / RUN_ID / "view.rrd"
    assert f"wrote {out}:" in result.output
    cell = run_copy / "fetch-reach-far/pgg/seed_0"
    assert [s.recording_id for s in RrdReader(tmp_path / out).recordings()] == [
        read_rrd(write_cell_recording(cell, out=tmp_path / "ref.rrd"))[0].recording_id
    ]
    assert files_under(run_copy.parent) == before
    assert not (tmp_path / "reports" / "older").exists()


def test_view_opens_the_viewer_where_there_is_a_display(run_copy, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DISPLAY", ":0")
    opened = []
    monkeypatch.setattr(view, "spawn_viewer", opened.extend)
    cell = run_copy / "fetch-reach-far/her/seed_0"
    before = files_under(run_copy)
    # no goals.rrd in the cell: recorded outside the run, merged beside its report, opened
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--method", "her")
    assert result.exit_code == 0, result.output
    assert opened == [Path("reports") / RUN_ID / "view.rrd"]
    assert (tmp_path / opened[0]).is_file() and files_under(run_copy) == before
    # a current goals.rrd (training writes one): opened as it is with the layout beside the
    # report, nothing merged
    write_cell_recording(cell)
    (tmp_path / opened[0]).unlink()
    opened.clear()
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--method", "her")
    assert result.exit_code == 0, result.output
    layout = Path("reports") / RUN_ID / "blueprint.rbl"
    assert opened == [cell / "goals.rrd", layout]
    assert len(RrdReader(tmp_path / layout).blueprints()) == 1
    assert not (tmp_path / "reports" / RUN_ID / "view.rrd").exists()


def test_view_rebuilds_a_stale_recording_outside_the_cell(run_copy, tmp_path):
    cell = run_copy / "fetch-reach-far/her/seed_0"
    scratch = tmp_path / "scratch"
    first = view.ensure_recording(cell, None, scratch)  # none yet: built in scratch
    assert first.parent == scratch and not (cell / "goals.rrd").exists()
    own = write_cell_recording(cell)  # as training writes it
    assert view.ensure_recording(cell, None, scratch) == own  # current: used as it is
    later = time.time() + 5
    os.utime(cell / "metrics.csv", (later, later))  # a new epoch was written
    before = files_under(cell)
    rebuilt = view.ensure_recording(cell, None, scratch)
    assert rebuilt.parent == scratch and rebuilt != first
    assert files_under(cell) == before
    assert read_rrd(rebuilt)[0].recording_id == read_rrd(own)[0].recording_id


def test_view_never_writes_inside_the_run_folder(run_copy, tmp_path, no_display, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where view records stale cells
    # one cell with a current goals.rrd, one whose goals.rrd is stale, the others without one
    hand = run_copy / "hand-egg-spin-z-easy/pgg/seed_0"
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
    result = invoke("view", RUN_ID, "--runs-dir", run_copy.parent, "--save", run_copy / "view.rrd")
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


@pytest.mark.parametrize(
    "name, edit, expected",
    [
        ("run.json", lambda t: "[]", "run.json is corrupt: not a JSON object"),
        ("run.json", lambda t: "{}", "run.json is corrupt: no 'cells' list"),
        ("run.json", lambda t: "not json", "run.json is corrupt: Expecting value"),
        (
            "run.json",
            _cell_2(lambda cell: cell.pop("folder")),
            "run.json is corrupt: cell 2 lacks 'folder'",
        ),
        (
            "run.json",
            _cell_2(lambda cell: cell.update(folder="../elsewhere")),
            "run.json is corrupt: cell 2 has a folder outside the run (../elsewhere)",
        ),
        (
            "fetch-reach-far/her/seed_0/config.json",
            lambda t: t[:20],
            "fetch-reach-far/her/seed_0/config.json is corrupt: ",
        ),
        (
            "fetch-reach-far/her/seed_0/config.json",
            lambda t: "[]",
            "fetch-reach-far/her/seed_0/config.json is corrupt: not a JSON object",
        ),
        (
            "fetch-reach-far/her/seed_0/metrics.csv",
            lambda t: t[:-4],
            "fetch-reach-far/her/seed_0/metrics.csv is corrupt: its last line is cut short",
        ),
        (
            "fetch-reach-far/her/seed_0/metrics.csv",
            lambda t: (
                "\n".join(t.splitlines()[:-1] + [t.splitlines()[-1].rsplit(",", 2)[0]]) + "\n"
            ),
            "fetch-reach-far/her/seed_0/metrics.csv is corrupt: line 3 has ",
        ),
        (
            "fetch-reach-far/her/seed_0/cycles.csv",
            lambda t: t.replace("\n1,", "\nx,", 1),
            "fetch-reach-far/her/seed_0/cycles.csv is corrupt: a value in column 'epoch' is not a "
            "number (line 2: 'x')",
        ),
        (
            "fetch-reach-far/her/seed_0/eval_paths.csv",
            lambda t: t.replace("epoch,t,", "epoch,step,"),
            "fetch-reach-far/her/seed_0/eval_paths.csv is corrupt: no column 't'",
        ),
    ],
)
def test_view_of_a_corrupt_run_is_one_line_exit_2_and_writes_nothing(
    run_copy, tmp_path, no_display, name, edit, expected
):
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


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["missing"],
            f"no run 'missing' (neither a run id in {{runs}} nor a directory); valid runs "
            f"in {{runs}}: {RUN_ID}",
        ),
        (
            [RUN_ID, "--method", "sac"],
            "unknown method 'sac'; valid methods: ddpg, her, pgg, pgg-noher",
        ),
        (
            [RUN_ID, "--method", "pgg-noher"],
            f"no cell of run '{RUN_ID}' has --method pgg-noher; valid: her, pgg",
        ),
        (
            [RUN_ID, "--task", "hand-egg-spin-z-hard"],
            f"no cell of run '{RUN_ID}' has --task hand-egg-spin-z-hard; valid: fetch-reach-far, "
            "hand-egg-spin-z-easy",
        ),
        (
            [RUN_ID, "--task", "hand-egg-spin-z-easy", "--method", "her"],
            f"no cell of run '{RUN_ID}' has --method her; valid: pgg",
        ),
        ([RUN_ID, "--seed", "3"], f"no cell of run '{RUN_ID}' has --seed 3; valid: 0"),
        ([RUN_ID, "--save", "out.txt"], "--save must name a .rrd file"),
    ],
)
def test_view_bad_input_is_one_line_exit_2_and_writes_nothing(run_copy, no_display, args, expected):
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
