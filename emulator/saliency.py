"""Saliency-driven saccade targets (paper §3.1, after AIM: attention by information maximization).

The saliency of a location is the self-information ``-sum_k log p(a_k)`` of the responses a_k of
a patch code there, with p estimated from the histogram of each response over the image. The
paper codes 10 x 10 patches of the 2x-downsampled binocular images with the learned GASSOM; we
code the same 10 x 10 patches, on the 2x-downsampled view of the plane from the head centre, with
the image's own leading principal components (a documented deviation, docs/departures.md: it is
computed once per scene instead of running the learned code for every saccade, and it keeps the
emulator free of the agent).
"""

from __future__ import annotations

import numpy as np

PATCH_PX = 10
N_COMPONENTS = 16
N_BINS = 64


def self_information(image: np.ndarray, patch_px: int = PATCH_PX,
                     n_components: int = N_COMPONENTS, n_bins: int = N_BINS) -> np.ndarray:
    """AIM self-information of every patch_px x patch_px patch (stride 1) of ``image``.

    Returns an array of shape (H - patch_px + 1, W - patch_px + 1).
    """
    windows = np.lib.stride_tricks.sliding_window_view(image, (patch_px, patch_px))
    rows, cols = windows.shape[:2]
    patches = windows.reshape(rows * cols, patch_px * patch_px).astype(np.float64)
    patches -= patches.mean(axis=1, keepdims=True)
    cov = patches.T @ patches / len(patches)
    _, vectors = np.linalg.eigh(cov)
    responses = patches @ vectors[:, ::-1][:, :n_components]
    info = np.zeros(len(patches))
    for k in range(responses.shape[1]):  # a loop over 16 components, not over pixels
        counts, edges = np.histogram(responses[:, k], bins=n_bins)
        bins = np.clip(np.searchsorted(edges, responses[:, k], side="right") - 1, 0, n_bins - 1)
        info -= np.log(counts[bins] / len(patches))
    return info.reshape(rows, cols)


def sample_target(saliency: np.ndarray, valid: np.ndarray, rng: np.random.Generator,
                  uniform_mix: float = 0.25) -> int:
    """Index of a target among candidates: softmax of standardized saliency, mixed with a
    uniform choice so that the whole gaze range keeps being visited."""
    s = saliency[valid]
    if s.size == 0:
        raise RuntimeError("no valid saccade target")
    z = (s - s.max()) / max(float(s.std()), 1e-9)
    p = (1 - uniform_mix) * np.exp(2.0 * z) / np.exp(2.0 * z).sum() + uniform_mix / s.size
    return int(np.flatnonzero(valid)[rng.choice(s.size, p=p / p.sum())])
