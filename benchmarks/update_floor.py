"""How far the learner update is from its matmuls: the floor under issue 18's update targets.

Records every matrix product of one DDPG update (mm, bmm, baddbmm, addmm, as aten runs them,
bias broadcasts included) for the paper preset's networks, unbatched or as a seed batch, then
times, round-robin and with one torch thread:
  update    the whole update (bench.update_meter's figure);
  matmuls   the same products replayed back to back on tensors of the same shapes, strides and
            dtypes: what the update would cost if everything else were free (also each dtype's
            products replayed apart: the bf16 ones and the fp32 ones (in bf16 only the
            critic's last layer); apart, each runs with warmer caches, so the two need not
            add up);
  adam      the two fused Adam steps alone (the critic's and the actor's);
and prints each as milliseconds a seed, with what is left (the elementwise passes, casts, the
normalisers and Python) and the products' speed in GFLOP/s. An update cannot be faster than
matmuls + adam in this arithmetic (networks.MLP says which layers run in bf16; Adam in fp32).

    python benchmarks/update_floor.py [--precision bf16] [--seeds 5] [--repeats 5] [--json F]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from contextlib import ExitStack
from typing import Callable

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from pggbench.bench import learner_on_a_random_batch, update_meter
from pggbench.task import load_task
from pggbench.train import resolve_config

PRODUCTS = {torch.ops.aten.mm.default, torch.ops.aten.mm.out, torch.ops.aten.bmm.default,
            torch.ops.aten.bmm.out, torch.ops.aten.baddbmm.default, torch.ops.aten.addmm.default}


class _Recorder(TorchDispatchMode):
    """Keeps (op, args, kwargs) of every matrix product aten runs under it."""

    def __init__(self):
        super().__init__()
        self.calls: list = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in PRODUCTS:
            self.calls.append((func, args, kwargs))
        elif "mm" in func.__name__ or "mv" in func.__name__ or "linear" in func.__name__:
            raise RuntimeError(f"a product this script does not count: {func}")
        return func(*args, **kwargs)


def _like(value):
    """A tensor of value's shape, strides and dtype over its own storage of random contents
    (an expanded view stays expanded: its storage is as small as value's)."""
    if not isinstance(value, torch.Tensor):
        return value
    span = 1 + sum((size - 1) * stride for size, stride in zip(value.shape, value.stride()))
    storage = torch.randn(span).to(value.dtype)
    return storage.as_strided(value.shape, value.stride())


def _flops(func, args) -> int:
    """2 * m * n * k of one product (times the batch for bmm / baddbmm)."""
    a, b = (args[0], args[1]) if func in (torch.ops.aten.mm.default, torch.ops.aten.mm.out,
                                           torch.ops.aten.bmm.default,
                                           torch.ops.aten.bmm.out) else (args[1], args[2])
    batch = a.shape[0] if a.dim() == 3 else 1
    return 2 * batch * a.shape[-2] * a.shape[-1] * b.shape[-1]


def meters(task, config, stack: ExitStack, seeds: int | None, updates: int = 20):
    """Three timers for one learner (seconds a seed): update, its matmuls replayed, its Adam."""
    update = update_meter(task, config, stack, updates=updates, seeds=seeds)
    learner, batches, count = learner_on_a_random_batch(task, config, seeds)
    learner.update(batches)
    recorder = _Recorder()
    with recorder:
        learner.update(batches)
    calls = [(func, [_like(a) for a in args], {k: _like(v) for k, v in kwargs.items()})
             for func, args, kwargs in recorder.calls]
    flops = sum(_flops(func, args) for func, args, _ in calls)

    def replay(chosen) -> Callable[[], float]:
        def measure() -> float:
            start = time.perf_counter()
            for _ in range(updates):
                for func, args, kwargs in chosen:
                    func(*args, **kwargs)
            return (time.perf_counter() - start) / updates / count
        return measure

    in_bf16 = [call for call in calls if call[1][-1].dtype == torch.bfloat16]
    in_fp32 = [call for call in calls if call[1][-1].dtype == torch.float32]

    def adam() -> float:
        start = time.perf_counter()
        for _ in range(updates):
            learner.critic_optimizer.step()
            learner.actor_optimizer.step()
        return (time.perf_counter() - start) / updates / count

    timers = {"update": update, "matmuls": replay(calls), "matmuls_bf16": replay(in_bf16),
              "matmuls_fp32": replay(in_fp32), "adam": adam}
    return timers, len(calls), flops / count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="hand-egg-rotate-easy")
    parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[5],
                        help="seed-batch sizes; 1 is the unbatched learner. Each size's "
                        "tensors stay in the process, so sizes measured together slow each "
                        "other down: measure one size a run for figures to quote")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    task = load_task(args.task)
    config = resolve_config(task, "paper", {"precision": args.precision})
    torch.set_num_threads(config.torch_threads)
    results = {}
    with ExitStack() as stack:
        timers, shapes = {}, {}
        for n in args.seeds:
            timers[n], calls, flops = meters(task, config, stack, None if n == 1 else n)
            shapes[n] = (calls, flops)
        samples = {n: {name: [] for name in timers[n]} for n in args.seeds}
        for _ in range(args.repeats):  # round-robin: a slow spell touches every figure
            for n in args.seeds:
                for name, timer in timers[n].items():
                    samples[n][name].append(timer())
    for n in args.seeds:
        med = {name: statistics.median(values) * 1e3 for name, values in samples[n].items()}
        calls, flops = shapes[n]
        rest = med["update"] - med["matmuls"] - med["adam"]
        results[n] = {**{f"{k}_ms": v for k, v in med.items()}, "rest_ms": rest,
                      "floor_ms": med["matmuls"] + med["adam"], "products": calls,
                      "matmul_gflops": flops / (med["matmuls"] * 1e-3) / 1e9}
        print(f"{args.precision}, {'unbatched' if n == 1 else f'{n} seeds batched'} "
              f"(a seed's share, medians of {args.repeats}): update {med['update']:.2f} ms = "
              f"matmuls {med['matmuls']:.2f} ({calls} products, "
              f"{results[n]['matmul_gflops']:.0f} GFLOP/s over both dtypes) + Adam "
              f"{med['adam']:.2f} + the rest {rest:.2f}; floor (matmuls + Adam) "
              f"{results[n]['floor_ms']:.2f} ms. Replayed apart: the bf16 products "
              f"{med['matmuls_bf16']:.2f} ms, the fp32 ones {med['matmuls_fp32']:.2f}")
    if args.json:
        with open(args.json, "w") as out:
            json.dump({"task": args.task, "precision": args.precision,
                       "repeats": args.repeats, "figures": results}, out, indent=2)


if __name__ == "__main__":
    main()
