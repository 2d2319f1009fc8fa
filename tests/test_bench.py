"""`pggbench bench` on the cheap task: the figures it writes and how they relate."""

import json
import re
import tomllib
from pathlib import Path

import pytest
import torch
from helpers import error_line, invoke
from pytest import approx

TASKS = Path(__file__).resolve().parent.parent / "tasks"


@pytest.mark.slow
def test_bench_writes_consistent_figures(tmp_path):
    out = tmp_path / "bench.json"
    result = invoke(
        "bench",
        "--task",
        "fetch-reach-far",
        "--preset",
        "quick",
        "--repeats",
        "2",
        "--no-parallel",
        "--no-memory",
        "--seed-batch",
        "2",
        "--out",
        out,
    )
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert (figures["task"], figures["preset"], figures["repeats"]) == (
        "fetch-reach-far",
        "quick",
        2,
    )
    # the budget as the task file writes it, read here without pggbench
    spec = tomllib.loads((TASKS / "fetch-reach-far.toml").read_text())
    quick = spec["presets"]["quick"]
    assert figures["config"]["hidden"] == spec["learner"]["hidden"]
    assert figures["updates_per_env_step"] == quick["batches"] / (
        quick["rollouts"] * spec["env"]["episode_length"]
    )
    # the machine they were measured on, as /proc/cpuinfo names it (the file and the table)
    with open("/proc/cpuinfo") as info:
        fields = dict(
            (k.strip(), v.strip()) for k, v in (line.split(":", 1) for line in info if ":" in line)
        )
    if "vendor_id" in fields:  # x86: elsewhere cpu_name falls back to what platform says
        vendor, model = fields["vendor_id"], fields["model name"]
        assert figures["cpu"] == f"{vendor} {model}" and f"{vendor} {model}" in result.output
        generation = f"family {fields['cpu family']}, model {fields['model']}"
        assert figures["cpu_generation"] == generation and generation in result.output
    assert figures["config"]["device"] == "cpu" and figures["gpu"] is None  # --device's default
    # the precisions this CPU computes natively: bf16 needs avx512_bf16 or amx_bf16
    flags = set(fields.get("flags", "").split())
    native = ["fp32"] + (["bf16"] if flags & {"avx512_bf16", "amx_bf16"} else [])
    assert figures["cpu_native_precisions"] == (native if "flags" in fields else None)
    row = re.search(r"precisions this CPU runs natively\s*│\s*([^│]*?)\s*│", result.output)
    assert row and row.group(1).startswith(", ".join(native)), result.output
    assert ("bf16 emulated" in row.group(1)) == ("bf16" not in native)
    # the terminal table shows the file's figures
    printed = re.search(r"learner update .*?([0-9.]+) ms \(([0-9,]+)/s\)", result.output)
    assert printed, result.output
    assert float(printed.group(1)) == approx(figures["update_ms"], abs=0.005)
    assert float(printed.group(2).replace(",", "")) == approx(figures["updates_per_s"], abs=0.5)
    training = re.search(r"training, end to end .*?([0-9,]+) steps/s", result.output)
    assert float(training.group(1).replace(",", "")) == approx(
        figures["training_steps_per_s"], abs=0.5
    )
    # Figure 3: the authors' 2 egg tasks x 3 methods x 5 seeds at their budget, from this run's
    # own rates: 2,800,000 training steps a cell at the end-to-end rate, plus the measured
    # evaluation each epoch and once before training; the cells one per core, whole, with no
    # measured scaling (--no-parallel) nothing taken off; the floor: the training steps at the
    # physics bound
    hand = tomllib.loads((TASKS / "hand-egg-rotate-fixed-easy.toml").read_text())
    paper, T = hand["presets"]["authors"], hand["env"]["episode_length"]
    cells, at_once = 2 * 3 * 5, figures["cpus"]
    rounds = -(-cells // at_once)
    steps_per_epoch = paper["cycles"] * paper["rollouts"] * T
    epoch_s = steps_per_epoch / figures["training_steps_per_s"] + figures["evaluation_s"]
    estimate = figures["figure3"]
    assert (estimate["cells"], estimate["cells_at_once"]) == (cells, at_once)
    assert estimate["estimate_s"] == approx(
        rounds * (paper["epochs"] * epoch_s + figures["evaluation_s"])
    )
    assert estimate["physics_floor_s"] == approx(
        rounds * paper["epochs"] * steps_per_epoch / figures["physics_bound_steps_per_s"]
    )
    # measured on the cheap task, and the table says so beside the figure it prints
    assert not estimate["rate_is_figure3s"]
    printed = re.search(r"Figure 3 at the paper's[^\n]*?([0-9,.]+) h ", result.output)
    assert printed, result.output
    assert float(printed.group(1).replace(",", "")) == approx(
        estimate["estimate_s"] / 3600, abs=0.05
    )
    assert "NOT" in result.output
    # seed batching: two cells in one process make twice one cell's steps; the share is the
    # process's steps times a seed's update
    assert figures["seed_batch"] == 2
    assert figures["seed_batch_process_steps_per_s"] == approx(
        2 * figures["seed_batch_training_steps_per_s"]
    )
    assert figures["seed_batch_learner_share"] == approx(
        figures["seed_batch_process_steps_per_s"]
        * figures["seed_batch_update_ms"]
        / 1e3
        * figures["updates_per_env_step"]
    )
    printed = re.search(r"seed-batched training, 2 cells.*?([0-9,]+) steps/s", result.output)
    assert float(printed.group(1).replace(",", "")) == approx(
        figures["seed_batch_process_steps_per_s"], abs=0.5
    )
    assert "figure3_seed_batched" not in figures  # only for a batch of Figure 3's 5 seeds
    # figures only, never compared with each other by speed: timings are not for tests
    assert figures["training_steps_per_s"] > 0 and figures["collection_steps_per_s"] > 0
    assert "two_cells_vs_one" not in figures and "full_buffer_rss_mb" not in figures
    assert "learner update" in result.output and str(out) in result.output


def test_bench_refuses_bad_input_in_one_line(tmp_path):
    result = invoke("bench", "--precision", "fp16", "--out", tmp_path / "x.json")
    assert result.exit_code == 2
    assert error_line(result) == "error: unknown precision 'fp16'; valid: fp32, bf16"
    assert not (tmp_path / "x.json").exists()
    result = invoke("bench", "--seed-batch", "1", "--out", tmp_path / "x.json")
    assert result.exit_code == 2
    assert error_line(result) == "error: --seed-batch must be at least 2 (got 1)"
    assert not (tmp_path / "x.json").exists()
    result = invoke("bench", "--device", "tpu", "--out", tmp_path / "x.json")
    assert result.exit_code == 2
    assert error_line(result) == "error: unknown device 'tpu'; valid devices: cpu, cuda, cuda:N"
    assert not (tmp_path / "x.json").exists()
    if not torch.cuda.is_available():
        result = invoke("bench", "--device", "cuda", "--out", tmp_path / "x.json")
        assert result.exit_code == 2
        assert error_line(result) == (
            "error: --device cuda asked for, but torch sees no CUDA device; use --device cpu"
        )
        assert not (tmp_path / "x.json").exists()


def test_figure3_estimate_takes_the_measured_scaling_and_whole_cells():
    from pggbench.bench import figure3_estimate, figure3_rows

    measured = {
        "task": "hand-egg-rotate-fixed-easy",
        "preset": "authors",
        "training_steps_per_s": 250.0,
        "evaluation_s": 0.5,
        "physics_bound_steps_per_s": 1500.0,
        "two_cells_vs_one": 1.6,
    }
    estimate = figure3_estimate(measured, cells_at_once=4)
    # 30 cells on 4 slots: 8 rounds; a cell 14 x (200,000 / 250 + 0.5) s plus the evaluation
    # before training, each at 1.6 / 2 speed
    assert estimate["estimate_s"] == approx(8 * (14 * (200_000 / 250 + 0.5) + 0.5) / 0.8)
    assert estimate["physics_floor_s"] == approx(8 * 2_800_000 / 1500)
    assert estimate["rate_is_figure3s"] and estimate["per_cell_scaling_measured"]
    assert estimate["budgets"]["hand-egg-rotate-fixed-hard"]["env_steps_per_cell"] == 2_800_000
    (_, value, against), _ = figure3_rows(estimate)
    assert value == "31.1 h" and "NOT" not in against and "0.80x" in against
    # seed-batched: the 6 (task, method) pairs' 5 seeds, one process each, on 4 slots: 2
    # rounds; an epoch is 200,000 steps at each cell's batched rate, then 5 evaluations
    batched = figure3_estimate(
        {**measured, "seed_batch_training_steps_per_s": 100.0}, cells_at_once=4, seed_batched=True
    )
    assert batched["estimate_s"] == approx(2 * (14 * (200_000 / 100 + 5 * 0.5) + 5 * 0.5) / 0.8)
    assert batched["physics_floor_s"] == estimate["physics_floor_s"]
    assert batched["per_cell_scaling_of"] == "two_cells_vs_one"
    # with two seed-batch processes measured, their own scaling slows each process
    both = figure3_estimate(
        {**measured, "seed_batch_training_steps_per_s": 100.0, "seed_batch_two_vs_one": 1.5},
        cells_at_once=4,
        seed_batched=True,
    )
    assert both["estimate_s"] == approx(2 * (14 * (200_000 / 100 + 5 * 0.5) + 5 * 0.5) / 0.75)
    assert both["per_cell_scaling_of"] == "seed_batch_two_vs_one"
