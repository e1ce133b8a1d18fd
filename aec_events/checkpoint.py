"""Checkpoint and policy files: torch's format, read with ``weights_only`` (no code runs on
load), written atomically so a run killed mid-write never leaves a half file."""

from __future__ import annotations

import os
from pathlib import Path

import torch


class CheckpointError(ValueError):
    pass


def write_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` beside ``path`` and rename it there: a kill (even SIGKILL) mid-write
    leaves the previous file whole, and the data is on disk before the name points at it (so
    a power cut neither leaves an empty file under the name)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # the rename itself
    finally:
        os.close(directory)


def read_checkpoint(path: Path) -> dict:
    path = Path(path)
    try:
        is_file = path.is_file()
    except OSError as exc:  # e.g. a name too long
        raise CheckpointError(f"{path}: {exc.strerror}") from None
    if not is_file:
        raise CheckpointError(f"{path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file, some without a message
        first_line = (str(exc).splitlines() or ["empty or cut short"])[0]
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(exc).__name__}: "
                              f"{first_line[:120]})") from None
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"{path}: not an aec-events checkpoint or policy file")
    return state
