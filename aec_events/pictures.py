"""Pictures and models of a run for the tools people look with: Foxglove, Rerun, RViz
(docs/viewing.md). They draw images, camera models, joints and frames, not event packets, so a
recording (and, with ``--images``, the live nodes) carries these beside the messages:

- ``EventFrames``: each eye's events accumulated into an RGB image per frame period
  (``FRAME_PERIOD_US``, 30 Hz), and the eye's camera model (``CameraModel``);
- ``HeadPose``: the commanded gaze and the torsion applied as the head's joint angles
  (``HeadJointState``) and the eyes' frames (``EyeTransforms``, TF);
- ``Pictures``: both, for a recording writer.

The stages take messages (``aec_events.messages``) and return the pictures they make; the
drawing and the geometry are pure functions. The codec turns the pictures into
``sensor_msgs/Image``, ``CameraInfo``, ``JointState`` and ``tf2_msgs/TFMessage``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .codec import FRAME_IDS
from .geometry import (BASELINE_M, SENSOR_HEIGHT, SENSOR_WIDTH, camera_matrix, eye_centres, eye_pans,
                       eye_rotation, eye_torsions, rot_z)
from .messages import (EYES, CameraModel, EventImage, EventPacket, EyeTransforms, FrameTransform,
                       HeadJointState, Joints, TorsionCommand)

FRAME_PERIOD_US = 33_333   # 30 Hz: image k holds the events of [k T, (k + 1) T), stamped (k + 1) T
# the Metavision SDK's dark palette (RGB): what Prophesee users see their events in
BACKGROUND_RGB = (30, 37, 52)
ON_RGB = (255, 255, 255)
OFF_RGB = (64, 126, 201)
HEAD_FRAME = "head"        # REP 103: x forward, y left, z up
EYE_FRAMES = {eye: f"{eye}_eye" for eye in EYES}                   # the eye, no torsion
TORSION_FRAMES = {eye: f"{eye}_eye_torsion_frame" for eye in EYES}  # the eye as the agent sees it
# our head frame (x right, y down, z forward, docs/conventions.md) in REP 103's axes
HEAD_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
JOINT_NAMES = ("eyes_version", "eyes_tilt", "eyes_vergence", "left_eye_pan", "right_eye_pan",
               "eyes_cycloversion", "eyes_cyclovergence", "left_eye_torsion", "right_eye_torsion")


# --- drawing ------------------------------------------------------------------------------------
NO_EVENT = -1


def last_polarity(events: np.ndarray, width: int, height: int, into: np.ndarray | None = None) -> np.ndarray:
    """Per pixel (flat, row-major) the polarity of its latest event: 1 ON, 0 OFF, ``NO_EVENT``
    (``into``: the state so far, updated in place: events drawn packet by packet draw as one)."""
    state = np.full(width * height, NO_EVENT, np.int8) if into is None else into
    if len(events):
        pixel = events["y"].astype(np.int64) * width + events["x"].astype(np.int64)
        latest = np.full(width * height, -1, np.int64)
        np.maximum.at(latest, pixel, np.arange(len(events)))  # events are sorted by time
        drawn = np.flatnonzero(latest >= 0)
        state[drawn] = events["p"][latest[drawn]]
    return state


def draw_polarity(state: np.ndarray, width: int, height: int) -> np.ndarray:
    """The RGB image (height x width x 3, uint8) of ``last_polarity``: background where no
    event came, else the colour of the pixel's latest event's polarity."""
    palette = np.array([OFF_RGB, ON_RGB, BACKGROUND_RGB], np.uint8)  # index -1: the background
    return palette[state.astype(np.int64)].reshape(height, width, 3)


def accumulate_events(events: np.ndarray, width: int, height: int) -> np.ndarray:
    """Events drawn as one image: each pixel in the colour of its latest event's polarity
    (``ON_RGB``, ``OFF_RGB``), ``BACKGROUND_RGB`` where none came; as the Metavision SDK's and
    event_camera_renderer's time-slice images are."""
    return draw_polarity(last_polarity(events, width, height), width, height)


def camera_model(eye: str, t_us: int, width: int, height: int, calibrated: bool = True) -> CameraModel:
    """The eye's camera: the emulated DAVIS346's intrinsics (``geometry``) for a calibrated
    sensor of that size, else an uncalibrated one (camera matrix of zeros)."""
    known = calibrated and (width, height) == (SENSOR_WIDTH, SENSOR_HEIGHT)
    return CameraModel(eye, int(t_us), int(width), int(height), camera_matrix() if known else np.zeros((3, 3)))


@dataclass
class _EyeFrame:
    """One eye's image in the making: its frame index (None: none open) and the latest polarity
    per pixel; ``pending_empty``: the frame after the last one drawn, dark unless events come."""
    width: int
    height: int
    open: int | None = None
    pending_empty: int | None = None
    state: np.ndarray | None = None


class EventFrames:
    """Each eye's event packets -> an ``EventImage`` per frame period that holds events, plus one
    dark image for the first period without any after them (so a view goes dark when the eye
    sees nothing; longer silences make no images). An image is emitted once its eye's packets
    have passed its period's end; ``flush`` emits the one still open. The eye's ``CameraModel``
    comes once, at its first packet (``latched``), or else with every image (as ROS cameras
    publish it, so that a viewer that joins late has one)."""

    def __init__(self, period_us: int = FRAME_PERIOD_US, calibrated: bool = True, latched: bool = True):
        if int(period_us) <= 0:
            raise ValueError(f"frame period must be > 0 us, got {period_us}")
        self.period_us, self.calibrated, self.latched = int(period_us), calibrated, latched
        self.eyes: dict[str, _EyeFrame] = {}

    def take(self, message) -> list:
        if not isinstance(message, EventPacket):
            return []
        out = []
        eye = self.eyes.get(message.eye)
        if eye is None or (eye.width, eye.height) != (message.width, message.height):
            out += self.flush([message.eye]) if eye is not None else []
            eye = self.eyes[message.eye] = _EyeFrame(int(message.width), int(message.height))
            if self.latched:  # else one comes with each image
                out.append(camera_model(message.eye, message.t_start_us, eye.width, eye.height, self.calibrated))
        events = message.events
        frame = events["t"] // self.period_us
        starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1]]) if len(events) else np.array([], int)
        for begin, end in zip(starts, np.r_[starts[1:], len(events)]):  # one pass per frame period
            k = int(frame[begin])
            if eye.open is not None and k < eye.open:  # time went back: a new stream
                out += self._image(message.eye, eye, eye.open, eye.state)
                eye.open = None
            out += self._complete(message.eye, eye, k * self.period_us)
            if eye.open is None:
                eye.open, eye.state = k, None
                eye.pending_empty = None if eye.pending_empty == k else eye.pending_empty
            eye.state = last_polarity(events[begin:end], eye.width, eye.height, eye.state)
        return out + self._complete(message.eye, eye, int(message.t_end_us))

    def flush(self, eyes=None) -> list:
        """The images still open (at the end of a stream)."""
        out = []
        for name in (self.eyes if eyes is None else eyes):
            eye = self.eyes[name]
            if eye.open is not None:
                out += self._image(name, eye, eye.open, eye.state)
                eye.open, eye.pending_empty = None, None
        return out

    def _complete(self, name: str, eye: _EyeFrame, reached_us: int) -> list:
        """The images whose periods end at or before ``reached_us``, where the eye's stream is."""
        out = []
        if eye.open is not None and (eye.open + 1) * self.period_us <= reached_us:
            out += self._image(name, eye, eye.open, eye.state)
            eye.open, eye.pending_empty = None, eye.open + 1
        if eye.open is None and eye.pending_empty is not None and (eye.pending_empty + 1) * self.period_us <= reached_us:
            out += self._image(name, eye, eye.pending_empty, None)
            eye.pending_empty = None
        return out

    def _image(self, name: str, eye: _EyeFrame, k: int, state) -> list:
        t_us = (k + 1) * self.period_us
        if state is None:
            state = np.full(eye.width * eye.height, NO_EVENT, np.int8)
        image = EventImage(name, t_us, draw_polarity(state, eye.width, eye.height))
        if self.latched:
            return [image]
        return [camera_model(name, t_us, eye.width, eye.height, self.calibrated), image]


# --- the head's pose ----------------------------------------------------------------------------
def joint_positions_rad(version_deg: float, tilt_deg: float, vergence_deg: float,
                        cycloversion_deg: float, cyclovergence_deg: float) -> np.ndarray:
    """The angles of ``JOINT_NAMES`` in radians: the commanded gaze, each eye's pan, the torsion
    (Cs, Cg) and each eye's (paper Eq. 4)."""
    pans = eye_pans(version_deg, vergence_deg)
    torsions = eye_torsions(cycloversion_deg, cyclovergence_deg)
    return np.radians([version_deg, tilt_deg, vergence_deg, *pans, cycloversion_deg, cyclovergence_deg,
                       *torsions])


def quaternion_xyzw(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w, w >= 0) of a rotation matrix (Shepperd's method: from
    the largest of the four squared components, so no division by a small one)."""
    m = np.asarray(rotation, float)
    squares = 0.25 * (1 + np.array([m[0, 0] - m[1, 1] - m[2, 2], m[1, 1] - m[0, 0] - m[2, 2],
                                    m[2, 2] - m[0, 0] - m[1, 1], np.trace(m)]))
    i = int(np.argmax(squares))
    q = np.empty(4)
    q[i] = np.sqrt(squares[i])
    pairs = {0: ((1, m[0, 1] + m[1, 0]), (2, m[0, 2] + m[2, 0]), (3, m[2, 1] - m[1, 2])),
             1: ((0, m[0, 1] + m[1, 0]), (2, m[1, 2] + m[2, 1]), (3, m[0, 2] - m[2, 0])),
             2: ((0, m[0, 2] + m[2, 0]), (1, m[1, 2] + m[2, 1]), (3, m[1, 0] - m[0, 1])),
             3: ((0, m[2, 1] - m[1, 2]), (1, m[0, 2] - m[2, 0]), (2, m[1, 0] - m[0, 1]))}[i]
    for j, value in pairs:
        q[j] = value / (4 * q[i])
    q = q if q[3] >= 0 else -q
    return tuple(float(v) for v in q / np.linalg.norm(q))


def _transform(parent: str, child: str, translation, rotation) -> FrameTransform:
    return FrameTransform(parent, child, tuple(float(v) for v in translation), quaternion_xyzw(rotation))


def static_transforms(offset_deg: float = 0.0) -> tuple[FrameTransform, ...]:
    """Each camera on its eye (/tf_static): the left one as the eye, the right one rolled by the
    camera offset o about the optical axis (docs/conventions.md)."""
    return tuple(_transform(EYE_FRAMES[eye], FRAME_IDS[eye], (0.0, 0.0, 0.0), rot_z(np.radians(roll)))
                 for eye, roll in zip(EYES, (0.0, offset_deg)))


def eye_transforms(version_deg: float, tilt_deg: float, vergence_deg: float, cycloversion_deg: float,
                   cyclovergence_deg: float, baseline_m: float = BASELINE_M) -> tuple[FrameTransform, ...]:
    """The frames that move (/tf): each eye in the head (its centre; its Helmholtz gimbal of
    tilt and pan, optical axes x right, y down, z forward), and on each camera the torsion the
    agent applies (as an address remap: the eye as its encoder sees it)."""
    pans = eye_pans(version_deg, vergence_deg)
    torsions = eye_torsions(cycloversion_deg, cyclovergence_deg)
    out = []
    for eye, centre, pan in zip(EYES, eye_centres(baseline_m), pans):
        out.append(_transform(HEAD_FRAME, EYE_FRAMES[eye], HEAD_FROM_OPTICAL @ centre,
                              HEAD_FROM_OPTICAL @ eye_rotation(tilt_deg, pan)))
    for eye, torsion in zip(EYES, torsions):
        out.append(_transform(FRAME_IDS[eye], TORSION_FRAMES[eye], (0.0, 0.0, 0.0), rot_z(np.radians(torsion))))
    return tuple(out)


class HeadPose:
    """Joints (the commanded gaze) and TorsionCommands (the torsion applied) -> the head's
    ``HeadJointState`` and the eyes' ``EyeTransforms`` at each, once a gaze is known (torsion 0
    until a command comes). The static transforms come before the first (``offset_deg``: the
    right camera's roll), and again with every update unless ``latched``."""

    def __init__(self, offset_deg: float = 0.0, baseline_m: float = BASELINE_M, latched: bool = True):
        if not np.isfinite(offset_deg) or not (np.isfinite(baseline_m) and baseline_m > 0):
            raise ValueError(f"head geometry: offset {offset_deg} deg, baseline {baseline_m} m")
        self.offset_deg, self.baseline_m, self.latched = float(offset_deg), float(baseline_m), latched
        self.gaze: Joints | None = None
        self.torsion_deg = (0.0, 0.0)       # (Cs, Cg)
        self.static_sent = False

    def take(self, message) -> list:
        if isinstance(message, Joints):
            self.gaze = message
        elif isinstance(message, TorsionCommand):
            self.torsion_deg = (float(message.cycloversion), float(message.cyclovergence))
        else:
            return []
        if self.gaze is None:
            return []
        t_us = int(message.t_us)
        angles = (self.gaze.version, self.gaze.tilt, self.gaze.vergence, *self.torsion_deg)
        out = []
        if not (self.latched and self.static_sent):
            out.append(EyeTransforms(t_us, static_transforms(self.offset_deg), static=True))
            self.static_sent = True
        return out + [HeadJointState(t_us, JOINT_NAMES, tuple(map(float, joint_positions_rad(*angles)))),
                      EyeTransforms(t_us, eye_transforms(*angles, baseline_m=self.baseline_m))]


class Pictures:
    """``EventFrames`` and ``HeadPose`` of one stream of messages (a recording's)."""

    def __init__(self, offset_deg: float = 0.0, baseline_m: float = BASELINE_M, calibrated: bool = True,
                 period_us: int = FRAME_PERIOD_US):
        self.frames = EventFrames(period_us, calibrated)
        self.pose = HeadPose(offset_deg, baseline_m)

    def take(self, message) -> list:
        return self.frames.take(message) + self.pose.take(message)

    def flush(self) -> list:
        return self.frames.flush()
