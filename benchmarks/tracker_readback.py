"""Read an exported run back with the trackers' own readers and compare it with metrics.csv.

    python benchmarks/tracker_readback.py RUN_DIR --mlflow sqlite:///mlflow.db --tensorboard TB_DIR

For every cell of the run and every metrics.csv column: MLflow's metric history (MlflowClient)
and TensorBoard's scalars (its EventAccumulator, float32) must hold the file's values at
step = env_steps, nothing more. Prints one line per tracker; exits 1 on the first mismatch.
CI runs it on the gate's run (.ci/run).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

EXPERIMENT = "pggbench"  # export's default experiment


def expected(metrics: pd.DataFrame, column: str) -> list[tuple[int, float]]:
    return [
        (int(step), float(value))
        for step, value in zip(metrics["env_steps"], metrics[column])
        if not math.isnan(value)
    ]


def cells(run_dir: Path) -> list[tuple[str, pd.DataFrame]]:
    record = json.loads((run_dir / "run.json").read_text())
    return [
        (c["folder"], pd.read_csv(run_dir / c["folder"] / "metrics.csv"))
        for c in record["cells"]
        if (run_dir / c["folder"] / "metrics.csv").is_file()
    ]


def check_mlflow(run_dir: Path, uri: str) -> int:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name(EXPERIMENT)
    runs = client.search_runs(
        [experiment.experiment_id], f"tags.pggbench_run_id = '{run_dir.name}'"
    )
    by_cell = {r.data.tags["pggbench_cell"]: r for r in runs if "pggbench_cell" in r.data.tags}
    points = 0
    for folder, metrics in cells(run_dir):
        for column in metrics.columns:
            history = sorted(
                client.get_metric_history(by_cell[folder].info.run_id, column), key=lambda m: m.step
            )
            got = [(m.step, m.value) for m in history]
            if got != expected(metrics, column):
                sys.exit(f"mlflow: {folder} {column}: {got[:3]}... != metrics.csv")
            points += len(got)
    return points


def check_tensorboard(run_dir: Path, tb_dir: Path) -> int:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    points = 0
    for folder, metrics in cells(run_dir):
        events = EventAccumulator(str(tb_dir / run_dir.name / folder), size_guidance={"scalars": 0})
        events.Reload()
        for column in metrics.columns:
            want = [(s, float(np.float32(v))) for s, v in expected(metrics, column)]
            got = [(e.step, e.value) for e in events.Scalars(column)] if want else []
            if got != want:
                sys.exit(f"tensorboard: {folder} {column}: {got[:3]}... != metrics.csv")
            points += len(got)
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--mlflow", help="tracking URI the run was exported to")
    parser.add_argument("--tensorboard", type=Path, help="folder the run was exported to")
    args = parser.parse_args()
    n = len(cells(args.run_dir))
    if args.mlflow:
        print(
            f"mlflow: {check_mlflow(args.run_dir, args.mlflow)} points of {n} cells equal "
            "metrics.csv"
        )
    if args.tensorboard:
        print(
            f"tensorboard: {check_tensorboard(args.run_dir, args.tensorboard)} points of {n} "
            "cells equal metrics.csv (float32)"
        )


if __name__ == "__main__":
    main()
