"""The iCub-like head (docs/conventions.md): version, tilt, vergence, motor noise, camera offset.

The head is commanded in (P, T, V); the eyes go to the command plus motor noise
N(0, sigma) per angle (paper §4.3), while the agent only sees the command (efference copy).
The right camera sits rotated by ``offset_deg`` about its optical axis relative to the left
(the paper's orientation offset): its effective torsion is C_R + o. The offset and the
baseline may change during a run (re-calibration): ``HeadChange``s, each in force from its
fixation on, applied by ``at_fixation``.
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


@dataclass(frozen=True)
class HeadChange:
    """The head's geometry from fixation ``fixation`` on: the right camera's offset (deg) and
    the interocular baseline (m)."""
    fixation: int
    offset_deg: float
    baseline_m: float


def _check_geometry(offset_deg: float, baseline_m: float) -> None:
    if not np.isfinite(offset_deg):
        raise ValueError(f"camera offset must be a finite angle, got {offset_deg}")
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise ValueError(f"baseline must be a finite length > 0 m, got {baseline_m}")


class Head:
    """Turns commanded gaze into actual gaze (motor noise), with its own random stream.
    ``changes``: the geometry from given fixations on; ``at_fixation(k)`` puts the head in the
    geometry of fixation k (a function of k alone, so a worker, a resumed run and the learner
    agree)."""

    def __init__(self, motor_noise_deg: float = 0.0, offset_deg: float = 0.0,
                 baseline_m: float = BASELINE_M, rng: np.random.Generator | None = None,
                 changes: tuple[HeadChange, ...] = ()):
        if not np.isfinite(motor_noise_deg) or motor_noise_deg < 0:
            raise ValueError(f"motor noise must be a finite angle >= 0, got {motor_noise_deg}")
        for geometry in ((offset_deg, baseline_m), *((c.offset_deg, c.baseline_m) for c in changes)):
            _check_geometry(*geometry)
        self.motor_noise_deg = float(motor_noise_deg)
        self.offset_deg = float(offset_deg)
        self.baseline_m = float(baseline_m)
        self.initial = HeadChange(0, self.offset_deg, self.baseline_m)
        self.changes = tuple(sorted(changes, key=lambda c: c.fixation))
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def at_fixation(self, k: int) -> None:
        """The geometry in force at fixation k: the latest change at or before it."""
        geometry = self.initial
        for change in self.changes:
            if change.fixation <= k:
                geometry = change
        self.offset_deg, self.baseline_m = geometry.offset_deg, geometry.baseline_m

    def actual(self, commanded: Gaze) -> Gaze:
        if self.motor_noise_deg == 0:
            return commanded
        noise = self.rng.normal(0.0, self.motor_noise_deg, 3)
        return Gaze(*(commanded.as_array() + noise))

    def poses(self, gaze: Gaze, cycloversion: float, cyclovergence: float):
        return eye_poses(gaze, cycloversion, cyclovergence, self.offset_deg, self.baseline_m)
