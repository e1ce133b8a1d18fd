"""Input vectors of the perceptual representation (paper §3.2, Eq. 2).

Each 110 x 110 window yields two 55 x 55 sub-windows: coarse (the window downsampled x2) and fine
(its central 55 x 55). Each sub-window is cut into 10 x 10 patches at stride 5 (100 per scale).
At each scale and patch the four parts [L_pre; L_post; R_pre; R_post] are each normalized to zero
mean and unit variance and concatenated into x in R^400, which the GASSOM sees at unit norm.
A flat part (no contrast) becomes zero instead of NaN; a flat patch has zero error.
"""

from __future__ import annotations

import cv2
import numpy as np

WINDOW_PX = 110
SUB_WINDOW_PX = 55
PATCH_PX = 10
PATCH_STRIDE_PX = 5
PATCHES_PER_SCALE = ((SUB_WINDOW_PX - PATCH_PX) // PATCH_STRIDE_PX + 1) ** 2  # 100
INPUT_DIM = 4 * PATCH_PX * PATCH_PX  # 400
SCALES = ("coarse", "fine")
_EPS = 1e-6


def sub_windows(window: np.ndarray) -> dict[str, np.ndarray]:
    """Coarse and fine 55 x 55 sub-windows of windows (..., 110, 110)."""
    h, w = window.shape[-2:]
    if (h, w) != (WINDOW_PX, WINDOW_PX):
        raise ValueError(f"windows must be {WINDOW_PX} x {WINDOW_PX}, got {h} x {w}")
    flat = window.reshape(-1, h, w)
    coarse = np.stack([cv2.resize(win, (SUB_WINDOW_PX, SUB_WINDOW_PX), interpolation=cv2.INTER_AREA)
                       for win in flat]).reshape(*window.shape[:-2], SUB_WINDOW_PX, SUB_WINDOW_PX)
    start = (WINDOW_PX - SUB_WINDOW_PX) // 2
    fine = window[..., start:start + SUB_WINDOW_PX, start:start + SUB_WINDOW_PX]
    return {"coarse": coarse, "fine": fine}


def patches(sub_window: np.ndarray) -> np.ndarray:
    """(..., 55, 55) -> (..., 100, 100): the 10 x 10 patches at stride 5, flattened."""
    view = np.lib.stride_tricks.sliding_window_view(sub_window, (PATCH_PX, PATCH_PX), axis=(-2, -1))
    view = view[..., ::PATCH_STRIDE_PX, ::PATCH_STRIDE_PX, :, :]
    lead = view.shape[:-4]
    return view.reshape(*lead, PATCHES_PER_SCALE, PATCH_PX * PATCH_PX)


def standardize(parts: np.ndarray) -> np.ndarray:
    """Zero mean, unit variance along the last axis; a flat part becomes 0."""
    parts = parts - parts.mean(axis=-1, keepdims=True)
    std = parts.std(axis=-1, keepdims=True)
    return np.divide(parts, std, out=np.zeros_like(parts), where=std > _EPS)


def unit_norm(x: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > _EPS)


def scale_parts(window: np.ndarray) -> dict[str, np.ndarray]:
    """Standardized patches of windows (..., 110, 110): {scale: (..., 100, 100)}."""
    subs = sub_windows(np.asarray(window, dtype=np.float32))
    return {scale: standardize(patches(subs[scale])) for scale in SCALES}


def input_vectors(left_pre, left_post, right_pre, right_post) -> dict[str, np.ndarray]:
    """Eq. 2 for windows that broadcast against each other, e.g. pre (110, 110) and post
    (n, 110, 110): returns {scale: (..., 100, 400) float32 unit-norm vectors}.

    Each distinct window is cut and standardized once: a window shared by all samples (e.g.
    pre-saccadic windows seen at the policy mean) is broadcast, not recomputed per sample.
    """
    parts = [scale_parts(w) for w in (left_pre, left_post, right_pre, right_post)]
    out = {}
    for scale in SCALES:
        x = np.concatenate(np.broadcast_arrays(*(p[scale] for p in parts)), axis=-1)
        # A standardized part has squared norm 100, a flat one 0: the norm needs no second pass.
        n_live = sum(np.broadcast_to((p[scale] != 0).any(axis=-1, keepdims=True), x.shape[:-1] + (1,))
                     for p in parts)
        scale_factor = np.divide(1.0, np.sqrt(n_live * PATCH_PX * PATCH_PX, dtype=np.float32),
                                 out=np.zeros(n_live.shape, np.float32), where=n_live > 0)
        x *= scale_factor
        out[scale] = x
    return out
