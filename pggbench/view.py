"""`pggbench view`: a run's goal recordings in the Rerun viewer, or merged into one .rrd.

The run folder is only read (runs/README.md). A cell whose goals.rrd is missing or older than
its files is recorded into a scratch folder; the merged file and the layout (blueprint.rbl, the
recording module's blueprint) go beside the run's report, reports/<run-id>/, by default.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pggbench.recording import (
    APPLICATION_ID,
    CELL_FILES,
    RECORDING,
    RecordingError,
    blueprint,
    write_cell_recording,
)
from pggbench.rundir import RunFileError, read_run, replacing


def select_cells(
    run_dir: Path, task: str | None, method: str | None, seed: int | None
) -> tuple[dict, list[Path]]:
    """The run record and the folders of its cells that match and have finished an epoch;
    RecordingError (one line, naming run.json and the problem) when run.json is corrupt."""
    try:
        record = read_run(run_dir)
    except RunFileError as err:
        raise RecordingError(str(err)) from None
    cells = [
        c
        for c in record["cells"]
        if (run_dir / c["folder"] / "config.json").is_file()
        and (run_dir / c["folder"] / "metrics.csv").is_file()
    ]
    if not cells:
        raise RecordingError(f"run '{run_dir.name}' has no cell with a finished epoch yet")
    for name, wanted, key in (
        ("--task", task, "task"),
        ("--method", method, "method"),
        ("--seed", seed, "seed"),
    ):
        if wanted is None:
            continue
        matching = [c for c in cells if c[key] == wanted]
        if not matching:
            have = sorted({str(c[key]) for c in cells}, key=lambda s: (len(s), s))
            raise RecordingError(
                f"no cell of run '{run_dir.name}' has {name} {wanted}; valid: {', '.join(have)}"
            )
        cells = matching
    return record, [run_dir / c["folder"] for c in cells]


def recording_is_current(cell_dir: Path) -> bool:
    """Whether the cell's goals.rrd exists and is no older than any of the cell's files."""
    out = cell_dir / RECORDING
    try:
        made = out.stat().st_mtime
        return made >= max(
            (cell_dir / n).stat().st_mtime for n in CELL_FILES if (cell_dir / n).exists()
        )
    except (OSError, ValueError):
        return False


def ensure_recording(cell_dir: Path, run_record: dict | None, build_dir: Path) -> Path:
    """The cell's goals.rrd when it is current; else a recording built from the cell's files
    into build_dir (a new file there). The cell folder is only read."""
    if recording_is_current(cell_dir):
        return cell_dir / RECORDING
    build_dir.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=build_dir, prefix=f"{cell_dir.name}-", suffix=".rrd")
    os.close(fd)
    return write_cell_recording(cell_dir, run_record, out=Path(name))


def default_view_path(run_dir: Path, reports_dir: Path = Path("reports")) -> Path:
    """Where `pggbench view` writes its .rrd without --save: beside the run's report."""
    return reports_dir / run_dir.name / "view.rrd"


def is_inside(path: Path, folder: Path) -> bool:
    """Whether path is folder or lies under it (links resolved)."""
    return Path(path).resolve().is_relative_to(Path(folder).resolve())


def rerun_executable() -> list[str]:
    """The command that runs the rerun binary shipped with rerun-sdk."""
    return [sys.executable, "-m", "rerun_cli"]


def write_blueprint(out: Path, mkdir: bool = False) -> Path:
    """The default layout as a Rerun blueprint file (.rbl), atomically."""
    if mkdir:
        out.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out) as tmp:
        blueprint().save(APPLICATION_ID, str(tmp))
    return out


def merge_recordings(recordings: list[Path], layout: Path, out: Path) -> Path:
    """One .rrd holding every given recording, each with its own recording id, and the layout
    (a .rbl file), atomically."""
    with replacing(out) as tmp:
        done = subprocess.run(
            [
                *rerun_executable(),
                "rrd",
                "merge",
                *map(str, recordings),
                str(layout),
                "-o",
                str(tmp),
            ],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            raise RuntimeError(f"rerun rrd merge failed: {done.stderr.strip()[-500:]}")
    return out


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def spawn_viewer(files: list[Path]) -> None:
    """Open recordings (and a .rbl layout) in a native Rerun viewer, detached from this
    process."""
    subprocess.Popen(
        [*rerun_executable(), *map(str, files)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def open_command(path: Path) -> str:
    """How to open path in the viewer: `rerun` when it is on PATH, else the venv's."""
    rerun = "rerun" if shutil.which("rerun") else str(Path(sys.executable).parent / "rerun")
    return f"{rerun} {path}"


@dataclass
class Viewed:
    """What `view_run` did: the cells, the file it wrote (None: it opened the cells' own
    goals.rrd), and whether a viewer opened."""

    cells: list[Path]
    out: Path | None
    opened: bool
    problem: str | None = None  # why the viewer did not start, where it did not


def view_run(
    run_dir: Path,
    task: str | None,
    method: str | None,
    seed: int | None,
    save: Path | None,
    display: bool,
) -> Viewed:
    """Open the run's matching cells in a viewer where there is a display (and no --save),
    else merge them into save (default reports/<run-id>/view.rrd). RecordingError on bad input
    or a damaged cell; the run folder is never written."""
    record, cells = select_cells(run_dir, task, method, seed)
    out = save if save is not None else default_view_path(run_dir)
    if is_inside(out, run_dir):
        raise RecordingError(
            f"{out} is inside the run folder {run_dir}, which view only reads; "
            "--save to a path outside it"
        )
    display = display and save is None
    problem = None
    with tempfile.TemporaryDirectory(prefix="pggbench-view-") as scratch:
        # cells without a current goals.rrd are recorded into scratch, not into the run
        files = [ensure_recording(cell, record, Path(scratch)) for cell in cells]
        try:
            if display and all(f.parent == cell for f, cell in zip(files, cells)):
                # every cell's own goals.rrd is current: open those, with the layout beside
                # the run's report (the viewer reads it after this returns)
                layout = write_blueprint(out.with_name("blueprint.rbl"), mkdir=True)
                try:
                    spawn_viewer([*files, layout])
                    return Viewed(cells, None, True)
                except OSError as err:
                    problem = str(err)
            out.parent.mkdir(parents=True, exist_ok=True)
            merge_recordings(files, write_blueprint(Path(scratch) / "blueprint.rbl"), out)
        except (OSError, RuntimeError) as err:
            raise RecordingError(f"could not write {out}: {err}") from None
    if display and problem is None:  # scratch is gone: the viewer opens the merged file
        try:
            spawn_viewer([out])
            return Viewed(cells, out, True)
        except OSError as err:
            problem = str(err)
    return Viewed(cells, out, False, problem)
