"""Head and eye geometry: the conventions of docs/conventions.md in one place.

Head frame: right-handed, x right, y down, z forward (OpenCV). Eyes sit at x = -b/2 (left) and
+b/2 (right). Eye orientation is a Helmholtz gimbal ``R = Rx(T) @ Ry(theta) @ Rz(psi)``: tilt T
outer and common to both eyes, pan theta inner, torsion psi about the line of sight. Version P
and vergence V give ``theta_L = P + V/2``, ``theta_R = P - V/2``; torsion
``C_L = Cs - Cg/2``, ``C_R = Cs + Cg/2`` (paper Eq. 4). Listing's law in its binocular form L2
(paper Eq. 1) is ``Cs = -P*T/2``, ``Cg = V*T/2`` (radians), the small-angle form of exact
monocular Listing's law applied to each eye.

Angles are degrees at every public function; radians only inside the math.
"""

from __future__ import annotations

import numpy as np

BASELINE_M = 0.068  # iCub inter-ocular distance

# DAVIS346 geometry: 346 x 260 pixels, f ~ 114.5 px, principal point at the centre.
SENSOR_WIDTH = 346
SENSOR_HEIGHT = 260
FOCAL_PX = 114.5
PRINCIPAL_POINT = ((SENSOR_WIDTH - 1) / 2.0, (SENSOR_HEIGHT - 1) / 2.0)


def camera_matrix(focal_px: float = FOCAL_PX, principal_point=PRINCIPAL_POINT) -> np.ndarray:
    cx, cy = principal_point
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])


def rot_x(a_rad):
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a_rad):
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a_rad):
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def eye_rotation(tilt_deg: float, pan_deg: float, torsion_deg: float = 0.0) -> np.ndarray:
    """Helmholtz gimbal: columns are the eye's x, y, z (optical) axes in the head frame."""
    t, p, s = np.radians([tilt_deg, pan_deg, torsion_deg])
    return rot_x(t) @ rot_y(p) @ rot_z(s)


def helmholtz_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`eye_rotation`: (tilt, pan, torsion) in degrees."""
    tilt = np.arctan2(-R[1, 2], R[2, 2])
    pan = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    torsion = np.arctan2(-R[0, 1], R[0, 0])
    return tuple(float(v) for v in np.degrees([tilt, pan, torsion]))


def eye_pans(version_deg, vergence_deg):
    """Pan of the left and right eye (degrees) from version and vergence."""
    return version_deg + vergence_deg / 2.0, version_deg - vergence_deg / 2.0


def eye_torsions(cycloversion_deg, cyclovergence_deg):
    """Torsion of the left and right eye (paper Eq. 4)."""
    return cycloversion_deg - cyclovergence_deg / 2.0, cycloversion_deg + cyclovergence_deg / 2.0


def eye_centres(baseline_m: float = BASELINE_M) -> tuple[np.ndarray, np.ndarray]:
    return np.array([-baseline_m / 2, 0.0, 0.0]), np.array([baseline_m / 2, 0.0, 0.0])


def fixation_angles(point_m, baseline_m: float = BASELINE_M):
    """Version, tilt and vergence (degrees) that put head-frame point(s) on both optical axes.

    Tilt is the outer gimbal axis and leaves the eye centres (on the x axis) in place, so it
    brings the point into the eyes' horizontal plane; then each eye pans onto it. ``point_m``
    has shape (..., 3); each returned angle has shape (...).
    """
    point_m = np.asarray(point_m, dtype=float)
    x, y, z = point_m[..., 0], point_m[..., 1], point_m[..., 2]
    tilt = np.arctan2(-y, z)
    z_tilted = np.hypot(y, z)
    pan_left = np.arctan2(x + baseline_m / 2, z_tilted)
    pan_right = np.arctan2(x - baseline_m / 2, z_tilted)
    return (np.degrees((pan_left + pan_right) / 2), np.degrees(tilt),
            np.degrees(pan_left - pan_right))


def listing_rotation(gaze_direction) -> np.ndarray:
    """Exact monocular Listing's law: the rotation from primary position (straight ahead) to the
    gaze direction about an axis in Listing's plane (perpendicular to the primary direction)."""
    g = np.asarray(gaze_direction, dtype=float)
    g = g / np.linalg.norm(g)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, g)
    s = np.linalg.norm(axis)
    if s < 1e-15:
        return np.eye(3)
    axis /= s
    angle = np.arctan2(s, z @ g)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def listing_torsion_exact(pan_deg: float, tilt_deg: float) -> float:
    """Helmholtz torsion (degrees) that exact Listing's law assigns to an eye at (pan, tilt)."""
    gaze = eye_rotation(tilt_deg, pan_deg)[:, 2]
    return helmholtz_from_rotation(listing_rotation(gaze))[2]


def listing_l2(version_deg, tilt_deg, vergence_deg, offset_deg=0.0):
    """Paper Eq. 1 (L2), with the camera offset o folded in: (Cs, Cg) in degrees.

    ``Cs = -P*T/2``, ``Cg = V*T/2 - o`` (radians inside), broadcasting over arrays.
    """
    P, T, V = (np.radians(np.asarray(a, dtype=float)) for a in (version_deg, tilt_deg, vergence_deg))
    cycloversion = np.degrees(-P * T / 2)
    cyclovergence = np.degrees(V * T / 2) - offset_deg
    return cycloversion, cyclovergence


def vergence_for_depth(depth_m, baseline_m: float = BASELINE_M):
    """Vergence (degrees) to fixate a point straight ahead at a depth."""
    return np.degrees(2 * np.arctan(baseline_m / (2 * np.asarray(depth_m, dtype=float))))


def depth_for_vergence(vergence_deg, baseline_m: float = BASELINE_M):
    return baseline_m / (2 * np.tan(np.radians(np.asarray(vergence_deg, dtype=float)) / 2))
