"""A cell's checkpoint on disk: checkpoint.pt (its state but the replay episodes) and replay/
chunk files (the episodes each epoch stored), written so that a resumed cell ends exactly as if
it had never stopped, and read as data only.

Run folders are shared and downloaded, so checkpoint.pt is read with torch's weights-only
unpickler: it builds tensors, numbers, strings and containers (and the numpy arrays in the
normalisers of checkpoints written before 2026-12-16) and refuses any other object, so nothing
in the file can run code. Replay chunks are numpy archives read without pickle.
"""

from __future__ import annotations

import io
import os
import pickle
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch

from pggbench.rundir import LinkRefused, replacing

CHECKPOINT = "checkpoint.pt"
REPLAY_DIR = "replay"
FORMAT = 2  # 2: networks as flat tensors, replay episodes in replay/ chunk files
# what a weights-only load may build besides tensors and builtins: the numpy arrays in the
# normalisers of checkpoints written before they were stored as tensors (same format)
SAFE_GLOBALS = [
    np._core.multiarray._reconstruct,  # type: ignore[attr-defined]  # private: not in numpy's stubs
    np.ndarray,
    np.dtype,
    np.dtypes.Float64DType,
]


class CheckpointError(ValueError):
    """A checkpoint that is not plain data, or belongs to another cell or config."""


def _refuse_links(cell_dir: Path) -> None:
    """A linked checkpoint.pt or replay/ would have save() delete chunk files, and load() read
    them, in a folder that is not the cell's: refused (LinkRefused) before either."""
    for name in (CHECKPOINT, REPLAY_DIR):
        if (cell_dir / name).is_symlink():
            raise LinkRefused(cell_dir / name)


def exists(cell_dir: Path) -> bool:
    return (cell_dir / CHECKPOINT).is_file()


def save(cell, cell_dir: Path) -> None:
    """Checkpoint cell (a train.Cell). The episodes stored since the last checkpoint go to
    replay/epoch_<k>.npz, the rest of the state to checkpoint.pt; both are renamed into place,
    and chunk files whose episodes have all left the buffer are removed once the checkpoint that
    no longer needs them is in place. A full hand buffer is 370 MB; an epoch's new episodes are
    1% of that (the authors' preset: 740 MB, and 10% an epoch)."""
    _refuse_links(cell_dir)
    replay = cell_dir / REPLAY_DIR
    replay.mkdir(exist_ok=True)
    buffer = cell.buffer
    saved = cell.replay_chunks[-1][2] if cell.replay_chunks else 0
    saved = max(saved, buffer.oldest())  # an epoch may store more episodes than the buffer holds
    if buffer.n_stored > saved:
        name = f"epoch_{cell.epoch:05d}.npz"
        with replacing(replay / name) as tmp, open(tmp, "wb") as file:
            np.savez(file, **buffer.chunk(saved))
        cell.replay_chunks.append((name, saved, buffer.n_stored))
    # a chunk is kept while the buffer holds any of its episodes: a ring's oldest chunks go
    # first; with random replacement a chunk goes once its last episode has been replaced
    cell.replay_chunks = [c for c in cell.replay_chunks if buffer.holds_any(c[1], c[2])]
    data = io.BytesIO()  # serialised in memory, so a full disk is an OSError ("No space
    torch.save(cell.state_dict(FORMAT), data)  # left on device"), not torch's zip writer's
    with replacing(cell_dir / CHECKPOINT) as tmp, open(tmp, "wb") as file:
        file.write(data.getbuffer())
        file.flush()
        os.fsync(file.fileno())
    needed = {name for name, _, _ in cell.replay_chunks}
    for path in replay.glob("*.npz"):
        if path.name not in needed:
            path.unlink()


def load(cell, cell_dir: Path) -> None:
    """Restore cell (a train.Cell) from its folder's checkpoint; CheckpointError (one line) for
    a file that is not plain data, another format, or another cell's."""
    _refuse_links(cell_dir)
    path = cell_dir / CHECKPOINT
    try:
        # torch warns about a plain pickle's protocol before it refuses the file: pggbench's one
        # line says why it is refused, the warning would only come before it
        with torch.serialization.safe_globals(SAFE_GLOBALS), warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message="Detected pickle protocol", category=UserWarning
            )
            state = torch.load(path, weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL ([\w.]+)", str(err))
        reason = f"it asks for {found.group(1)}" if found else "it holds other objects"
        raise CheckpointError(
            f"{path} is not a pggbench checkpoint of plain data ({reason}); "
            "refusing to load it. Delete it (and replay/) to retrain the "
            "cell from the start."
        ) from None
    if state.get("format") != FORMAT:
        raise CheckpointError(
            f"the checkpoint has format {state.get('format', 1)}, this "
            f"pggbench reads format {FORMAT}: start a new run"
        )
    chunks = []
    for name, _, _ in state["replay"]["chunks"]:
        with np.load(cell_dir / REPLAY_DIR / name) as chunk:
            chunks.append(dict(chunk))
    cell.load_state_dict(state, chunks)


def remove(cell_dir: Path) -> None:
    (cell_dir / CHECKPOINT).unlink(missing_ok=True)
    shutil.rmtree(cell_dir / REPLAY_DIR, ignore_errors=True)
