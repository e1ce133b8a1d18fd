"""Messages between the stages (docs/conventions.md), as plain frozen dataclasses.

The embedded runner passes these objects directly; the zenoh runners and recordings carry the
same content serialized by one codec. Times are integer microseconds of the sensor clock, angles
degrees, pixel positions (x, y) in sensor addresses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EYES = ("left", "right")
MARKER_KINDS = ("plan", "onset", "offset")


@dataclass(frozen=True)
class EventPacket:
    """Events of one eye over [t_start_us, t_end_us) (sorted structured array, ``aec_events.events``), from
    a sensor of width x height pixels (DAVIS346 unless an imported camera says otherwise). ``seq``
    is the packet's number on its topic as it came in (a gap is a lost packet); -1 before it is sent."""
    eye: str
    t_start_us: int
    t_end_us: int
    events: np.ndarray
    seq: int = -1
    width: int = 346
    height: int = 260


@dataclass(frozen=True)
class SaccadeMarker:
    """``plan``: the coming saccade's target pixel in each eye (before any torsion remap);
    ``onset``/``offset``: the saccade starts/ends. ``fixation`` numbers the saccades."""
    kind: str
    t_us: int
    fixation: int
    target_left_px: tuple[float, float] = (float("nan"), float("nan"))
    target_right_px: tuple[float, float] = (float("nan"), float("nan"))


PHASES = ("pre", "post")


@dataclass(frozen=True)
class Joints:
    """Commanded version, tilt, vergence (the efference copy) from ``t_us`` on: ``phase`` "pre"
    before saccade ``fixation``, "post" after it."""
    t_us: int
    version: float
    tilt: float
    vergence: float
    fixation: int = -1
    phase: str = "pre"

    def as_array(self) -> np.ndarray:
        return np.array([self.version, self.tilt, self.vergence])


@dataclass(frozen=True)
class TorsionCommand:
    """The torsion of one iteration (Eq. 4: C_L = Cs - Cg/2, C_R = Cs + Cg/2) after saccade
    ``fixation``, and the torsion its pre-saccadic windows are seen with. ``controller`` names
    the controller that sent it and ``seq`` numbers that controller's commands from 1
    (``command_guard``); "" and 0 where no controller node numbered it (the embedded runner,
    recordings made before the two fields existed)."""
    t_us: int
    iteration: int
    cycloversion: float
    cyclovergence: float
    pre_cycloversion: float = 0.0
    pre_cyclovergence: float = 0.0
    fixation: int = -1
    controller: str = ""
    seq: int = 0

    @property
    def left(self) -> float:
        return self.cycloversion - self.cyclovergence / 2

    @property
    def right(self) -> float:
        return self.cycloversion + self.cyclovergence / 2


@dataclass(frozen=True)
class Reward:
    """Eq. 7 for one iteration, with the reconstruction error of each scale."""
    t_us: int
    iteration: int
    reward: float
    scale_errors: tuple[float, ...] = ()
