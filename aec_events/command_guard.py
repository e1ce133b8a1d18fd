"""Which torsion commands move the eyes (docs/security.md): the controller numbers its commands,
and whoever applies torsion (the encoder node) accepts one only if it is finite, within the
eyes' physical range, from the expected controller, newer than the last one accepted, for an
iteration of its own fixation, and for a fixation the sensor has announced and that is not yet
scored. Any other command is a ``Rejection`` with its reason, for the node to count.

The transport's access control (``security``, ``--secure``) decides which session may publish
on the torsion key at all; this stage decides which of the commands that arrive are applied.
Without ``--secure`` the identity is a claim anyone on the network can make: the guard then
stops a second or stale controller, replays and values out of range, not an attacker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .messages import TorsionCommand

TORSION_LIMIT_DEG = 30.0           # |torsion| of either eye, before and after the saccade
CONTROLLER_IDENTITY = "controller"  # the identity without --secure (with it: the certificate's name)
REASONS = ("non_finite", "out_of_range", "wrong_controller", "bad_id", "replayed", "stale",
           "wrong_fixation")


def eye_torsions_deg(command: TorsionCommand) -> tuple[float, float, float, float]:
    """The torsion (left, right, pre-saccadic left, pre-saccadic right) a command gives each eye
    (Eq. 4: C_L = Cs - Cg/2, C_R = Cs + Cg/2)."""
    pre_left = command.pre_cycloversion - command.pre_cyclovergence / 2
    pre_right = command.pre_cycloversion + command.pre_cyclovergence / 2
    return command.left, command.right, pre_left, pre_right


@dataclass(frozen=True)
class Rejection:
    """Why a command is not applied: one of ``REASONS``, and what was wrong with it."""
    reason: str
    detail: str


class CommandNumbering:
    """The controller's side: each command it sends, stamped with its identity and the next
    number. The first number is the caller's: the controller node starts at its start time in
    microseconds since the epoch, so a restarted controller's commands are newer than any of
    its predecessor's (which sent far fewer than one per microsecond)."""

    def __init__(self, identity: str = CONTROLLER_IDENTITY, first_seq: int = 1):
        if first_seq < 1:
            raise ValueError(f"command numbers start at 1 or later, got {first_seq}")
        self.identity = identity
        self.next_seq = int(first_seq)

    def number(self, command: TorsionCommand) -> TorsionCommand:
        numbered = replace(command, controller=self.identity, seq=self.next_seq)
        self.next_seq += 1
        return numbered


class CommandGuard:
    """The applying side: ``check`` a command, get it back or a ``Rejection``. A rejected
    command changes nothing. State: the newest accepted command's number and iteration, the
    newest fixation the sensor announced (``on_announced``: its markers) and the newest one
    scored (``on_scored``: its commands are spent).

    A command may be for the fixation after the newest announced one: the controller answers
    the sensor's post-saccadic joints, and its commands can overtake the sensor's marker on the
    way to the encoder (two keys, two routes through the router)."""

    def __init__(self, iterations_per_fixation: int, controller: str = CONTROLLER_IDENTITY,
                 limit_deg: float = TORSION_LIMIT_DEG):
        self.n = int(iterations_per_fixation)
        self.controller = controller
        self.limit_deg = float(limit_deg)
        self.last_seq = 0          # the newest accepted command's number (0: none yet)
        self.last_iteration = -1   # and its iteration
        self.announced = -1        # the newest fixation the sensor announced
        self.scored = -1           # the newest fixation scored

    def on_announced(self, fixation: int) -> None:
        self.announced = max(self.announced, int(fixation))

    def on_scored(self, fixation: int) -> None:
        self.scored = max(self.scored, int(fixation))

    def rewind(self, fixation: int, last_seq: int = 0) -> None:
        """Back to the boundary before ``fixation`` (a restart, aec_events.restart): the
        fixations before it scored, none after announced, their commands spent. The newest
        accepted number stays where it is unless ``last_seq`` is newer: numbers only grow (a
        controller that goes back numbers on; a restarted one starts from its later start
        time), so a command accepted before the rewind, replayed, is still refused."""
        fixation = int(fixation)
        self.last_seq = max(self.last_seq, int(last_seq))
        self.last_iteration = fixation * self.n - 1
        self.announced = self.scored = fixation - 1

    def check(self, command: TorsionCommand) -> TorsionCommand | Rejection:
        rejection = self._rejection(command)
        if rejection is not None:
            return rejection
        self.last_seq, self.last_iteration = command.seq, command.iteration
        return command

    def _rejection(self, command: TorsionCommand) -> Rejection | None:
        what = f"torsion command {command.seq} of iteration {command.iteration}"
        torsions = eye_torsions_deg(command)
        if not all(map(math.isfinite, torsions)):
            return Rejection("non_finite", f"{what}: eye torsions {torsions} deg")
        if max(map(abs, torsions)) > self.limit_deg:
            return Rejection("out_of_range", f"{what}: eye torsions {torsions} deg, beyond the "
                             f"+-{self.limit_deg:g} deg the eyes can turn")
        if command.controller != self.controller:
            return Rejection("wrong_controller", f"{what} from {command.controller!r}, expected "
                             f"{self.controller!r}")
        if command.iteration // self.n != command.fixation:
            return Rejection("bad_id", f"{what}: iteration {command.iteration} is not in fixation "
                             f"{command.fixation}")
        if command.seq <= self.last_seq:
            return Rejection("replayed", f"{what}: not newer than the last accepted, {self.last_seq}")
        if command.fixation <= self.scored or command.iteration <= self.last_iteration:
            return Rejection("stale", f"{what}: fixation {command.fixation} is scored or the "
                             f"iteration commanded already (last {self.last_iteration})")
        if command.fixation > self.announced + 1:
            return Rejection("wrong_fixation", f"{what}: fixation {command.fixation}, but the sensor "
                             f"is at {self.announced}")
        return None
