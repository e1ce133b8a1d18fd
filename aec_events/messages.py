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


# --- pictures of the run, for the tools people look with (aec_events/pictures.py) ---------------
@dataclass(frozen=True)
class EventImage:
    """One eye's events of one frame period, ``[t_us - period, t_us)``, drawn as an RGB image
    (``rgb``: height x width x 3, uint8)."""
    eye: str
    t_us: int
    rgb: np.ndarray


@dataclass(frozen=True)
class CameraModel:
    """One eye's pinhole camera: its size and 3 x 3 camera matrix (pixels; all zeros: not
    calibrated, as ROS says an unknown camera), no distortion."""
    eye: str
    t_us: int
    width: int
    height: int
    camera_matrix: np.ndarray


@dataclass(frozen=True)
class HeadJointState:
    """The head's joint angles from ``t_us`` on, radians (the ROS convention), by joint name."""
    t_us: int
    names: tuple[str, ...]
    positions_rad: tuple[float, ...]


@dataclass(frozen=True)
class FrameTransform:
    """The pose of frame ``child`` in frame ``parent``: its origin (m) and its axes as a unit
    quaternion (x, y, z, w)."""
    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class EyeTransforms:
    """Frame transforms at ``t_us``: the ones that move (``static`` False, TF's /tf), or the
    ones that never do (True, /tf_static)."""
    t_us: int
    transforms: tuple[FrameTransform, ...]
    static: bool = False


PICTURES = (EventImage, CameraModel, HeadJointState, EyeTransforms)
