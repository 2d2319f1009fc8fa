"""The Ray backend against a real Ray head on loopback: same run directory as the local backend."""

import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from helpers import invoke

ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install 'pggbench[ray]'")
RAY = str(Path(sys.executable).with_name("ray"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head():
    port = free_port()
    subprocess.run([RAY, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                    "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"],
                   check=True, capture_output=True, timeout=120)
    yield f"127.0.0.1:{port}"
    ray.shutdown()
    subprocess.run([RAY, "stop", "--force"], capture_output=True, timeout=60)


def test_ray_backend_matches_the_local_backend(tmp_path, tiny_task, ray_head):
    task = tiny_task()
    common = ["--task", task, "--methods", "ddpg,pgg", "--seeds", 2, "--preset", "quick",
              "--runs-dir", tmp_path, "--quiet"]
    local = invoke("run", *common, "--run-id", "local", "--workers", 2)
    assert local.exit_code == 0, local.output
    remote = invoke("run", *common, "--run-id", "ray", "--backend", "ray", "--address", ray_head)
    assert remote.exit_code == 0, remote.output
    cells = sorted(p.relative_to(tmp_path / "local") for p in (tmp_path / "local").glob("*/*/seed_*"))
    assert len(cells) == 4
    for cell in cells:
        a = pd.read_csv(tmp_path / "local" / cell / "metrics.csv").drop(columns=["wall_time_s"])
        b = pd.read_csv(tmp_path / "ray" / cell / "metrics.csv").drop(columns=["wall_time_s"])
        pd.testing.assert_frame_equal(a, b)
        for name in ("cycles.csv", "eval_episodes.csv", "config.json"):
            assert (tmp_path / "local" / cell / name).read_bytes() == \
                (tmp_path / "ray" / cell / name).read_bytes()
    statuses = [c["status"] for c in pd.read_json(tmp_path / "ray" / "run.json",
                                                   typ="series")["cells"]]
    assert statuses == ["done"] * 4


def test_unreachable_ray_address_is_one_line_and_writes_nothing(tmp_path):
    with socket.socket() as s:  # a port on loopback that nobody listens on
        s.bind(("127.0.0.1", 0))
        dead = f"127.0.0.1:{s.getsockname()[1]}"
    result = invoke("run", "--runs-dir", tmp_path / "runs", "--backend", "ray", "--address", dead,
                    "--task", "fetch-reach-far")
    assert result.exit_code == 2
    assert f"cannot reach the Ray cluster at {dead}" in result.stderr
    assert not (tmp_path / "runs").exists()
