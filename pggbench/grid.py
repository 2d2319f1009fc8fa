"""A run: every (task, method, seed) cell of a grid, one after another, into one run directory."""

from __future__ import annotations

import dataclasses
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pggbench.rundir import cell_folder, claim_run_dir, new_run_record, now, write_json
from pggbench.task import Task
from pggbench.train import METHODS, Config, train_cell


@dataclass
class GridPlan:
    tasks: list[Task]
    methods: list[str]
    seeds: list[int]
    configs: dict[str, Config]  # per task name, resolved
    preset: str

    def cells(self) -> list[dict]:
        return [
            {"task": task.name, "method": method, "seed": seed, "status": "pending",
             "folder": cell_folder(task.name, method, seed)}
            for task in self.tasks for method in self.methods for seed in self.seeds
        ]


def run_grid(plan: GridPlan, runs_dir: Path, run_id: str | None = None,
             on_event: Callable[[str, dict, dict | None], None] | None = None) -> Path:
    """Train every cell of the plan into a new run directory; returns it.

    A cell that raises is marked failed (with its traceback) and the others go on. Ctrl-C marks
    the cell that was running as interrupted, saves run.json and re-raises.
    """
    run_dir = claim_run_dir(runs_dir, run_id)
    cells = plan.cells()
    record = new_run_record(run_dir.name, {
        "preset": plan.preset,
        "methods": plan.methods,
        "seeds": plan.seeds,
        "tasks": {name: dataclasses.asdict(c) for name, c in plan.configs.items()},
        "method_labels": {m: METHODS[m].label for m in plan.methods},
    }, cells)
    write_json(run_dir / "run.json", record)
    tasks = {t.name: t for t in plan.tasks}

    def emit(kind: str, cell: dict, row: dict | None = None) -> None:
        if on_event is not None:
            on_event(kind, cell, row)

    for cell in cells:
        cell.update(status="running", started=now())
        write_json(run_dir / "run.json", record)
        emit("start", cell)
        try:
            train_cell(tasks[cell["task"]], cell["method"], cell["seed"],
                       plan.configs[cell["task"]], run_dir / cell["folder"],
                       on_epoch=lambda row, cell=cell: emit("epoch", cell, row))
        except KeyboardInterrupt:
            cell.update(status="interrupted", finished=now())
            write_json(run_dir / "run.json", record)
            raise
        except Exception as err:  # noqa: BLE001 - a failed cell must not stop the grid
            cell.update(status="failed", finished=now(), error=f"{type(err).__name__}: {err}",
                        traceback=traceback.format_exc())
        else:
            cell.update(status="done", finished=now())
        write_json(run_dir / "run.json", record)
        emit("end", cell)
    return run_dir
