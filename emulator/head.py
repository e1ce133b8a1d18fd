"""The iCub-like head (docs/conventions.md): version, tilt, vergence, motor noise, camera offset.

The head is commanded in (P, T, V); the eyes go to the command plus motor noise
N(0, sigma) per angle (paper §4.3), while the agent only sees the command (efference copy).
The right camera sits rotated by ``offset_deg`` about its optical axis relative to the left
(the paper's orientation offset): its effective torsion is C_R + o.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aec_events.geometry import BASELINE_M, eye_centres, eye_pans, eye_rotation, eye_torsions


@dataclass(frozen=True)
class Gaze:
    """Version, tilt, vergence in degrees."""
    version: float
    tilt: float
    vergence: float

    def as_array(self) -> np.ndarray:
        return np.array([self.version, self.tilt, self.vergence])


def eye_poses(gaze: Gaze, cycloversion: float, cyclovergence: float, offset_deg: float = 0.0,
              baseline_m: float = BASELINE_M):
    """((R_left, c_left), (R_right, c_right)): eye rotations and centres in the head frame."""
    pan_left, pan_right = eye_pans(gaze.version, gaze.vergence)
    torsion_left, torsion_right = eye_torsions(cycloversion, cyclovergence)
    c_left, c_right = eye_centres(baseline_m)
    return ((eye_rotation(gaze.tilt, pan_left, torsion_left), c_left),
            (eye_rotation(gaze.tilt, pan_right, torsion_right + offset_deg), c_right))


class Head:
    """Turns commanded gaze into actual gaze (motor noise), with its own random stream."""

    def __init__(self, motor_noise_deg: float = 0.0, offset_deg: float = 0.0,
                 baseline_m: float = BASELINE_M, rng: np.random.Generator | None = None):
        if not np.isfinite(motor_noise_deg) or motor_noise_deg < 0:
            raise ValueError(f"motor noise must be a finite angle >= 0, got {motor_noise_deg}")
        if not np.isfinite(offset_deg):
            raise ValueError(f"camera offset must be a finite angle, got {offset_deg}")
        self.motor_noise_deg = float(motor_noise_deg)
        self.offset_deg = float(offset_deg)
        self.baseline_m = baseline_m
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def actual(self, commanded: Gaze) -> Gaze:
        if self.motor_noise_deg == 0:
            return commanded
        noise = self.rng.normal(0.0, self.motor_noise_deg, 3)
        return Gaze(*(commanded.as_array() + noise))

    def poses(self, gaze: Gaze, cycloversion: float, cyclovergence: float):
        return eye_poses(gaze, cycloversion, cyclovergence, self.offset_deg, self.baseline_m)
