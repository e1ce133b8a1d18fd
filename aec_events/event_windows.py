"""Event windows (docs/event-path.md): software torsion as an address remap, then event-count
windows.

Torsion psi of an eye rotates its image about the principal point; for events this is a remap of
addresses, ``(u, v) -> (cos psi u + sin psi v, -sin psi u + cos psi v)`` with (u, v) relative to
the principal point (the renderer's convention: ``emulator.project`` agrees). The remapped events
of a window are counted per pixel, ON and OFF together (signed ON - OFF counts cancel over a
closed fixational path), and the count windows enter the frame path's scales and patches
unchanged (``input_vectors``). All torsion samples of a fixation are scored on the same events,
so they differ only in torsion ("paired").
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np

from .address_filter import FixationEvents
from .geometry import PRINCIPAL_POINT, SENSOR_HEIGHT, SENSOR_WIDTH, eye_torsions
from .input_vectors import WINDOW_PX


def remap_torsion(x, y, torsion_deg, principal_point=PRINCIPAL_POINT):
    """Addresses (float) that the pixels (x, y) take under eye torsion ``torsion_deg``.
    Broadcasts: x, y of shape (P,) with torsions (n, 1) give (n, P)."""
    a = np.radians(torsion_deg)
    c, s = np.cos(a), np.sin(a)
    u = np.asarray(x, dtype=np.float64) - principal_point[0]
    v = np.asarray(y, dtype=np.float64) - principal_point[1]
    return principal_point[0] + c * u + s * v, principal_point[1] - s * u + c * v


def pixel_counts(events: np.ndarray):
    """(x, y, count) of the pixels that fired: the remap then moves pixels, not events."""
    flat = events["y"].astype(np.int64) * SENSOR_WIDTH + events["x"]
    counts = np.bincount(flat, minlength=SENSOR_WIDTH * SENSOR_HEIGHT)
    pixels = np.flatnonzero(counts)
    return pixels % SENSOR_WIDTH, pixels // SENSOR_WIDTH, counts[pixels].astype(np.float32)


INTERPOLATIONS = ("nearest", "bilinear", "smooth")
SMOOTH_SIGMA_PX = 1.0


def count_image(events: np.ndarray) -> np.ndarray:
    """(260, 346) float32 event counts per pixel, ON and OFF together."""
    flat = events["y"].astype(np.int64) * SENSOR_WIDTH + events["x"]
    counts = np.bincount(flat, minlength=SENSOR_WIDTH * SENSOR_HEIGHT)
    return counts.astype(np.float32).reshape(SENSOR_HEIGHT, SENSOR_WIDTH)


def count_windows(events: np.ndarray, centre_px, torsions_deg, window_px: int = WINDOW_PX,
                  principal_point=PRINCIPAL_POINT, interpolation: str = "smooth") -> np.ndarray:
    """(n, window, window) float32 event counts of the window centred at ``centre_px`` (before
    torsion), for each of n torsions: events and centre are remapped together, so the window
    follows its target as the eye turns about its line of sight. A remapped address falls
    between pixels (docs/departures.md compares the three ways of counting it):
    ``nearest``: each fired pixel's count moves to the pixel closest to its remapped address (a
    moire of holes and doubles that biases the reward towards small torsion); ``bilinear``: each
    window pixel takes the counts at its source address, bilinearly interpolated (one affine
    warp of the count image per torsion), sharpest where window pixels fall on sensor pixels, so
    the reward peaks at zero torsion; ``smooth`` (default): the count image smoothed by a
    Gaussian of ``SMOOTH_SIGMA_PX`` and warped with cubic interpolation, nearly band-limited, so
    every torsion sees the same sharpness."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    torsions = np.asarray(torsions_deg, dtype=np.float64).reshape(-1)
    if interpolation in ("bilinear", "smooth"):
        image = count_image(events)
        if interpolation == "smooth":
            import cv2
            image = cv2.GaussianBlur(image, (0, 0), SMOOTH_SIGMA_PX)
        return _warped_windows(image, centre_px, torsions, window_px, principal_point,
                               "cubic" if interpolation == "smooth" else "linear")
    n = len(torsions)
    out = np.zeros(n * window_px * window_px, np.float32)
    x, y, counts = pixel_counts(events)
    if len(x):
        xr, yr = remap_torsion(x, y, torsions[:, None], principal_point)
        cx, cy = remap_torsion(centre_px[0], centre_px[1], torsions[:, None], principal_point)
        half = (window_px - 1) / 2.0
        col = np.rint(xr - (cx - half)).astype(np.int64)
        row = np.rint(yr - (cy - half)).astype(np.int64)
        keep = (col >= 0) & (col < window_px) & (row >= 0) & (row < window_px)
        index = (np.arange(n)[:, None] * window_px + row) * window_px + col
        out += np.bincount(index[keep], weights=np.broadcast_to(counts, keep.shape)[keep],
                           minlength=len(out)).astype(np.float32)
    return out.reshape(n, window_px, window_px)


def _warped_windows(image: np.ndarray, centre_px, torsions_deg, window_px: int, principal_point,
                    kernel: str = "linear") -> np.ndarray:
    """Window pixel (col, row) sits at remapped address origin + (col, row); its source address
    is the inverse rotation of that about the principal point: one affine map per torsion."""
    import cv2
    px, py = principal_point
    half = (window_px - 1) / 2.0
    cxr, cyr = remap_torsion(centre_px[0], centre_px[1], torsions_deg, principal_point)
    out = np.empty((len(torsions_deg), window_px, window_px), np.float32)
    for i, a in enumerate(np.radians(torsions_deg)):  # one small warp per torsion sample
        c, s = np.cos(a), np.sin(a)
        ox, oy = cxr[i] - half - px, cyr[i] - half - py
        source = np.array([[c, -s, px + c * ox - s * oy], [s, c, py + s * ox + c * oy]])
        out[i] = cv2.warpAffine(image, source, (window_px, window_px),
                                flags={"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}[kernel]
                                | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out


def event_windows(fixation: FixationEvents, pre_torsions: tuple, post_torsions: tuple,
                  principal_point=PRINCIPAL_POINT, post_slice_us: int | None = None,
                  interpolation: str = "smooth") -> np.ndarray:
    """(4, n, 110, 110) windows [L pre, L post, R pre, R post] of one fixation, for n torsion
    samples per eye: ``pre_torsions = (C_L, C_R)`` at the pre-saccadic gaze, ``post_torsions``
    at the target; each a length-n array in degrees. With ``post_slice_us``, sample i sees
    only the i-th post-saccadic slice (the unpaired alternative); otherwise every sample sees
    all post-saccadic events."""
    pp = principal_point
    counts = partial(count_windows, principal_point=pp, interpolation=interpolation)
    posts = []
    for events, torsions in ((fixation.post_left, post_torsions[0]), (fixation.post_right, post_torsions[1])):
        if post_slice_us is None:
            posts.append(counts(events, pp, torsions))
        else:
            index = (events["t"] - fixation.post_start_us) // post_slice_us
            posts.append(np.concatenate([counts(events[index == i], pp, [a])
                                         for i, a in enumerate(np.ravel(torsions))]))
    return np.stack([
        counts(fixation.pre_left, fixation.target_left_px, pre_torsions[0]),
        posts[0],
        counts(fixation.pre_right, fixation.target_right_px, pre_torsions[1]),
        posts[1],
    ])


def command_torsions(commands) -> tuple[tuple, tuple]:
    """Eq. 4 for a fixation's torsion commands: ((C_L, C_R) at the pre-saccadic gaze,
    (C_L, C_R) at the new one), each a length-n array in degrees."""
    pre = eye_torsions(np.array([c.pre_cycloversion for c in commands]),
                       np.array([c.pre_cyclovergence for c in commands]))
    post = eye_torsions(np.array([c.cycloversion for c in commands]),
                        np.array([c.cyclovergence for c in commands]))
    return pre, post


def fixation_windows(fixation: FixationEvents, commands, post_slice_us: int | None = None,
                     interpolation: str = "smooth") -> np.ndarray:
    """(4, n, 110, 110) count windows [L pre, L post, R pre, R post] of one fixation's events
    for its n torsion commands (``event_windows``)."""
    pre, post = command_torsions(commands)
    return event_windows(fixation, pre, post, post_slice_us=post_slice_us, interpolation=interpolation)


class EventScoring:
    """How the events path scores one fixation's buffers against its torsion commands, for every
    runner: an event-driven ``encoder`` (``streams``) takes the buffers themselves; a dense one
    codes their count windows (``fixation_windows``). The Rewards are stamped at the end of the
    post-saccadic window. ``seconds["windows"]``: time spent making count windows."""

    def __init__(self, encoder, post_window_us: int, streams: bool = False,
                 post_slice_us: int | None = None, interpolation: str = "smooth"):
        self.encoder, self.post_window_us, self.streams = encoder, post_window_us, streams
        self.post_slice_us, self.interpolation = post_slice_us, interpolation
        self.seconds = {"windows": 0.0}

    def score(self, fixation: FixationEvents, commands) -> list:
        encoded = fixation
        if not self.streams:
            t0 = time.perf_counter()
            encoded = fixation_windows(fixation, commands, self.post_slice_us, self.interpolation)
            self.seconds["windows"] += time.perf_counter() - t0
        return self.encoder.score(encoded, commands, fixation.post_start_us + self.post_window_us)

