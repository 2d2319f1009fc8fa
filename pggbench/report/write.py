"""write_report: a report into its folder, never touching what pggbench report did not write.

The whole report is computed and rendered before anything is written. Each file is written
under a unique temporary name and renamed into place, and the folder's manifest
(.pggbench-report.json) lists the files a report wrote there: only those are ever replaced or
removed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pggbench.report.assemble import TITLE, build_report, report_files
from pggbench.report.figures import FORMATS
from pggbench.report.load import Dataset, ReportError
from pggbench.rundir import (
    CorruptFile,
    LinkRefused,
    link_on_the_way,
    one_line,
    replacing,
    write_atomic,
)
from pggbench.stats import DEFAULT_REPS

MANIFEST = ".pggbench-report.json"  # in the report folder: the files pggbench report wrote
# what a report folder without its manifest (from before the manifest, or that lost it) may hold:
# such a folder is known by its report.md title; distance_epochs, the curves against epochs,
# is a figure of earlier reports (exploration came with the manifest: never in such a folder)
LEGACY_FIGURES = (
    "distance_steps",
    "distance_epochs",
    "success",
    "intervals",
    "improvement",
    "pursued_goals",
)
LEGACY_FILES = (
    "report.md",
    "report.html",
    "summary.csv",
    "seeds.csv",
    "comparisons.csv",
    "curves.csv",
    "pursued_goals.csv",
    "pgg_goals.csv",
    "across_tasks.csv",
    *(f"figures/{name}.{kind}" for name in LEGACY_FIGURES for kind in FORMATS),
)
# pggbench view's default output (reports/<run-id>/view.rrd) may share the folder
OTHER_PGGBENCH_FILES = ("view.rrd",)


@dataclass
class Written:
    """Where a report went, and its summary for the terminal."""

    out: Path
    summary: pd.DataFrame
    files: list[str]


# -- which files are the report's -----------------------------------------------------------------


def _manifest_files(path: Path) -> set[str]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise CorruptFile(path, one_line(err)) from None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise CorruptFile(path, "no 'files' list of names")
    for name in files:
        parts = Path(name).parts
        if not parts or Path(name).is_absolute() or ".." in parts or name == MANIFEST:
            raise CorruptFile(path, f"'{name}' is not a file inside the report folder")
    return set(files)


def _is_legacy_report(out: Path) -> bool:
    try:
        with open(out / "report.md", encoding="utf-8") as f:
            return f.readline().startswith(f"# {TITLE}")
    except (OSError, UnicodeDecodeError):
        return False


def earlier_report_files(out: Path) -> set[str]:
    """The files (relative names) an earlier pggbench report wrote in out: those its manifest
    lists, or for a report from before the manifest (report.md titled by pggbench) the names
    such a report had. ReportError when out is not a folder, or holds files but is not a
    report: a report folder is never one that holds someone else's files alone."""
    if not out.exists() and not out.is_symlink():
        return set()
    if not out.is_dir():
        raise ReportError(f"{out} exists and is not a folder; choose another --out")
    if (out / MANIFEST).exists():
        files = _manifest_files(out / MANIFEST)
        for name in sorted(files):  # a report never makes a link: one on the way was planted
            if (link := link_on_the_way(out, out / name)) is not None:
                raise ReportError(
                    f"{out / MANIFEST} lists {name}, reached through a link: {LinkRefused(link)}"
                )
        return files
    if _is_legacy_report(out):
        return {name for name in LEGACY_FILES if (out / name).is_file()}
    others = sorted(p.name for p in out.iterdir() if p.name not in OTHER_PGGBENCH_FILES)
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        raise ReportError(
            f"{out} holds files that pggbench report did not write ({shown}) and "
            "is not a pggbench report; choose another --out"
        )
    return set()


# -- writing --------------------------------------------------------------------------------------


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive lock on folder, so two reports into one folder take turns."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _is_there(path: Path) -> bool:
    return path.exists() or path.is_symlink()


def _real(out: Path, name: str, kind: str) -> bool:
    """out/name is a plain file (kind 'file') or folder ('dir') inside out: neither it nor a
    folder on the way to it is a link (a manifest's sub/x, with sub a link, is outside)."""
    path = out / name
    return link_on_the_way(out, path) is None and (
        path.is_file() if kind == "file" else path.is_dir()
    )


def _write_file(path: Path, content: str | bytes) -> None:
    if isinstance(content, str):
        write_atomic(path, content)
        return
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(content)
        f.flush()
        os.fsync(f.fileno())


def _write_manifest(out: Path, files: set[str]) -> None:
    write_atomic(
        out / MANIFEST,
        json.dumps({"written_by": "pggbench report", "files": sorted(files)}, indent=2) + "\n",
    )


def _check_writable(out: Path, names: list[str], earlier: set[str]) -> None:
    """ReportError unless every file of names may be written in out: its folders are plain
    folders, and where it exists, an earlier report wrote it as a plain file."""
    for name in names:
        for folder in reversed(Path(name).parents[:-1]):  # figures/ of figures/x.png
            if _is_there(out / folder) and not _real(out, str(folder), "dir"):
                raise ReportError(
                    f"{out / folder} is not a folder pggbench report made; "
                    "move it away or choose another --out"
                )
        if _is_there(out / name) and not (name in earlier and _real(out, name, "file")):
            raise ReportError(
                f"{out / name} was not written by pggbench report; move "
                "it away or choose another --out"
            )


def _replace_files(out: Path, contents: dict[str, str | bytes]) -> None:
    """Write contents into out, and remove the stale files of an earlier report there."""
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out):
        earlier = earlier_report_files(out)  # again: another report may have run meanwhile
        _check_writable(out, sorted(contents), earlier)
        # the manifest first lists both, so whatever happens next, it names every file a
        # report wrote there
        _write_manifest(out, earlier | set(contents))
        for name in sorted(contents):
            _write_file(out / name, contents[name])
        for name in sorted(earlier - set(contents)):
            if _real(out, name, "file"):
                (out / name).unlink()
            for parent in Path(name).parents[:-1]:
                try:
                    (out / parent).rmdir()  # only when the stale file left it empty
                except OSError:
                    break
        _write_manifest(out, set(contents))


def write_report(
    data: Dataset, out: Path, reps: int = DEFAULT_REPS, adaptive: pd.DataFrame | None = None
) -> Written:
    """Compute the report and write it to out, file by file.

    The whole report is computed and rendered before anything is written, so a failure leaves
    out as it was. Each file is written under a unique temporary name and renamed into place
    (a reader sees the old file or the new one), and the manifest out/.pggbench-report.json
    lists the files written. Only files an earlier report wrote (earlier_report_files) are ever
    replaced or removed: a stale one (an earlier report had it, this one has not) is removed,
    anything else in out is left alone, and a file this report would write that no report
    wrote stops it (ReportError) before it writes anything. `adaptive`: a suite's adaptive
    verdicts (adaptive_rules.verdicts_frame), a section and adaptive.csv of their own.
    """
    earlier_report_files(out)  # refuse a folder that is not a report before the work
    report = build_report(data, reps, adaptive)
    contents = report_files(report, reps)
    try:
        _replace_files(out, contents)
    except OSError as err:
        raise ReportError(
            f"could not write the report to {out}: "
            f"{err.strerror or one_line(err)}" + (f" ({err.filename})" if err.filename else "")
        ) from None
    return Written(out, report.summary, sorted(contents))
