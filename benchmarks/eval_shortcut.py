"""What simulating identical evaluation episodes once saves (pggbench.train.EVAL_SHORTCUT).

    .venv/bin/python benchmarks/eval_shortcut.py [--repeats 3] \
        [--tasks fetch-reach-far,hand-egg-spin-z-easy]

One epoch of fetch-reach-far (quick preset) and of hand-egg-spin-z-easy (paper preset: 50
cycles, 2,000 updates, 10 test episodes), each on a fresh seed-0 cell, with the shortcut off and
on, interleaved (the order alternates each repeat, so a slow spell of a shared machine touches
both). Prints the median wall time of the epoch and of its evaluation alone, and their ratios,
and the same in this process's CPU time, which other work on a shared machine disturbs less;
checks that both epochs wrote the same metrics row but for its clock.
"""

from __future__ import annotations

import argparse
import statistics
import time

from pggbench import train
from pggbench.task import load_task
from pggbench.train import Cell, resolve_config


def one_epoch(task, preset: str, shortcut: bool) -> tuple[list[float], dict]:
    """Wall and CPU seconds of the epoch and of one more evaluation after it, and the epoch's
    metrics row."""
    train.EVAL_SHORTCUT = shortcut
    cell = Cell(task, "her", 0, resolve_config(task, preset))
    try:
        wall, cpu = time.perf_counter(), time.process_time()
        row = cell.run_epoch()
        epoch = [time.perf_counter() - wall, time.process_time() - cpu]
        wall, cpu = time.perf_counter(), time.process_time()
        cell.evaluate()
        return epoch + [time.perf_counter() - wall, time.process_time() - cpu], row
    finally:
        cell.close()
        train.EVAL_SHORTCUT = True


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tasks", default="fetch-reach-far,hand-egg-spin-z-easy")
    args = parser.parse_args()
    presets = {"fetch-reach-far": "quick", "hand-egg-spin-z-easy": "paper"}
    for name in args.tasks.split(","):
        task, preset = load_task(name), presets[name]
        times: dict[bool, list[list[float]]] = {False: [], True: []}
        rows = {}
        for repeat in range(args.repeats):
            for shortcut in (False, True) if repeat % 2 == 0 else (True, False):
                figures, row = one_epoch(task, preset, shortcut)
                times[shortcut].append(figures)
                rows[shortcut] = {k: v for k, v in row.items() if k != "wall_time_s"}
                print(
                    f"  {name} {preset} repeat {repeat} shortcut {'on ' if shortcut else 'off'}: "
                    "epoch {:.2f} s (cpu {:.2f} s), evaluation {:.3f} s (cpu {:.3f} s)".format(
                        *figures
                    ),
                    flush=True,
                )
        assert rows[False] == rows[True], "the shortcut changed a number"
        off, on = (
            [statistics.median(t[i] for t in times[k]) for i in range(4)] for k in (False, True)
        )
        print(f"{name} {preset}, median of {args.repeats}, shortcut off -> on:")
        for i, what in enumerate(
            ("epoch, wall", "epoch, cpu", "evaluation, wall", "evaluation, cpu")
        ):
            print(
                f"  {what}: {off[i]:.3f} s -> {on[i]:.3f} s, on/off {on[i] / off[i]:.3f} "
                f"(saves {1 - on[i] / off[i]:.1%})",
                flush=True,
            )


if __name__ == "__main__":
    main()
