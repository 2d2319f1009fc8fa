"""What a cell sends to the driver through Ray each epoch in --ray-files copy mode.

Trains one cell here and, after it starts and after each epoch, takes its folder's changes the
way a cell's Ray task does (pggbench.ray_backend.FolderChanges), printing the bytes: whole
files (replay chunk, checkpoint, config, recording) and appended ones (CSVs, log).

    python benchmarks/ray_copy_bytes.py [--task fetch-reach-far] [--preset quick] [--epochs 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

from pggbench.ray_backend import FolderChanges, item_bytes
from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="fetch-reach-far")
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--epochs", type=int, default=20)
    args = parser.parse_args()
    task = load_task(args.task)
    config = dataclasses.replace(resolve_config(task, args.preset), epochs=args.epochs)
    with tempfile.TemporaryDirectory() as scratch:
        cell_dir = Path(scratch) / "cell"
        cell_dir.mkdir()
        changes = FolderChanges(cell_dir)
        total = as_whole = 0

        def on_epoch(row: dict) -> None:
            nonlocal total, as_whole
            item = changes.take()
            whole = sum(len(data) for data in item["files"].values())
            appended = item_bytes(item) - whole
            total += whole + appended
            # what sending the grown files whole would have cost
            as_whole += whole + sum(
                offset + len(tail) for offset, tail in item["appended"].values()
            )
            print(
                f"epoch {row['epoch']:3d}: {whole / 1e6:6.3f} MB whole "
                f"({', '.join(sorted(item['files']))}), {appended / 1e3:7.1f} kB appended"
            )

        train_cell(task, "pgg", 0, config, cell_dir, on_epoch)
        print(
            f"{args.epochs} epochs of {task.name} {args.preset}: {total / 1e6:.2f} MB in all; "
            f"{as_whole / 1e6:.2f} MB with the grown files sent whole"
        )


if __name__ == "__main__":
    main()
