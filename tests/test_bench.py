"""`pggbench bench` on the cheap task: the figures it writes and how they relate."""

import json

from pytest import approx

from helpers import error_line, invoke


def test_bench_writes_consistent_figures(tmp_path):
    out = tmp_path / "bench.json"
    result = invoke("bench", "--task", "fetch-reach-far", "--preset", "quick", "--repeats", "2",
                    "--no-parallel", "--no-memory", "--out", out)
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert (figures["task"], figures["preset"], figures["repeats"]) == ("fetch-reach-far", "quick", 2)
    assert figures["config"]["hidden"] == [64, 64]  # the task file's networks
    # quick preset: 40 updates per 2 episodes of 50 steps
    assert figures["updates_per_env_step"] == 40 / (2 * 50)
    physics = figures["physics_bound_steps_per_s"]
    assert figures["env_path_vs_physics"] == approx(figures["env_path_steps_per_s"] / physics)
    assert figures["collection_vs_physics"] == approx(figures["collection_steps_per_s"] / physics)
    assert figures["updates_per_s"] * figures["update_ms"] == approx(1e3)
    assert figures["update_vs_target_6ms"] == approx(6.0 / figures["update_ms"])
    parts = 1 / (1 / figures["collection_steps_per_s"]
                 + figures["update_ms"] / 1e3 * figures["updates_per_env_step"])
    assert figures["training_vs_parts"] == approx(figures["training_steps_per_s"] / parts)
    # figures only, never compared with each other by speed: timings are not for tests
    assert figures["training_steps_per_s"] > 0 and figures["collection_steps_per_s"] > 0
    assert "two_cells_vs_one" not in figures and "full_buffer_rss_mb" not in figures
    assert "learner update" in result.output and str(out) in result.output


def test_bench_refuses_bad_input_in_one_line(tmp_path):
    result = invoke("bench", "--precision", "fp16", "--out", tmp_path / "x.json")
    assert result.exit_code == 2
    assert error_line(result) == "error: unknown precision 'fp16'; valid: fp32, bf16"
    assert not (tmp_path / "x.json").exists()
