"""Per-trial checkpoints: everything a trial needs to continue bit-identically.

A checkpoint holds the sample memory (with the stored covariances), the learner's warm-start
state, the states of all random generators, the iteration counter and the trial's running
statistics. It is written atomically (a temporary file in the same folder, fsync, then
``os.replace``), so a crash leaves either the previous or the new checkpoint, never a torn one.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

CHECKPOINT_DIR = "checkpoints"
FORMAT_VERSION = 1


def checkpoint_path(out_dir: Path, trial: int) -> Path:
    return Path(out_dir) / CHECKPOINT_DIR / f"trial_{trial:03d}.pkl"


def save_checkpoint(out_dir: Path, trial: int, state: dict[str, Any]) -> None:
    """Atomically write ``state`` as the checkpoint of ``trial``."""
    path = checkpoint_path(out_dir, trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        pickle.dump({"version": FORMAT_VERSION, **state}, f, protocol=pickle.HIGHEST_PROTOCOL)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(out_dir: Path, trial: int) -> dict[str, Any] | None:
    """The checkpoint of ``trial``, or None if the trial never finished an iteration."""
    path = checkpoint_path(out_dir, trial)
    if not path.exists():
        return None
    with open(path, "rb") as f:
        state = pickle.load(f)  # noqa: S301 - the run folder's own file
    if state.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: checkpoint format {state.get('version')} is not supported")
    return state
