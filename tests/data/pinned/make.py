"""Write the pinned cells for this kind of machine into tests/data/pinned/<machine>/ (see
README.md here): python tests/data/pinned/make.py. Refuses to overwrite a set that exists."""

import dataclasses
import sys
import tempfile
from pathlib import Path

import torch

from pggbench.rundir import cpu_name
from pggbench.task import load_task
from pggbench.train import resolve_config, train_cell

HERE = Path(__file__).resolve().parent
CELLS = [("fetch-reach-far", "pgg"), ("fetch-reach-far", "her"),
         ("hand-egg-spin-z-easy", "pgg"), ("hand-egg-spin-z-easy", "ddpg")]
FILES = ("metrics.csv", "cycles.csv", "eval_episodes.csv")


def machine() -> str:
    """The kind of machine a set belongs to: the CPU's vendor and the kernels torch chose."""
    return f"{cpu_name().split()[0]}-{torch.backends.cpu.get_cpu_capability()}"


def small_config(task):
    return dataclasses.replace(resolve_config(task, "quick"), epochs=2, cycles=2, batches=5,
                               test_rollouts=2)


def main() -> int:
    out = HERE / machine()
    if out.exists():
        print(f"{out} exists: a set is made once per kind of machine; remove it to remake it")
        return 2
    for task_name, method in CELLS:
        task = load_task(task_name)
        with tempfile.TemporaryDirectory() as scratch:
            train_cell(task, method, 0, small_config(task), Path(scratch),
                       keep_checkpoint=False)
            (out / task_name / method).mkdir(parents=True)
            for name in FILES:
                (out / task_name / method / name).write_bytes((Path(scratch) / name).read_bytes())
    print(f"wrote {out} ({cpu_name()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
