"""Whether a plan's replay buffers fit this machine's memory, checked before a run is written.

A cell's replay buffer is its largest allocation (replay.buffer_bytes: a full hand buffer of the
authors' preset is about 740 MB), and it is allocated whole when the cell starts, so a
buffer_size that cannot fit failed in every cell after the run folder existed. The check adds the
buffers of the cells that run at once (the largest `workers` seed batches) and compares them with
the memory the kernel says is available now (MemAvailable).
"""

from __future__ import annotations

import os


def available_bytes() -> int | None:
    """Memory available for new allocations without swapping: /proc/meminfo's MemAvailable
    (Linux), else free pages from sysconf; None where neither is known."""
    try:
        with open("/proc/meminfo", encoding="ascii", errors="replace") as lines:
            for line in lines:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB"


def buffers_at_once(cell_bytes: list[list[int]], workers: int) -> tuple[int, int]:
    """The bytes of the buffers allocated at once, and their cells: each job (a seed batch,
    its cells' buffers) in a worker, the `workers` largest jobs together."""
    jobs = sorted(cell_bytes, key=sum, reverse=True)[: max(1, workers)]
    return sum(map(sum, jobs)), sum(map(len, jobs))


def shortfall(
    needed: int, available: int | None, cells: int, biggest: tuple[str, int]
) -> str | None:
    """The one line that says the buffers do not fit, or None when they do (or when this
    machine's available memory is not known)."""
    if available is None or needed <= available:
        return None
    task, size = biggest
    return (
        f"the replay buffers need {gib(needed)} ({cells} cell{'s' if cells != 1 else ''} at "
        f"once; task {task}: buffer_size {size:,}), but this machine has {gib(available)} "
        "available (MemAvailable); lower buffer_size in the task file's [learner] or its "
        "preset, or run fewer cells at once with --workers"
    )
