"""Restarts of the distributed runner (docs/processes.md, "Restarts"): the checkpoints a node
keeps, the epoch every message carries, and the liveliness token that says where a node is.

An **epoch** numbers the lineage of a run: 0 from the start, a greater one for each restart of
a node (``up`` counts them). A restartable node tags every message it publishes with its epoch
(the zenoh attachment) and takes only messages of its own epoch, so nothing a dead node, or a
node before it rewound, sent is applied afterwards. Each node declares the token
``aec/alive/<node>/<epoch>/<fixation>``: the epoch it is in and the fixation it started that
epoch from, or the run's fixation count once it is done. A node whose peer announces a newer
epoch goes back to that fixation from its own checkpoint (``Rewind``).

A **checkpoint** is a node's state at a fixation boundary: the fixations before it done, every
message of theirs sent, nothing of the next one begun. Each node writes one every
``checkpoint_interval`` fixations, at 0 and at the run's end, and keeps the newest two: in
lock-step no node gets more than one interval ahead of another, so the boundary a restarted
node resumes from is always among its peers' two.
"""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .transport import ALIVE

CHECKPOINT_FORMAT = "aec-events-node-checkpoint/1"
CHECKPOINT_DIR = "checkpoints"     # under a node's --out
EPOCH_TOKENS = f"{ALIVE}/*/*/*"    # every node's epoch token
_EPOCH_MAGIC = b"aecE"             # an attachment of ours, not some other publisher's bytes
_EPOCH = struct.Struct("<4sQ")
# rmw_zenoh owns the attachment of every sample on its keys (33 bytes, exactly: ros_zenoh drops
# any other size, and rmw_zenoh's subscribers may too), so the epoch has no room there
ROS_REFUSED = ("restarts do not go with --ros-domain yet: the epoch travels in the zenoh "
               "attachment, which rmw_zenoh takes for its own (docs/processes.md, Restarts)")


class Rewind(Exception):
    """A peer started epoch ``epoch`` from ``fixation``: this node goes back (or ahead, to a
    checkpoint it holds) to that fixation, in that epoch. Raised out of a node's loop."""

    def __init__(self, epoch: int, fixation: int, peer: str):
        super().__init__(f"{peer} started epoch {epoch} from fixation {fixation}")
        self.epoch, self.fixation, self.peer = epoch, fixation, peer


def epoch_attachment(epoch: int) -> bytes:
    return _EPOCH.pack(_EPOCH_MAGIC, int(epoch))


def sample_epoch(sample) -> int | None:
    """The epoch a zenoh sample was tagged with; None when it carries none."""
    attachment = sample.attachment
    if attachment is None:
        return None
    data = attachment.to_bytes()
    if len(data) != _EPOCH.size or not data.startswith(_EPOCH_MAGIC):
        return None
    return _EPOCH.unpack(data)[1]


def epoch_token(node: str, epoch: int, fixation: int) -> str:
    return f"{ALIVE}/{node}/{int(epoch)}/{int(fixation)}"


def parse_epoch_token(key: str) -> tuple[str, int, int] | None:
    """(node, epoch, fixation) of an epoch token's key; None for any other key."""
    match = re.fullmatch(rf"{ALIVE}/(\w+)/(\d+)/(\d+)", key)
    return (match[1], int(match[2]), int(match[3])) if match else None


def checkpoint_interval(checkpoint_every: int, iterations_per_fixation: int) -> int:
    """Fixations between checkpoints: the run's ``checkpoint_every`` iterations, rounded up to
    whole fixations."""
    return max(1, math.ceil(checkpoint_every / iterations_per_fixation))


class NodeCheckpoints:
    """One node's checkpoints in ``folder``, ``<node>-<fixation>.pt``, written atomically
    (``checkpoint.write_checkpoint``). Writing one removes all below it but the one before;
    those above it stay (an undone lineage's: in lock-step the very states the run reaches
    again, and overwrites)."""

    def __init__(self, folder: Path, node: str):
        self.folder, self.node = Path(folder), node

    def path(self, fixation: int) -> Path:
        return self.folder / f"{self.node}-{int(fixation):08d}.pt"

    def fixations(self) -> list[int]:
        """The boundaries held, ascending."""
        if not self.folder.is_dir():
            return []
        return sorted(int(p.stem.rsplit("-", 1)[1]) for p in self.folder.glob(f"{self.node}-*.pt")
                      if re.fullmatch(r"\d{8}", p.stem.rsplit("-", 1)[1]))

    def has(self, fixation: int) -> bool:
        return self.path(fixation).is_file()

    def write(self, state: dict) -> None:
        fixation = int(state["fixation"])
        write_checkpoint(self.path(fixation), state)
        below = [k for k in self.fixations() if k < fixation]
        for k in below[:-1]:
            self.path(k).unlink(missing_ok=True)

    def read(self, fixation: int) -> dict:
        """The state at ``fixation``; a CheckpointError naming the file if it is not a
        checkpoint of this node there."""
        path = self.path(fixation)
        state = read_checkpoint(path)
        if state.get("format") != CHECKPOINT_FORMAT or state.get("node") != self.node \
                or state.get("fixation") != fixation:
            raise CheckpointError(f"{path}: not the {self.node} node's checkpoint at fixation {fixation}")
        return state

    def newest(self, log=print) -> dict | None:
        """The newest readable checkpoint's state, None if there is none; each unreadable one
        skipped is said to ``log``."""
        for fixation in reversed(self.fixations()):
            try:
                return self.read(fixation)
            except CheckpointError as exc:
                log(f"skipped: {exc}")
        return None

    def clear(self) -> int:
        """Remove every checkpoint of this node (an earlier run's); how many there were."""
        held = self.fixations()
        for k in held:
            self.path(k).unlink()
        return len(held)
