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
  fixed     the same update with 8-unit layers at batch size 8, where the arithmetic is next to
            nothing: what an update costs whatever its size (Python, torch's dispatch, each
            oneDNN call's own work, allocations);
and prints each as milliseconds a seed, with what is left (the elementwise passes, casts, the
normalisers and Python) and the products' speed in GFLOP/s. An update cannot be faster than
matmuls + adam in this arithmetic (networks.MLP says which layers run in bf16; Adam in fp32).

With --breakdown it then says where the two parts go:
  oneDNN    the bf16 products replayed with oneDNN's verbose log on: the time oneDNN itself
            reports executing them, against the replay's time through torch, the two taken in
            turn. The difference is torch's side of each call (allocations, oneDNN's memory
            descriptors, attributes and scratchpad; for addmm and baddbmm a bias broadcast
            copied into the output first), which every such call pays. fp32 products run in
            MKL and are not in it;
  by op     the update timed op by op under a dispatch mode: each aten call's own time (its
            kernel and the dispatcher below Python), summed by op, and how many calls an
            update makes. The mode slows each call a little; its sum is printed beside the
            update's time without it, and the same ops' time with 8-unit layers: what they
            take more at full size is their passes over the data.
  so        the update as fixed cost + oneDNN's execution of its bf16 products + that growth
            of the other ops: the part no change above torch removes is the last two and
            whatever of the fixed cost the update's calls need.

    python benchmarks/update_floor.py [--precision bf16] [--seeds 5] [--repeats 5]
                                      [--breakdown] [--json F]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from contextlib import ExitStack

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from pggbench.bench import learner_on_a_random_batch, update_meter
from pggbench.task import load_task
from pggbench.train import resolve_config

PRODUCTS = {
    torch.ops.aten.mm.default,
    torch.ops.aten.mm.out,
    torch.ops.aten.bmm.default,
    torch.ops.aten.bmm.out,
    torch.ops.aten.baddbmm.default,
    torch.ops.aten.addmm.default,
}


class _Recorder(TorchDispatchMode):
    """Keeps (op, args, kwargs) of every matrix product aten runs under it."""

    def __init__(self):
        super().__init__()
        self.calls: list = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in PRODUCTS:
            self.calls.append((func, args, kwargs))
        elif any(name in func.__name__ for name in ("mm", "mv", "linear")):
            raise RuntimeError(f"a product this script does not count: {func}")
        return func(*args, **kwargs)


class _OpTimer(TorchDispatchMode):
    """Seconds spent in each aten op called under it, and its number of calls."""

    def __init__(self):
        super().__init__()
        self.seconds: defaultdict = defaultdict(float)
        self.calls: Counter = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        start = time.perf_counter()
        out = func(*args, **(kwargs or {}))
        self.seconds[func] += time.perf_counter() - start
        self.calls[func] += 1
        return out


def _onednn_exec_seconds(calls: list, times: int) -> tuple[float, int]:
    """Seconds oneDNN reports executing `calls` (replayed `times` times), and how many
    executions it reported, read from its verbose log (written to the process's stdout by
    the C++ library, so fd 1 is pointed at a temporary file meanwhile)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as log:
        os.dup2(log.fileno(), 1)
        try:
            with torch.backends.mkldnn.verbose(torch.backends.mkldnn.VERBOSE_ON):
                for _ in range(times):
                    for func, args, kwargs in calls:
                        func(*args, **kwargs)
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        log.seek(0)
        lines = [
            line
            for line in log.read().decode().splitlines()
            if line.startswith("onednn_verbose") and ",exec," in line
        ]
    return sum(float(line.rsplit(",", 1)[1]) for line in lines) * 1e-3, len(lines)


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
    a, b = (
        (args[0], args[1])
        if func
        in (
            torch.ops.aten.mm.default,
            torch.ops.aten.mm.out,
            torch.ops.aten.bmm.default,
            torch.ops.aten.bmm.out,
        )
        else (args[1], args[2])
    )
    batch = a.shape[0] if a.dim() == 3 else 1
    return 2 * batch * a.shape[-2] * a.shape[-1] * b.shape[-1]


def meters(task, config, stack: ExitStack, seeds: int | None, updates: int = 20):
    """The timers of one learner (seconds a seed; the module's docstring)."""
    update = update_meter(task, config, stack, updates=updates, seeds=seeds)
    tiny = dataclasses.replace(config, hidden=[8] * len(config.hidden), batch_size=8)
    fixed = update_meter(task, tiny, stack, updates=updates, seeds=seeds)
    tiny_learner, tiny_batches, _ = learner_on_a_random_batch(task, tiny, seeds)
    learner, batches, count = learner_on_a_random_batch(task, config, seeds)
    learner.update(batches)
    recorder = _Recorder()
    with recorder:
        learner.update(batches)
    calls = [
        (func, [_like(a) for a in args], {k: _like(v) for k, v in kwargs.items()})
        for func, args, kwargs in recorder.calls
    ]
    flops = sum(_flops(func, args) for func, args, _ in calls)

    def replay(chosen) -> Callable[[], float]:
        def measure() -> float:
            start = time.perf_counter()
            for _ in range(updates):
                for func, args, kwargs in chosen:
                    func(*args, **kwargs)
            return (time.perf_counter() - start) / updates / count

        return measure

    def dtype(call) -> torch.dtype:  # of the product's operands
        return next(a for a in call[1] if isinstance(a, torch.Tensor)).dtype

    in_bf16 = [call for call in calls if dtype(call) == torch.bfloat16]
    in_fp32 = [call for call in calls if dtype(call) == torch.float32]

    def adam() -> float:
        start = time.perf_counter()
        for _ in range(updates):
            learner.critic_optimizer.step()
            learner.actor_optimizer.step()
        return (time.perf_counter() - start) / updates / count

    timers = {
        "update": update,
        "matmuls": replay(calls),
        "matmuls_bf16": replay(in_bf16),
        "matmuls_fp32": replay(in_fp32),
        "adam": adam,
        "fixed": fixed,
    }

    def breakdown(rounds: int = 5) -> dict:
        """Where the products' and the rest's time goes (the module's docstring), a seed. The
        bf16 products' time through torch and oneDNN's own time for them are taken in turn,
        `rounds` times, so that both come from the same minutes."""
        through_torch, executing, executions = [], [], 0
        for _ in range(rounds):
            through_torch.append(replay(in_bf16)())
            seconds, executions = _onednn_exec_seconds(in_bf16, updates)
            executing.append(seconds / updates / count)
        per = updates * count

        def by_op(one, its_batches) -> tuple[dict, dict]:
            timer = _OpTimer()
            with timer:
                for _ in range(updates):
                    one.update(its_batches)
            return (
                {str(op): t / per * 1e3 for op, t in timer.seconds.items()},
                {str(op): n / updates for op, n in timer.calls.items()},
            )

        ops_ms, ops_calls = by_op(learner, batches)
        tiny_ms, _ = by_op(tiny_learner, tiny_batches)
        return {
            "bf16_products_ms": statistics.median(through_torch) * 1e3,
            "onednn_exec_ms": statistics.median(executing) * 1e3,
            "onednn_executions_per_update": executions / updates,
            "bf16_products_per_update": len(in_bf16),
            "seeds": count,
            "ops_ms": ops_ms,
            "ops_calls_per_update": ops_calls,
            "ops_ms_8_units": tiny_ms,
        }

    return timers, len(calls), flops / count, breakdown


def _print_breakdown(part: dict, med: dict) -> None:
    products = part["bf16_products_per_update"]
    names = {str(op) for op in PRODUCTS}
    ops, calls = part["ops_ms"], part["ops_calls_per_update"]
    rest = {op: ms for op, ms in ops.items() if op not in names}
    at_size = sum(rest.values())
    grown = at_size - sum(ms for op, ms in part["ops_ms_8_units"].items() if op not in names)
    if products:
        side = part["bf16_products_ms"] - part["onednn_exec_ms"]
        print(
            f"  the bf16 products, timed in turn: {part['bf16_products_ms']:.2f} ms through "
            f"torch, of which oneDNN's own execution {part['onednn_exec_ms']:.2f} ms; torch's "
            f"side {side:.2f} ms, {side * part['seeds'] / products * 1e3:.0f} us a call "
            f"({products} calls an update)"
        )
    print(
        f"  by op, under a dispatch mode ({sum(ops.values()):.2f} ms a seed, against "
        f"{med['update']:.2f} without it; {sum(calls.values()):.0f} aten calls an update): "
        f"products {sum(ops.values()) - at_size:.2f} ms; the rest {at_size:.2f} ms in "
        f"{sum(n for op, n in calls.items() if op not in names):.0f} calls, "
        f"{at_size - grown:.2f} of it as much with 8-unit layers, most:"
    )
    for op, ms in sorted(rest.items(), key=lambda item: -item[1])[:10]:
        print(f"    {ms:.3f} ms  {calls[op]:4.0f} calls  {op}")
    if products:
        total = med["fixed"] + part["onednn_exec_ms"] + grown
        print(
            f"  so: fixed cost {med['fixed']:.2f} + oneDNN's execution of the bf16 products "
            f"{part['onednn_exec_ms']:.2f} + what the other ops take more at full size "
            f"{grown:.2f} (Adam's kernel included) = {total:.2f} ms, against the update's "
            f"{med['update']:.2f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="hand-egg-spin-z-easy")
    parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[5],
        help="seed-batch sizes; 1 is the unbatched learner. Each size's "
        "tensors stay in the process, so sizes measured together slow each "
        "other down: measure one size a run for figures to quote",
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--breakdown",
        action="store_true",
        help="also say where the products' and the rest's time goes",
    )
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    task = load_task(args.task)
    config = resolve_config(task, "paper", {"precision": args.precision})
    torch.set_num_threads(config.torch_threads)
    results = {}
    with ExitStack() as stack:
        timers, shapes, breakdowns = {}, {}, {}
        for n in args.seeds:
            timers[n], calls, flops, breakdowns[n] = meters(
                task, config, stack, None if n == 1 else n
            )
            shapes[n] = (calls, flops)
        samples = {n: {name: [] for name in timers[n]} for n in args.seeds}
        for _ in range(args.repeats):  # round-robin: a slow spell touches every figure
            for n in args.seeds:
                for name, timer in timers[n].items():
                    samples[n][name].append(timer())
        parts = {n: breakdowns[n]() for n in args.seeds} if args.breakdown else {}
    for n in args.seeds:
        med = {name: statistics.median(values) * 1e3 for name, values in samples[n].items()}
        calls, flops = shapes[n]
        rest = med["update"] - med["matmuls"] - med["adam"]
        results[n] = {
            **{f"{k}_ms": v for k, v in med.items()},
            "rest_ms": rest,
            "floor_ms": med["matmuls"] + med["adam"],
            "products": calls,
            "matmul_gflops": flops / (med["matmuls"] * 1e-3) / 1e9,
        }
        print(
            f"{args.precision}, {'unbatched' if n == 1 else f'{n} seeds batched'} "
            f"(a seed's share, medians of {args.repeats}): update {med['update']:.2f} ms = "
            f"matmuls {med['matmuls']:.2f} ({calls} products, "
            f"{results[n]['matmul_gflops']:.0f} GFLOP/s over both dtypes) + Adam "
            f"{med['adam']:.2f} + the rest {rest:.2f}; floor (matmuls + Adam) "
            f"{results[n]['floor_ms']:.2f} ms. Replayed apart: the bf16 products "
            f"{med['matmuls_bf16']:.2f} ms, the fp32 ones {med['matmuls_fp32']:.2f}. "
            f"Fixed cost (8-unit layers, batch 8): {med['fixed']:.2f} ms"
        )
        if n in parts:
            results[n]["breakdown"] = parts[n]
            _print_breakdown(parts[n], med)
    if args.json:
        with open(args.json, "w") as out:
            json.dump(
                {
                    "task": args.task,
                    "precision": args.precision,
                    "repeats": args.repeats,
                    "figures": results,
                },
                out,
                indent=2,
            )


if __name__ == "__main__":
    main()
