"""Binocular alignment on recorded events (paper §4.2.3, Fig. 10): anaglyphs of the two eyes'
post-saccadic event-count windows without and with the learned torsion, and the orientation
offset left between them, measured from the events themselves.

The residual offset of one fixation is the extra rotation of the right eye's window that best
correlates it with the left one's (searched over ``angles_deg``): about -o, the rotation that
undoes the camera offset o, with no torsion control; about 0 once cyclovergence cancels it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .input_vectors import WINDOW_PX
from .event_windows import count_windows
from .geometry import PRINCIPAL_POINT

SEARCH_DEG = np.arange(-20.0, 20.01, 0.25)


def recorded_fixations(recording, fixations: int, config) -> list:
    """(post-saccadic gaze, FixationEvents) of the first saccades of a recording."""
    from .recording import RecordedSensor
    from .build import build_address_filter
    sensor = RecordedSensor(recording, loop=False)
    address_filter = build_address_filter(config)
    out = []
    for _ in range(fixations):
        try:
            delivery = sensor.deliver()
        except ValueError:  # the recording ended
            break
        for message in delivery.messages:
            address_filter.handle(message)
        out.append((delivery.joints_post.as_array(), address_filter.fixation_events()))
    return out


def _normalized(windows: np.ndarray) -> np.ndarray:
    flat = windows.reshape(len(windows), -1)
    flat = flat - flat.mean(1, keepdims=True)
    return flat / (np.linalg.norm(flat, axis=1, keepdims=True) + 1e-12)


def residual_offset_deg(buffers, left_deg: float, right_deg: float, interpolation: str = "bilinear",
                        angles_deg=SEARCH_DEG) -> float:
    """The rotation of the right window, on top of ``right_deg``, that best matches the left."""
    left = _normalized(count_windows(buffers.post_left, PRINCIPAL_POINT, [left_deg], interpolation=interpolation))
    right = _normalized(count_windows(buffers.post_right, PRINCIPAL_POINT, right_deg + np.asarray(angles_deg),
                                      interpolation=interpolation))
    return float(np.asarray(angles_deg)[np.argmax(right @ left[0])])


def _run_config(policy):
    """The config the policy was trained with (its address filter and event counting)."""
    from .config import TrainConfig
    return TrainConfig.from_dict({k: v for k, v in policy.config.items() if k != "recording"})


def alignment(policy, recording, fixations: int = 20, interpolation: str | None = None) -> dict:
    """Residual orientation offsets (deg) per fixation, without torsion and with the policy's;
    events counted as in training unless ``interpolation`` says otherwise."""
    config = _run_config(policy)
    interpolation = interpolation or config.event_interpolation
    before, after = [], []
    for state, buffers in recorded_fixations(recording, fixations, config):
        cs = float(policy.cycloversion(*state))
        cg = float(policy.cyclovergence(*state))
        before.append(residual_offset_deg(buffers, 0.0, 0.0, interpolation))
        after.append(residual_offset_deg(buffers, cs - cg / 2, cs + cg / 2, interpolation))
    return {"fixations": len(before), "before_deg": before, "after_deg": after,
            "before_median_deg": float(np.median(before)), "after_median_deg": float(np.median(after))}


def plot_anaglyphs(policy, recording, path, fixations: int = 3, interpolation: str | None = None) -> None:
    """Red = left, cyan = right event counts of the post-saccadic window, and |left - right|,
    without torsion control (top) and with the learned torsion (bottom), per fixation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    config = _run_config(policy)
    interpolation = interpolation or config.event_interpolation
    shown = recorded_fixations(recording, fixations, config)
    fig, axes = plt.subplots(2, 2 * len(shown), figsize=(4.2 * len(shown), 5.4), squeeze=False)
    for j, (state, buffers) in enumerate(shown):
        cs, cg = float(policy.cycloversion(*state)), float(policy.cyclovergence(*state))
        for i, (left_deg, right_deg, label) in enumerate(((0.0, 0.0, "no torsion control"),
                                                          (cs - cg / 2, cs + cg / 2, "learned torsion"))):
            lw = count_windows(buffers.post_left, PRINCIPAL_POINT, [left_deg], interpolation=interpolation)[0]
            rw = count_windows(buffers.post_right, PRINCIPAL_POINT, [right_deg], interpolation=interpolation)[0]
            offset = residual_offset_deg(buffers, left_deg, right_deg, interpolation)
            draw_anaglyph(axes[i, 2 * j], axes[i, 2 * j + 1], lw, rw,
                          f"{label}\nresidual offset {offset:+.2f} deg")
        axes[1, 2 * j].set_xlabel(f"P {state[0]:.1f}, T {state[1]:.1f}, V {state[2]:.1f} deg; "
                                  f"Cg {cg:+.2f}", fontsize=8)
    fig.suptitle(f"post-saccadic event counts ({WINDOW_PX} px window), red = left, cyan = right")
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)


def draw_anaglyph(ax_anaglyph, ax_difference, left: np.ndarray, right: np.ndarray, title: str) -> float:
    """Red = left, cyan = right (both scaled by their 99th percentile) on one axes, |left - right|
    on the other; the mean of |left - right| at that scale."""
    scale = max(np.percentile(left, 99), np.percentile(right, 99), 1e-9)
    left, right = np.clip(left / scale, 0, 1), np.clip(right / scale, 0, 1)
    difference = np.abs(left - right)
    ax_anaglyph.imshow(np.stack([left, right, right], -1))
    ax_difference.imshow(difference, cmap="gray", vmin=0, vmax=1)
    ax_anaglyph.set_title(title, fontsize=8)
    ax_difference.set_title("|left - right|", fontsize=8)
    for ax in (ax_anaglyph, ax_difference):
        ax.set_xticks([])
        ax.set_yticks([])
    return float(difference.mean())
