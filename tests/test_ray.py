"""The Ray backend against a real Ray head on this machine: same run directory as the local backend,
with the cells' files copied through Ray (the default) and with --ray-files shared.
tests/test_ray_scratch.py reuses these helpers for a two-node cluster without a shared folder.

Since Ray 2.61 every cluster requires an auth token unless RAY_AUTH_MODE=disabled. The head
here gets a token of its own in a temporary HOME's .ray/auth_token, never the user's ~/.ray; the
in-process driver gets the same token through RAY_AUTH_TOKEN (docs/ray.md).
"""

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest
from helpers import error_line, invoke, session_members

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

ray = pytest.importorskip(
    "ray", reason="the ray extra is not installed: pip install 'pggbench[ray]'"
)
RAY = str(Path(sys.executable).with_name("ray"))
AUTH_VARS = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS")
START_S = 120


@dataclass
class Head:
    address: str
    token: str


def reread_ray_auth() -> None:
    """Make this process read RAY_AUTH_MODE and the token again: Ray caches both once read."""
    try:
        from ray._private.authentication_test_utils import reset_auth_token_state
    except ImportError:  # a Ray without token authentication
        return
    reset_auth_token_state()


def stop_head(head: subprocess.Popen) -> None:
    """Stop this test's head and nothing else (`ray stop` would stop every Ray on the host):
    SIGTERM makes `ray start --block` stop what it started; then SIGKILL any straggler."""
    if head.poll() is None:
        head.terminate()
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
    for pid in session_members(head.pid) if Path("/proc").is_dir() else []:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if head.poll() is None:
        os.killpg(head.pid, signal.SIGKILL)
    head.wait(timeout=30)


def start_head(
    root: Path, num_cpus: int = 2, extra_env: dict | None = None
) -> tuple[subprocess.Popen, Head]:
    """`ray start --head --block` in a session of its own, with a fresh token, a temporary HOME
    and temp dir; Ray picks the port (--port 0) and publishes the address in the temp dir."""
    home = root / "home"
    (home / ".ray").mkdir(parents=True)
    token = secrets.token_hex(32)  # what `ray get-auth-token --generate` writes
    (home / ".ray" / "auth_token").write_text(token)
    (home / ".ray" / "auth_token").chmod(0o600)
    env = {k: v for k, v in os.environ.items() if k not in AUTH_VARS}
    env.update(
        HOME=str(home), RAY_AUTH_MODE="token", RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S="0"
    )  # SIGTERM: stop now, no 30 s drain
    env.update(extra_env or {})
    log = root / "head.log"
    with open(log, "wb") as out:
        head = subprocess.Popen(
            [
                RAY,
                "start",
                "--head",
                "--block",
                "--port",
                "0",
                "--temp-dir",
                str(root / "ray"),
                "--num-cpus",
                str(num_cpus),
                "--include-dashboard",
                "false",
                "--disable-usage-stats",
            ],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    published = root / "ray" / "ray_current_cluster"  # written once the head is up
    deadline = time.monotonic() + START_S
    while not (published.exists() and published.read_text().strip()):
        if head.poll() is not None or time.monotonic() > deadline:
            why = (
                f"exited with status {head.returncode}"
                if head.poll() is not None
                else f"was not up after {START_S} s"
            )
            stop_head(head)
            pytest.fail(f"`ray start --head` {why}; its output:\n{log.read_text()}", pytrace=False)
        time.sleep(0.2)
    return head, Head(published.read_text().strip(), token)


def use_token(env: pytest.MonkeyPatch, head: Head) -> None:
    """This process (and what it starts) talks to `head` with its token, and only with it."""
    for var in AUTH_VARS:
        env.delenv(var, raising=False)
    env.setenv("RAY_AUTH_MODE", "token")
    env.setenv("RAY_AUTH_TOKEN", head.token)
    ray.shutdown()
    reread_ray_auth()


@pytest.fixture(scope="module")
def ray_head():
    root = Path(tempfile.mkdtemp(prefix="pggray-"))  # short: Ray's unix sockets live under it
    try:
        with pytest.MonkeyPatch.context() as env:
            process, head = start_head(root)
            try:
                use_token(env, head)
                yield head
            finally:
                ray.shutdown()
                stop_head(process)
        reread_ray_auth()  # the environment this process had before
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_ray_backend_matches_the_local_backend(tmp_path, tiny_task, ray_head):
    task = tiny_task()
    common = [
        "--task",
        task,
        "--methods",
        "ddpg,pgg",
        "--seeds",
        2,
        "--preset",
        "quick",
        "--runs-dir",
        tmp_path,
        "--quiet",
    ]
    local = invoke("run", *common, "--run-id", "local", "--workers", 2)
    assert local.exit_code == 0, local.output
    remote = invoke(
        "run", *common, "--run-id", "ray", "--backend", "ray", "--address", ray_head.address
    )
    assert remote.exit_code == 0, remote.output
    cells = sorted(
        p.relative_to(tmp_path / "local") for p in (tmp_path / "local").glob("*/*/seed_*")
    )
    assert len(cells) == 4
    for cell in cells:
        a = pd.read_csv(tmp_path / "local" / cell / "metrics.csv").drop(columns=["wall_time_s"])
        b = pd.read_csv(tmp_path / "ray" / cell / "metrics.csv").drop(columns=["wall_time_s"])
        pd.testing.assert_frame_equal(a, b)
        for name in ("cycles.csv", "eval_episodes.csv", "config.json"):
            assert (tmp_path / "local" / cell / name).read_bytes() == (
                tmp_path / "ray" / cell / name
            ).read_bytes()
    statuses = [
        c["status"] for c in pd.read_json(tmp_path / "ray" / "run.json", typ="series")["cells"]
    ]
    assert statuses == ["done"] * 4
    # seed batches: each method's two seeds in one Ray task, the same files
    batched = invoke(
        "run",
        *common,
        "--run-id",
        "ray-batched",
        "--backend",
        "ray",
        "--address",
        ray_head.address,
        "--seed-batch",
        2,
    )
    assert batched.exit_code == 0, batched.output
    for cell in cells:
        for name in ("metrics.csv", "cycles.csv", "eval_episodes.csv"):
            a = pd.read_csv(tmp_path / "local" / cell / name).drop(
                columns=["wall_time_s"], errors="ignore"
            )
            b = pd.read_csv(tmp_path / "ray-batched" / cell / name).drop(
                columns=["wall_time_s"], errors="ignore"
            )
            pd.testing.assert_frame_equal(a, b, check_exact=True)
    # --ray-files shared: the cells write the run directory themselves (one machine here),
    # here a seed batch of each method's two seeds a task
    shared = invoke(
        "run",
        *common,
        "--run-id",
        "shared",
        "--backend",
        "ray",
        "--address",
        ray_head.address,
        "--ray-files",
        "shared",
        "--seed-batch",
        2,
    )
    assert shared.exit_code == 0, shared.output
    for cell in cells:
        for name in ("cycles.csv", "eval_episodes.csv", "config.json"):
            assert (tmp_path / "local" / cell / name).read_bytes() == (
                tmp_path / "shared" / cell / name
            ).read_bytes()


@pytest.mark.parametrize("token", ["wrong", "missing"])
def test_a_bad_token_is_one_line_that_says_where_the_token_goes(
    tmp_path, ray_head, monkeypatch, token
):
    if not hasattr(ray.exceptions, "AuthenticationError"):
        pytest.skip("this Ray has no token authentication")
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.ray/auth_token to fall back on
    if token == "wrong":
        monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    else:
        monkeypatch.delenv("RAY_AUTH_TOKEN")
    reread_ray_auth()
    try:
        result = invoke(
            "run",
            "--runs-dir",
            tmp_path / "runs",
            "--backend",
            "ray",
            "--address",
            ray_head.address,
            "--task",
            "fetch-reach-far",
        )
    finally:
        monkeypatch.undo()
        reread_ray_auth()
    assert result.exit_code == 2
    line = error_line(result)
    assert f"cannot reach the Ray cluster at {ray_head.address}: Ray token authentication" in line
    assert (
        "with the token from RAY_AUTH_TOKEN" in line
        if token == "wrong"
        else "no token found here" in line
    )
    assert "RAY_AUTH_TOKEN_PATH" in line and "~/.ray/auth_token" in line
    assert "Ray says: " in line  # and then Ray's own words
    assert not (tmp_path / "runs").exists()


def test_unreachable_ray_address_is_one_line_and_writes_nothing(tmp_path):
    with socket.socket() as s:  # a port on loopback that nobody listens on
        s.bind(("127.0.0.1", 0))
        dead = f"127.0.0.1:{s.getsockname()[1]}"
    result = invoke(
        "run",
        "--runs-dir",
        tmp_path / "runs",
        "--backend",
        "ray",
        "--address",
        dead,
        "--task",
        "fetch-reach-far",
    )
    assert result.exit_code == 2
    assert f"cannot reach the Ray cluster at {dead}" in result.stderr
    assert not (tmp_path / "runs").exists()
