"""DVS pixel model: linear-intensity frames to DAVIS346-style address events (DESIGN §8).

Each pixel compares its log intensity with a memorized reference level and emits an ON (OFF)
event each time the difference reaches +theta_on (-theta_off); the reference then moves by one
threshold, so a rise of k thresholds gives exactly k events (v2e's and ESIM's model). Between two
frames the log intensity is taken to be linear in time, so each crossing gets the time at which
that line meets its level, not a time spread uniformly over the interval. Further, as on a real
sensor:

- per-pixel threshold mismatch: theta ~ N(threshold, threshold_sigma), drawn once per sensor;
- refractory period: a pixel that fired cannot fire again for ``refractory_us``; crossings in
  that time are lost (counted), while the reference still moves (as in v2e);
- leak: junction leakage lowers the reference, so a static pixel emits ON events at
  ``leak_rate_hz``;
- shot noise: Poisson ON/OFF events at ``shot_noise_rate_hz`` per pixel, independent of the
  signal and of the reference.

Everything is vectorized over pixels; the per-pixel work is done only for pixels that cross.
"""

from __future__ import annotations

import numpy as np

from aec_events.events import EVENT_DTYPE, empty_events
from aec_events.geometry import SENSOR_HEIGHT, SENSOR_WIDTH

MIN_THRESHOLD = 0.01  # a mismatched threshold is clipped here: a zero threshold would fire forever


class DVS:
    """An array of DVS pixels with its own random stream.

    Parameters (defaults near a DAVIS346 with default biases):
        width, height: pixels (346 x 260).
        pos_threshold, neg_threshold: ON/OFF contrast thresholds, in log-intensity units
            (0.25: a 28% brightness change).
        threshold_sigma: pixel-to-pixel sd of the thresholds (log units, 0.03).
        refractory_us: dead time after an event (100 us).
        leak_rate_hz: rate of leak ON events of a static pixel (0.1 Hz).
        shot_noise_rate_hz: rate of shot-noise events per pixel, ON and OFF together (0.1 Hz).
        log_eps: dark floor of the log, L = log(I + log_eps), in the units of the frames (0.02:
            the darkest 2% of the range does not amplify noise without bound).
        origin: address (x, y) of this array's top-left pixel on the sensor, for an emulated
            region of interest; events carry sensor addresses.
        seed: the random stream (mismatch and noise); the same seed gives the same events.

    ``emit(frame, t_us)``: ``frame`` is linear intensity (float, >= 0; 1 is the brightest value
    the scene holds, as the renderer produces) of shape (height, width); returns the events
    since the previous call as a structured array sorted by time. The first call only sets the
    references and returns no events.
    """

    def __init__(self, width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT,
                 pos_threshold: float = 0.25, neg_threshold: float = 0.25,
                 threshold_sigma: float = 0.03, refractory_us: int = 100,
                 leak_rate_hz: float = 0.1, shot_noise_rate_hz: float = 0.1,
                 log_eps: float = 0.02, origin=(0, 0), seed: int = 0):
        values = dict(pos_threshold=pos_threshold, neg_threshold=neg_threshold,
                      threshold_sigma=threshold_sigma, refractory_us=refractory_us,
                      leak_rate_hz=leak_rate_hz, shot_noise_rate_hz=shot_noise_rate_hz, log_eps=log_eps)
        for name, value in values.items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"DVS: {name} must be finite and >= 0, got {value}")
        if pos_threshold <= 0 or neg_threshold <= 0 or log_eps <= 0:
            raise ValueError("DVS: thresholds and log_eps must be > 0")
        if width <= 0 or height <= 0:
            raise ValueError(f"DVS: size must be positive, got {width} x {height}")
        self.width, self.height = int(width), int(height)
        self.refractory_us = int(refractory_us)
        self.leak_rate_hz = float(leak_rate_hz)
        self.shot_noise_rate_hz = float(shot_noise_rate_hz)
        self.log_eps = float(log_eps)
        self.origin = (int(origin[0]), int(origin[1]))
        self.rng = np.random.default_rng(seed)
        n = self.width * self.height
        self.theta_on = np.maximum(pos_threshold + threshold_sigma * self.rng.standard_normal(n),
                                   MIN_THRESHOLD).astype(np.float32)
        self.theta_off = np.maximum(neg_threshold + threshold_sigma * self.rng.standard_normal(n),
                                    MIN_THRESHOLD).astype(np.float32)
        self.reference = None           # memorized log intensity per pixel
        self.log_previous = None        # log intensity of the previous frame
        self.t_previous = None
        self.last_event_us = np.full(n, np.iinfo(np.int64).min // 2, np.int64)
        self.counts = {"on": 0, "off": 0, "refractory_lost": 0, "shot_noise": 0}

    def log_intensity(self, frame: np.ndarray) -> np.ndarray:
        return np.log(frame.astype(np.float32, copy=False).ravel() + np.float32(self.log_eps))

    def reset(self, frame: np.ndarray, t_us: int) -> None:
        """Set the references to this frame (a pixel that has settled), emitting nothing."""
        frame = self._check(frame)
        self.log_previous = self.log_intensity(frame)
        self.reference = self.log_previous.copy()
        self.t_previous = int(t_us)

    def emit(self, frame: np.ndarray, t_us: int) -> np.ndarray:
        frame = self._check(frame)
        t_us = int(t_us)
        if self.t_previous is None:
            self.reset(frame, t_us)
            return empty_events()
        if t_us <= self.t_previous:
            raise ValueError(f"DVS.emit: time must increase, got {t_us} us after {self.t_previous} us")
        t0, dt = self.t_previous, t_us - self.t_previous
        log_now = self.log_intensity(frame)
        leak = np.float32(self.leak_rate_hz * dt * 1e-6) * self.theta_on
        d0 = self.log_previous - self.reference          # within (-theta_off, theta_on)
        d1 = log_now - self.reference + leak              # the leak lowers the reference
        on = d1 >= self.theta_on
        off = d1 <= -self.theta_off
        self.reference -= leak
        columns = []
        for polarity, mask, theta in ((True, on, self.theta_on), (False, off, self.theta_off)):
            pixels = np.flatnonzero(mask)
            if len(pixels):
                columns.append(self._crossings(pixels, polarity, d0[pixels], d1[pixels],
                                               theta[pixels], t0, dt))
        self.log_previous = log_now
        self.t_previous = t_us
        columns.append(self._shot_noise(t0, dt))
        t, where, polarity = (np.concatenate(c) for c in zip(*columns))
        # times lie in [t0, t_us]: a stable sort of the small offsets (radix sort for 16 bits)
        offsets = (t - t0).astype(np.uint16 if dt < 2 ** 16 else np.uint32)
        order = np.argsort(offsets, kind="stable")
        return self._pack(t[order], where[order], polarity[order])

    # --- internals --------------------------------------------------------------------------
    def _check(self, frame) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.shape != (self.height, self.width):
            raise ValueError(f"DVS: frame must be {self.height} x {self.width} (rows x columns), "
                             f"got shape {frame.shape}")
        if not np.issubdtype(frame.dtype, np.floating):
            raise ValueError(f"DVS: frame must hold float linear intensity, got {frame.dtype}")
        if not np.isfinite(frame).all() or frame.min() < 0:
            raise ValueError("DVS: frame must be finite and >= 0 (linear intensity)")
        return frame

    def _crossings(self, pixels, polarity: bool, d0, d1, theta, t0: int, dt: int) -> np.ndarray:
        """Events of pixels whose difference goes from d0 to d1 (linear in time) past k >= 1
        thresholds of one sign, with the refractory period applied."""
        sign = 1.0 if polarity else -1.0
        a, b = sign * d0.astype(np.float64), sign * d1.astype(np.float64)  # rising: a < theta <= b
        theta = theta.astype(np.float64)
        n = np.floor(b / theta).astype(np.int64)                          # crossings 1..n
        slope = (b - a) / dt                                              # per microsecond
        spacing = theta / slope                                           # us between crossings
        # level j is met at t0 + (j theta - a) / slope; the first kept one is the first j whose
        # time is at or after the end of the refractory period (j >= 1), then every m-th one
        # with m spacing >= the period. A 1e-3 us margin keeps float error from turning into a
        # microsecond of violated dead time once times are floored to integers.
        first_allowed = self.last_event_us[pixels] + (self.refractory_us + 1e-3)
        j0 = np.maximum(np.ceil(((first_allowed - t0) * slope + a) / theta), 1).astype(np.int64)
        every = np.maximum(np.ceil((self.refractory_us + 1e-3) / spacing), 1).astype(np.int64)
        kept = np.where(j0 <= n, (n - j0) // every + 1, 0)
        self.counts["refractory_lost"] += int(n.sum() - kept.sum())
        # the reference moves by every threshold crossed, the lost ones too (as in v2e)
        self.reference[pixels] += sign * (n * theta).astype(np.float32)
        total = int(kept.sum())
        self.counts["on" if polarity else "off"] += total
        owner = np.repeat(np.arange(len(pixels)), kept)
        rank = np.arange(total) - np.repeat(np.cumsum(kept) - kept, kept)
        level = j0[owner] + rank * every[owner]
        t = t0 + (level * theta[owner] - a[owner]) / slope[owner]
        # float32 rounding can leave a difference a hair past a threshold: keep times in range
        t = np.clip(np.floor(t).astype(np.int64), t0, t0 + dt)
        fired = kept > 0
        self.last_event_us[pixels[fired]] = t[np.cumsum(kept)[fired] - 1]
        return t, pixels[owner], np.full(total, polarity)

    def _shot_noise(self, t0: int, dt: int):
        n_pixels = self.width * self.height
        count = self.rng.poisson(self.shot_noise_rate_hz * dt * 1e-6 * n_pixels) if self.shot_noise_rate_hz else 0
        self.counts["shot_noise"] += int(count)
        where = self.rng.integers(0, n_pixels, count)
        t = t0 + self.rng.integers(0, dt, count)
        return t, where, self.rng.random(count) < 0.5

    def _pack(self, t, flat_index, polarity) -> np.ndarray:
        events = np.empty(len(t), dtype=EVENT_DTYPE)
        events["t"] = t
        events["x"] = flat_index % self.width + self.origin[0]
        events["y"] = flat_index // self.width + self.origin[1]
        events["p"] = polarity
        return events
