"""Eye movements that make events (docs/event-path.md): fixational motion and main-sequence saccades.

An event camera sees nothing of a still scene, so during a fixation the eyes make a small
conjugate fixational movement: here a closed circle of ``radius_px`` (about 2 px at the fovea)
in ``subframes`` steps, identical in every slice, so that edges of every orientation fire and
the slices of a fixation differ only by sensor noise (they are "paired"). A saccade follows
the main sequence, duration 21 ms + 2.2 ms/deg (Baloh et al.; Carpenter), with a
minimum-jerk position profile, sampled finely enough that no image point moves more than
``max_step_px`` between two sub-frames.
"""

from __future__ import annotations

import numpy as np

from aec_events.geometry import FOCAL_PX, eye_pans

from .head import Gaze

MIN_JERK_PEAK_SPEED = 1.875  # peak of d/dtau (10 tau^3 - 15 tau^4 + 6 tau^5)


def fixational_offsets_deg(radius_px: float = 2.0, subframes: int = 16,
                           focal_px: float = FOCAL_PX) -> np.ndarray:
    """(subframes + 1, 2) version and tilt offsets (deg) around a closed circle: the first
    row is the starting pose, the last returns to it."""
    phase = 2 * np.pi * np.arange(subframes + 1) / subframes
    radius_deg = np.degrees(radius_px / focal_px)
    return radius_deg * np.stack([np.cos(phase), np.sin(phase)], -1)


def saccade_duration_us(amplitude_deg: float) -> int:
    """Main sequence: 21 ms + 2.2 ms per degree."""
    return int(round((21.0 + 2.2 * float(amplitude_deg)) * 1000))


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def saccade_amplitude_deg(start: Gaze, end: Gaze) -> float:
    """The larger rotation of the two eyes (pan and tilt together), in degrees."""
    pans0 = np.array(eye_pans(start.version, start.vergence))
    pans1 = np.array(eye_pans(end.version, end.vergence))
    return float(np.max(np.hypot(pans1 - pans0, end.tilt - start.tilt)))


def saccade_path(start: Gaze, end: Gaze, max_step_px: float = 1.0, extent_px: float = 0.0,
                 focal_px: float = FOCAL_PX):
    """Gazes (n + 1, 3) and times (n + 1, us from onset) of a saccade from ``start`` to ``end``.

    An image point at ``extent_px`` from the principal point moves (1 + (extent/f)^2) times
    faster than the centre under a rotation, so the sub-frame count covers the farthest
    pixel emulated; the peak speed of the minimum-jerk profile is 1.875 x the mean.
    """
    amplitude = saccade_amplitude_deg(start, end)
    duration = saccade_duration_us(amplitude)
    stretch = 1.0 + (extent_px / focal_px) ** 2
    peak_step_px = MIN_JERK_PEAK_SPEED * np.radians(amplitude) * focal_px * stretch
    n = max(int(np.ceil(peak_step_px / max_step_px)), 1)
    tau = np.arange(n + 1) / n
    a, b = start.as_array(), end.as_array()
    gazes = a + minimum_jerk(tau)[:, None] * (b - a)
    times = np.round(tau * duration).astype(np.int64)
    return gazes, times
