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


TIMING_KEYS = ("wall_seconds", "stage_seconds")  # the wall clock's, which no seed fixes


def state_differences(a, b, ignore=TIMING_KEYS, path: str = "") -> list[str]:
    """Where two checkpoint states differ, bit for bit: each path (``/key/key[i]``) whose
    tensors, arrays or values are not identical, or that one of them lacks; entries named in
    ``ignore`` are skipped at any depth. Empty: the same run."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) if k not in ignore
                for d in (state_differences(a[k], b[k], ignore, f"{path}/{k}") if k in a and k in b
                          else [f"{path}/{k} (in one only)"])]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path} (length {len(a)} != {len(b)})"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in state_differences(x, y, ignore, f"{path}[{i}]")]
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        same = a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    elif type(a).__module__ == "numpy" or type(b).__module__ == "numpy":
        import numpy as np
        same = type(a) is type(b) and np.array_equal(a, b)
    else:
        same = type(a) is type(b) and a == b
    return [] if same else [path or "/"]
