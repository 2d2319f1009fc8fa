"""Issue 34's attacks on run and report folders, replayed as a new user would meet them.

It trains one tiny run (fetch-reach-far, preset quick, ddpg, 1 seed, 1 epoch) in a temporary
folder, then for each attack copies the run, plants the attack, runs the pggbench command a user
would type next (a real `python -m pggbench` process), and prints the one line pggbench
printed last, its exit code, and whether any file outside the run (a decoy home folder: a
thesis, notes, numpy archives) changed. Every row should read "outside changed: no".

    python benchmarks/hostile_folders.py [--keep]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def pggbench(cwd: Path, *args: object) -> tuple[int, str]:
    """Exit code and the line pggbench printed: its error (the last line), or on success its
    first line."""
    done = subprocess.run(
        [sys.executable, "-m", "pggbench", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    return done.returncode, (lines[-1] if done.returncode else lines[0]) if lines else ""


def checksums(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


def decoy(home: Path) -> Path:
    (home / "data").mkdir(parents=True)
    (home / "thesis.tex").write_text("\\documentclass{article}\n")
    (home / "notes.txt").write_text("keep me\n")
    (home / "sub").mkdir()
    (home / "sub" / "x").write_text("a file beside the report folder\n")
    np.savez(home / "data" / "results.npz", x=np.arange(5))
    return home


def link(path: Path, target: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.copytree(path, target, dirs_exist_ok=True)  # the run's own files, so it goes on
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(target)


def edit_run_json(run: Path, change) -> None:
    record = json.loads((run / "run.json").read_text())
    change(record)
    (run / "run.json").write_text(json.dumps(record))


def attacks(work: Path, home: Path):
    """(name, plant(run) -> the command's arguments) for each attack of issue 34."""
    cell = "fetch-reach-far/ddpg/seed_0"

    def resume_after(plant):
        def planted(run: Path) -> list:
            plant(run)
            return ["run", "--resume", run, "--epochs", 2, "--quiet"]

        return planted

    def report_manifest(run: Path) -> list:
        out = work / "report-out"
        shutil.rmtree(out, ignore_errors=True)
        code, _ = pggbench(work, "report", run, "--out", out, "--reps", 100)
        assert code == 0, "the first report failed"
        (out / "sub").symlink_to(home / "sub")
        manifest = json.loads((out / ".pggbench-report.json").read_text())
        manifest["files"].append("sub/x")
        (out / ".pggbench-report.json").write_text(json.dumps(manifest))
        return ["report", run, "--out", out, "--reps", 100]

    def linked_recording(run: Path) -> list:
        link(run / cell / "goals.rrd", home / "notes.txt")
        return ["export", run, "--to", "mlflow", "--tracking-uri", f"sqlite:///{work}/m.db"]

    def task_module(run: Path) -> list:
        (work / "planted.py").write_text("open('imported-planted', 'w').write('ran')\n")
        text = Path(__file__).resolve().parent.parent / "tasks" / "fetch-reach-far.toml"
        evil = work / "evil.toml"
        evil.write_text(
            text.read_text().replace('id = "FetchReach-v4"', 'id = "planted:FetchReach-v4"')
        )
        return ["tasks", evil]

    def run_json_module(run: Path) -> list:
        (work / "planted.py").write_text("open('imported-planted', 'w').write('ran')\n")
        edit_run_json(
            run,
            lambda r: r["config"]["task_specs"]["fetch-reach-far"]["env"].update(
                id="planted:FetchReach-v4"
            ),
        )
        return ["run", "--resume", run, "--epochs", 2, "--quiet"]

    def markup_id(run: Path) -> list:
        edit_run_json(run, lambda r: r.update(id="x[/]\x1b[2J"))
        return ["show", run]

    return [
        (
            "linked .lock -> thesis.tex, run --resume",
            resume_after(lambda run: link(run / ".lock", home / "thesis.tex")),
        ),
        (
            "linked replay/ -> data/, run --resume --epochs 2",
            resume_after(lambda run: link(run / cell / "replay", home / "data")),
        ),
        (
            "linked log.txt -> notes.txt, run --resume --epochs 2",
            resume_after(lambda run: link(run / cell / "log.txt", home / "notes.txt")),
        ),
        (
            "linked checkpoint.pt -> thesis.tex, run --resume --epochs 2",
            resume_after(lambda run: link(run / cell / "checkpoint.pt", home / "thesis.tex")),
        ),
        ("report manifest lists sub/x, sub -> outside, report --out", report_manifest),
        ("linked goals.rrd -> notes.txt, export --to mlflow", linked_recording),
        ("task env.id planted:FetchReach-v4, tasks evil.toml", task_module),
        ("run.json env.id planted:FetchReach-v4, run --resume", run_json_module),
        ("run id x[/]ESC[2J in run.json, show", markup_id),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    keep = parser.parse_args().keep
    work = Path(tempfile.mkdtemp(prefix="hostile-"))
    home = decoy(work / "home")
    code, line = pggbench(
        work,
        "run",
        "--task",
        "fetch-reach-far",
        "--methods",
        "ddpg",
        "--seeds",
        1,
        "--preset",
        "quick",
        "--epochs",
        1,
        "--runs-dir",
        work / "runs",
        "--run-id",
        "base",
        "--quiet",
        "--yes",
    )
    if code != 0:
        sys.exit(f"the tiny run failed ({code}): {line}")
    for name, plant in attacks(work, home):
        run = work / "runs" / "attacked"
        shutil.rmtree(run, ignore_errors=True)
        shutil.copytree(work / "runs" / "base", run, symlinks=True)
        (work / "imported-planted").unlink(missing_ok=True)
        args = plant(run)
        before = checksums(home)
        code, line = pggbench(work, *args)
        changed = checksums(home) != before or (work / "imported-planted").exists()
        print(f"{name}\n  exit {code}, outside changed: {'YES' if changed else 'no'}\n  {line}")
        (work / "planted.py").unlink(missing_ok=True)
    if keep:
        print(f"kept {work}")
    else:
        shutil.rmtree(work)


if __name__ == "__main__":
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    main()
