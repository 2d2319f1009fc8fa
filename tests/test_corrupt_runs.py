"""Every reader of run files against damaged run files: a real run, one of its contract files
truncated, garbled, emptied or removed, then ls, show, report, check and view on it. Each must
answer (exit 0, or 1 for a failing rule) or refuse with one line and exit 2: never a traceback,
and never a write inside the run."""

import shutil
import tempfile
from pathlib import Path

import pytest
from helpers import invoke
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.slow  # trains, starts processes or clusters: minutes

CONTRACT = [
    "run.json",
    "tiny/her/seed_0/config.json",
    "tiny/her/seed_0/metrics.csv",
    "tiny/her/seed_0/cycles.csv",
    "tiny/her/seed_0/eval_episodes.csv",
    "tiny/her/seed_0/eval_paths.csv",
    "tiny/ddpg/seed_0/metrics.csv",
]
RULES = """task = "tiny"
[[absolute]]
method = "her"
max = 10.0
"""


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """One real run of the tiny task (two cells), made once."""
    conftest_tasks = Path(__file__).resolve().parent.parent / "tasks"
    root = tmp_path_factory.mktemp("pristine")
    text = (conftest_tasks / "fetch-reach-far.toml").read_text()
    text = text.replace('name = "fetch-reach-far"', 'name = "tiny"')
    quick = text.index("[presets.quick]")
    text = (
        text[:quick] + "[presets.quick]\nepochs = 2\ncycles = 2\nrollouts = 2\nbatches = 5\n"
        "test_rollouts = 2\n\n" + text[text.index("[presets.paper]") :]
    )
    (root / "tiny.toml").write_text(text)
    result = invoke(
        "run",
        "--task",
        root / "tiny.toml",
        "--methods",
        "ddpg,her",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--runs-dir",
        root / "runs",
        "--run-id",
        "r",
        "--quiet",
    )
    assert result.exit_code == 0, result.output
    (root / "rules.toml").write_text(RULES)
    return root


def _damage(path: Path, how: str, where: float, junk: bytes) -> None:
    data = path.read_bytes()
    cut = int(where * len(data))
    if how == "truncate":
        path.write_bytes(data[:cut])
    elif how == "garble":
        path.write_bytes(data[:cut] + junk + data[cut + len(junk) :])
    elif how == "insert":
        path.write_bytes(data[:cut] + junk + data[cut:])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "remove":
        path.unlink()


def _snapshot(folder: Path) -> dict:
    return {
        p.relative_to(folder): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    name=st.sampled_from(CONTRACT),
    how=st.sampled_from(["truncate", "garble", "insert", "empty", "remove"]),
    where=st.floats(0.0, 1.0),
    junk=st.sampled_from([b",", b"\n", b"x", b"nan", b'"', b"{", b"]", b"\xff\xfe", b",,\n1,2"]),
)
def test_every_reader_answers_or_refuses_in_one_line(pristine, name, how, where, junk):
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        runs = scratch / "runs"
        shutil.copytree(pristine / "runs", runs)
        _damage(runs / "r" / name, how, where, junk)
        before = _snapshot(runs / "r")
        commands = [
            ["ls", "--runs-dir", runs],
            ["show", "r", "--runs-dir", runs],
            ["report", "r", "--runs-dir", runs, "--out", scratch / "report", "--reps", 100],
            ["check", "r", "--runs-dir", runs, "--rules", pristine / "rules.toml", "--reps", 100],
            ["view", "r", "--runs-dir", runs, "--save", scratch / "view.rrd"],
        ]
        for command in commands:
            result = invoke(*command)
            assert result.exception is None or isinstance(result.exception, SystemExit), (
                f"{command[0]} after {how} of {name}: {result.exception!r}\n{result.output}"
            )
            assert result.exit_code in (0, 1, 2), (command[0], result.exit_code)
            if result.exit_code == 1:
                assert command[0] == "check", (command[0], result.output)
            if result.exit_code == 2:
                lines = [line for line in result.stderr.splitlines() if line.strip()]
                assert len(lines) == 1, (command[0], how, name, result.stderr)
        assert _snapshot(runs / "r") == before, "a reader wrote inside the run"


HOSTILE = ["[/]", "[bold red]x[/bold red]", "\x1b[2J", "\x07bell", "[link=file:///etc]x[/link]"]


def _decoy(folder: Path) -> Path:
    """A tree of someone's files beside the run, which no attack may change."""
    (folder / "thesis").mkdir(parents=True)
    (folder / "thesis" / "thesis.tex").write_text("\\section{mine}\n")
    (folder / "thesis" / "data.npz").write_bytes(b"not ours")
    return folder / "thesis"


def _plant(run: Path, decoy: Path, attack: str, target: str, text: str) -> None:
    import json

    if attack == "link":  # a contract file, or a cell's folder, replaced by a link out
        path = run / target
        if path.is_dir():
            shutil.rmtree(path)
            path.symlink_to(decoy, target_is_directory=True)
        else:
            path.unlink(missing_ok=True)
            path.symlink_to(decoy / "thesis.tex")
    elif attack == "text":  # hostile text in every text field a reader prints
        record = json.loads((run / "run.json").read_text())
        record["command"] = [text, "run"]
        for cell in record["cells"]:
            cell["error"] = text
        record["config"]["method_labels"] = {m: text for m in record["config"]["methods"]}
        (run / "run.json").write_text(json.dumps(record))
        config = run / "tiny/her/seed_0/config.json"
        data = json.loads(config.read_text())
        config.write_text(json.dumps({**data, "method_label": text}))
    else:  # out-of-range numbers in the contract
        metrics = run / "tiny/her/seed_0/metrics.csv"
        lines = metrics.read_text().splitlines()
        header = lines[0].split(",")
        row = lines[-1].split(",")
        column, value = target.split("=")
        row[header.index(column)] = value
        metrics.write_text("\n".join([*lines[:-1], ",".join(row)]) + "\n")


def _checksums(folder: Path) -> dict:
    import hashlib

    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    attack=st.sampled_from(["link", "text", "number"]),
    link_target=st.sampled_from(
        ["tiny/her/seed_0/metrics.csv", "tiny/her/seed_0/config.json", "tiny/her", "run.json"]
    ),
    number=st.sampled_from(
        ["final_distance=-5", "success_rate=7", "final_distance=-0.1", "success_rate=-0.5"]
    ),
    text=st.sampled_from(HOSTILE),
)
def test_links_markup_and_out_of_range_numbers_change_nothing_outside_the_run(
    pristine, attack, link_target, number, text
):
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        runs = scratch / "runs"
        shutil.copytree(pristine / "runs", runs)
        decoy = _decoy(scratch / "home")
        outside = _checksums(scratch / "home")
        _plant(runs / "r", decoy, attack, link_target if attack == "link" else number, text)
        commands = [
            ["ls", "--runs-dir", runs],
            ["show", "r", "--runs-dir", runs],
            ["report", "r", "--runs-dir", runs, "--out", scratch / "report", "--reps", 100],
            ["check", "r", "--runs-dir", runs, "--rules", pristine / "rules.toml", "--reps", 100],
            ["view", "r", "--runs-dir", runs, "--save", scratch / "view.rrd"],
            ["export", "r", "--runs-dir", runs, "--to", "tensorboard", scratch / "tb"],
        ]
        for command in commands:
            result = invoke(*command)
            said = f"{command[0]} after {attack}: {result.exception!r}\n{result.output}"
            assert result.exception is None or isinstance(result.exception, SystemExit), said
            assert result.exit_code in (0, 1, 2), said
            if result.exit_code == 2:
                lines = [line for line in result.stderr.splitlines() if line.strip()]
                assert len(lines) == 1, said
            # a file's escape sequence is shown as text, never sent to the terminal
            assert "\x1b[2J" not in result.output and "\x07" not in result.output, said
        assert _checksums(scratch / "home") == outside, "an attack changed a file outside the run"
        if attack == "number":  # out-of-range contract values: report and check refuse them
            for command in commands[2:4]:
                result = invoke(*command)
                assert result.exit_code == 2 and "out of range" in result.stderr, result.output
