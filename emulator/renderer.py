"""Exact perspective images of the scene plane at DAVIS346 geometry (docs/conventions.md).

A plane maps to each eye's image by a homography ``H = K R^T [A - c]`` (texture pixels to image
pixels), so an image or a window of it is one ``cv2.warpPerspective``. Torsion is part of the eye
rotation ``R = Rx(T) Ry(theta) Rz(psi)``: for a pinhole camera this is the rotation of the image
about the principal point, i.e. the paper's software torsion. ``project`` uses the same matrices,
so a point lands where the renderer draws it.
"""

from __future__ import annotations

import cv2
import numpy as np

from aec_events.geometry import (BASELINE_M, FOCAL_PX, PRINCIPAL_POINT, SENSOR_HEIGHT,
                                 SENSOR_WIDTH, camera_matrix)

from .head import Gaze, eye_poses
from .scene import Scene


def plane_homography(scene: Scene, rotation: np.ndarray, centre_m: np.ndarray,
                     K: np.ndarray) -> np.ndarray:
    """Texture pixel (homogeneous) -> image pixel (homogeneous) for one eye."""
    A = scene.plane_to_head().copy()
    A[:, 2] -= centre_m
    return K @ rotation.T @ A


def render(scene: Scene, rotation: np.ndarray, centre_m: np.ndarray, origin_px=(0.0, 0.0),
           size_px=(SENSOR_WIDTH, SENSOR_HEIGHT), K: np.ndarray | None = None,
           texture: np.ndarray | None = None) -> np.ndarray:
    """Image (float32, linear intensity in [0, 1]) of the plane, or of a window of it whose
    top-left pixel sits at ``origin_px`` (x, y) of the full image; size is (width, height).
    ``texture`` replaces the scene's own (e.g. its log texture, for a DVS)."""
    K = camera_matrix() if K is None else K
    shift = np.array([[1.0, 0.0, -origin_px[0]], [0.0, 1.0, -origin_px[1]], [0.0, 0.0, 1.0]])
    H = shift @ plane_homography(scene, rotation, centre_m, K)
    texture = scene.texture if texture is None else texture
    width, height = int(size_px[0]), int(size_px[1])
    if not _every_ray_meets_the_plane(H, width, height):
        return _render_beyond_the_plane(texture, H, width, height)
    return cv2.warpPerspective(texture, H, (width, height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT_101)


# farther than this many texels the plane is sky: OpenCV's border arithmetic overflows on rays
# that run nearly parallel to the plane (they read memory outside the texture)
MAX_TEXEL_COORDINATE = 1e5


def _image_to_texture(H: np.ndarray, x, y):
    """Homogeneous texture coordinates (X, Y, W) of image pixels (x, y), with W > 0 where the
    pixel's ray meets the plane in front of the eye (the principal ray's side)."""
    inverse = np.linalg.inv(H)
    inverse *= np.sign(inverse[2] @ [PRINCIPAL_POINT[0], PRINCIPAL_POINT[1], 1.0]) or 1.0
    return tuple(inverse[i, 0] * x + inverse[i, 1] * y + inverse[i, 2] for i in range(3))


def _meets_the_plane(X, Y, W):
    """Where the ray meets the plane in front, nearer than MAX_TEXEL_COORDINATE texels."""
    return (W > 0) & (np.maximum(np.abs(X), np.abs(Y)) < MAX_TEXEL_COORDINATE * W)


def _every_ray_meets_the_plane(H: np.ndarray, width: int, height: int) -> bool:
    """W is affine in the pixel coordinates, so its least value over the image and the farthest
    texture point are at a corner."""
    x = np.array([0.0, width - 1.0, 0.0, width - 1.0])
    y = np.array([0.0, 0.0, height - 1.0, height - 1.0])
    return bool(_meets_the_plane(*_image_to_texture(H, x, y)).all())


def _render_beyond_the_plane(texture: np.ndarray, H: np.ndarray, width: int, height: int) -> np.ndarray:
    """``render`` where some rays miss the plane (wide field, eccentric gaze): those pixels see a
    uniform sky (the texture's mean); the others the reflected texture, as ``warpPerspective``."""
    x = np.arange(width, dtype=np.float32)[None, :]
    y = np.arange(height, dtype=np.float32)[:, None]
    X, Y, W = _image_to_texture(H.astype(np.float32), x, y)   # (height, width) each
    meets = _meets_the_plane(X, Y, W)
    np.copyto(W, 1.0, where=~meets)
    maps = []
    for coordinate, size in ((X, texture.shape[1]), (Y, texture.shape[0])):
        coordinate /= W
        period = np.float32(2.0 * max(size - 1, 1))     # reflect-101, as the border mode above
        np.mod(coordinate, period, out=coordinate)
        np.copyto(coordinate, period - coordinate, where=coordinate > size - 1)
        np.copyto(coordinate, -2.0, where=~meets)
        maps.append(coordinate)
    return cv2.remap(texture, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float(texture.mean()))


def render_window(scene: Scene, rotation, centre_m, window_centre_px, window_px: int = 110,
                  K: np.ndarray | None = None) -> np.ndarray:
    """The ``window_px`` square window whose centre is at pixel ``window_centre_px`` (x, y)."""
    half = (window_px - 1) / 2.0
    origin = (window_centre_px[0] - half, window_centre_px[1] - half)
    return render(scene, rotation, centre_m, origin, (window_px, window_px), K)


def render_fixation_windows(head, fixation, commands, window_px: int = 110) -> np.ndarray:
    """(4, n, window, window) intensity windows [L pre, L post, R pre, R post] of one fixation
    for its n torsion commands (the frames input): the pre-saccadic ones at the target's image
    in each eye, seen with the command's pre-saccadic torsion, the post-saccadic ones at the
    fovea, seen with its torsion. ``head``: an ``emulator.Head``; ``fixation``: the schedule's
    ``Fixation``; ``commands``: objects with ``cycloversion``, ``cyclovergence``,
    ``pre_cycloversion`` and ``pre_cyclovergence`` in degrees (``TorsionCommand``)."""
    scene, target = fixation.scene, fixation.target_m
    windows = np.empty((4, len(commands), window_px, window_px), np.float32)
    for i, c in enumerate(commands):  # one warp per sample, eye and phase: small images, no pixel loop
        (R_l, c_l), (R_r, c_r) = head.poses(fixation.pre_actual, c.pre_cycloversion, c.pre_cyclovergence)
        windows[0, i] = render_window(scene, R_l, c_l, project_to_eye(target, R_l, c_l), window_px)
        windows[2, i] = render_window(scene, R_r, c_r, project_to_eye(target, R_r, c_r), window_px)
        (R_l, c_l), (R_r, c_r) = head.poses(fixation.post_actual, c.cycloversion, c.cyclovergence)
        windows[1, i] = render_window(scene, R_l, c_l, PRINCIPAL_POINT, window_px)
        windows[3, i] = render_window(scene, R_r, c_r, PRINCIPAL_POINT, window_px)
    return windows


def project_to_eye(points_m, rotation, centre_m, K: np.ndarray | None = None) -> np.ndarray:
    """Pixel (x, y) of head-frame points (..., 3) in one eye; NaN behind the eye."""
    K = camera_matrix() if K is None else K
    cam = (np.asarray(points_m, dtype=float) - centre_m) @ rotation  # = R^T (p - c), row-wise
    pix = cam @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pix[..., :2] / pix[..., 2:3]
    uv[cam[..., 2] <= 0] = np.nan
    return uv


def project(points_m, version_deg, tilt_deg, vergence_deg, cycloversion_deg=0.0,
            cyclovergence_deg=0.0, offset_deg=0.0, baseline_m=BASELINE_M, focal_px=FOCAL_PX,
            principal_point=PRINCIPAL_POINT):
    """Pixel coordinates (..., 2) of head-frame points (..., 3) in the left and right eye.

    Same matrices as the renderer: consistent with what it draws to a fraction of a pixel.
    """
    angles = np.array([version_deg, tilt_deg, vergence_deg, cycloversion_deg, cyclovergence_deg,
                       offset_deg], dtype=float)
    if not np.all(np.isfinite(angles)):
        raise ValueError(f"project: angles must be finite, got {angles.tolist()}")
    K = camera_matrix(focal_px, principal_point)
    (R_l, c_l), (R_r, c_r) = eye_poses(Gaze(version_deg, tilt_deg, vergence_deg),
                                       cycloversion_deg, cyclovergence_deg, offset_deg, baseline_m)
    return project_to_eye(points_m, R_l, c_l, K), project_to_eye(points_m, R_r, c_r, K)
