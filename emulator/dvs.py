"""DVS pixel model: linear-intensity frames to DAVIS346-style address events (docs/event-path.md).

The model's choices, and where they differ from v2e's (SensorsINI/v2e, ``v2ecore/emulator.py``
as of 2025), the published emulator closest to it:

- Change detection: each pixel compares its log intensity ``log(I + log_eps)`` with a memorized
  reference and emits an ON (OFF) event each time the difference reaches +theta_on
  (-theta_off). v2e does the same on a lin-log curve (linear near black) behind an optional
  low-pass photoreceptor; here the photoreceptor is instantaneous.
- Event times: between two frames the log intensity is taken to be linear in time, and each
  crossing gets the time at which that line meets its level. v2e spaces the k-th event of every
  pixel at the same time, k/n of the way through the interval (n the most events of any pixel).
- Threshold mismatch: theta ~ N(threshold, threshold_sigma) per pixel, clipped at 0.01, drawn
  once per sensor: as in v2e.
- Refractory period: a pixel that fired cannot fire again for ``refractory_us``; the crossings in
  that time are lost (counted), and the reference still moves by every threshold crossed, so a
  rise of k thresholds moves it by k whether or not all k events came out. v2e (since 2021)
  moves the reference only by the events it emitted: a change lost to the refractory period
  stays in the difference and fires at a later frame. Here it is lost, as on a chip whose reset
  switch holds the reference at the photoreceptor's level until the dead time ends.
- Leak: junction leakage lowers every reference by ``leak_rate_hz * pos_threshold`` per second
  (one scalar for the array), so a static pixel of threshold theta emits ON events at
  ``leak_rate_hz * pos_threshold / theta``: ``leak_rate_hz`` at the nominal threshold, spread by
  the mismatch as on a chip. v2e lowers each reference by its own threshold times a rate with a
  log-normal spread over pixels and a per-frame jitter, so its leak rates do not follow the
  mismatch.
- Shot noise: Poisson ON/OFF events at ``shot_noise_rate_hz`` per pixel, at uniform random times,
  independent of the signal, of the intensity and of the reference. v2e draws at most one noise
  event per pixel and frame, at the frame's last time, more often at low intensity and low
  threshold, and resets that pixel's reference to its current log intensity.
- Order: events come out sorted by time (v2e shuffles the events of one time step).

Everything is vectorized over pixels; a stack of sub-frames works only on the pixels that can
cross in it, and the per-crossing work only on the pixels that do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aec_events.events import EVENT_DTYPE, empty_events
from aec_events.geometry import SENSOR_HEIGHT, SENSOR_WIDTH

MIN_THRESHOLD = 0.01  # a mismatched threshold is clipped here: a zero threshold would fire forever
DEFAULT_LOG_EPS = 0.02


@dataclass
class _PixelState:
    """The per-pixel state of the pixels a call works on (copies; written back at its end)."""
    reference: np.ndarray       # memorized log intensity (float32)
    last_event_us: np.ndarray   # time of the last event (int64)
    theta_on: np.ndarray        # thresholds (float32)
    theta_off: np.ndarray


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
                 log_eps: float = DEFAULT_LOG_EPS, origin=(0, 0), seed: int = 0):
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
        self._minus_theta_off = -self.theta_off
        self.nominal_threshold = float(pos_threshold)
        self.reference = None           # memorized log intensity per pixel
        self.log_previous = None        # log intensity of the previous frame
        self.t_previous = None
        self.last_event_us = np.full(n, np.iinfo(np.int64).min // 2, np.int64)
        self.counts = {"on": 0, "off": 0, "refractory_lost": 0, "shot_noise": 0}

    def log_intensity(self, frames: np.ndarray) -> np.ndarray:
        """log(I + eps) of frames (..., height, width), flattened per frame."""
        flat = frames.astype(np.float32, copy=False).reshape(*frames.shape[:-2], self.width * self.height)
        return np.log(flat + np.float32(self.log_eps))

    def reset(self, frame: np.ndarray, t_us: int) -> None:
        """Set the references to this frame (a pixel that has settled), emitting nothing."""
        frame = self._check(np.asarray(frame)[None])[0]
        self.reset_log(self.log_intensity(frame), t_us)

    def reset_log(self, log_frame: np.ndarray, t_us: int) -> None:
        """``reset`` from a log-intensity frame."""
        self.log_previous = np.asarray(log_frame, dtype=np.float32).reshape(-1).copy()
        self.reference = self.log_previous.copy()
        self.t_previous = int(t_us)

    def emit(self, frame: np.ndarray, t_us: int) -> np.ndarray:
        """Events since the previous call (see the class docstring)."""
        return self.emit_many(np.asarray(frame)[None], [t_us])

    def emit_many(self, frames: np.ndarray, times_us) -> np.ndarray:
        """``emit`` for a stack of frames (n, height, width) at increasing times: the same
        events as n calls (up to the float32 rounding of the leak, folded in once instead of n
        times), with the per-call overhead paid once."""
        frames = self._check(np.asarray(frames))
        return self.emit_log_many(self.log_intensity(frames), times_us)

    def emit_log_many(self, log_frames: np.ndarray, times_us) -> np.ndarray:
        """``emit_many`` from log-intensity frames log(I + log_eps): a renderer that warps a
        log texture saves the logarithm of every pixel of every frame."""
        logs = np.asarray(log_frames, dtype=np.float32).reshape(len(log_frames), -1)
        if logs.shape[1] != self.width * self.height:
            raise ValueError(f"DVS: log frames must be {self.height} x {self.width}")
        highest, lowest = logs.max(0), logs.min(0)    # NaN and inf show here: a cheap check
        if not (np.isfinite(highest).all() and np.isfinite(lowest).all()):
            raise ValueError("DVS: log frames must be finite")
        times = np.asarray(times_us, dtype=np.int64).reshape(-1)
        if len(times) != len(logs):
            raise ValueError(f"DVS.emit_many: {len(logs)} frames but {len(times)} times")
        first_reset = self.t_previous is None
        if first_reset:
            self.reset_log(logs[0], int(times[0]))
            logs, times = logs[1:], times[1:]
        previous = np.r_[self.t_previous, times]
        if np.any(np.diff(previous) <= 0):
            bad = int(np.argmax(np.diff(previous) <= 0))
            raise ValueError(f"DVS.emit: time must increase, got {previous[bad + 1]} us after "
                             f"{previous[bad]} us")
        if not len(logs):
            return empty_events()
        # the leak as one scalar offset of every reference, folded in once per call
        leak_per_us = self.leak_rate_hz * 1e-6 * self.nominal_threshold
        offsets = [0.0]
        for dt in np.diff(previous):
            offsets.append(offsets[-1] + leak_per_us * int(dt))
        # Only pixels that can cross a level somewhere in the stack need the per-sub-frame work
        # (a few percent of the sensor during fixation). A pixel that never fires keeps its
        # reference, so this bound is exact: L <= max L and the leak only grows (ON); L >= min L
        # and the leak is >= 0 (OFF). The active pixels then see the very same float32
        # operations as on the whole array, so the events do not change.
        reference = self.reference
        if first_reset:   # the first frame only set the references
            highest, lowest = logs.max(0), logs.min(0)
        active = np.flatnonzero((highest - reference + np.float32(offsets[-1]) >= self.theta_on)
                                | (lowest - reference <= self._minus_theta_off))
        state = _PixelState(reference[active], self.last_event_us[active],
                            self.theta_on[active], self.theta_off[active])
        log_previous = self.log_previous[active]
        minus_theta_off = self._minus_theta_off[active]
        d1 = np.empty(len(active), np.float32)
        fire, fire_off = np.empty(d1.shape, bool), np.empty(d1.shape, bool)
        chunks = []
        for k, (t0, t1) in enumerate(zip(previous[:-1], previous[1:])):
            dt = int(t1 - t0)
            log_now = logs[k, active]
            np.subtract(log_now, state.reference, out=d1)
            d1 += np.float32(offsets[k + 1])                  # L - reference at t1
            np.greater_equal(d1, state.theta_on, out=fire)
            np.less_equal(d1, minus_theta_off, out=fire_off)
            fire |= fire_off
            pixels = np.flatnonzero(fire)
            step = [self._shot_noise(int(t0), dt)]
            if len(pixels):
                d0 = log_previous[pixels] - state.reference[pixels] + np.float32(offsets[k])
                crossing = self._crossings(state, pixels, d0, d1[pixels], int(t0), dt)
                t, where, polarity = self._events_of(crossing)
                step.append((t, active[where], polarity))
            log_previous = log_now
            # one sub-frame's events lie in [t0, t1]: a radix sort of their 16-bit offsets,
            # and the sub-frames follow each other, so the whole stack comes out sorted
            t, where, polarity = (np.concatenate(c) for c in zip(*step))
            order = np.argsort((t - t0).astype(np.uint16 if dt < 2 ** 16 else np.uint32), kind="stable")
            chunks.append(self._pack(t[order], where[order], polarity[order]))
        reference[active] = state.reference
        self.last_event_us[active] = state.last_event_us
        reference -= np.float32(offsets[-1])
        self.log_previous = logs[-1].copy()
        self.t_previous = int(previous[-1])
        return np.concatenate(chunks) if chunks else empty_events()

    # --- internals --------------------------------------------------------------------------
    def _check(self, frames) -> np.ndarray:
        if frames.ndim != 3 or frames.shape[1:] != (self.height, self.width):
            raise ValueError(f"DVS: frame must be {self.height} x {self.width} (rows x columns), "
                             f"got shape {frames.shape[1:] if frames.ndim == 3 else frames.shape}")
        if not np.issubdtype(frames.dtype, np.floating):
            raise ValueError(f"DVS: frame must hold float linear intensity, got {frames.dtype}")
        if not np.isfinite(frames).all() or frames.min() < 0:
            raise ValueError("DVS: frame must be finite and >= 0 (linear intensity)")
        return frames

    def _crossings(self, state: "_PixelState", pixels, d0, d1, t0: int, dt: int) -> tuple:
        """Pixels (indices into ``state``) whose difference goes from d0 to d1 (linear in time)
        past k >= 1 thresholds: moves their references, applies the refractory period, returns
        what ``_events_of`` needs to write the events."""
        rising = d1 > 0
        sign = np.where(rising, 1.0, -1.0)
        theta = np.where(rising, state.theta_on[pixels], state.theta_off[pixels]).astype(np.float64)
        a, b = sign * d0, sign * d1                   # in the direction of the change: a < theta <= b
        n = np.floor(b / theta).astype(np.int64)      # crossings 1..n
        slope = (b - a) / dt                          # per microsecond
        # level j is met at t0 + (j theta - a) / slope; the first kept one is the first j whose
        # time is at or after the end of the refractory period (j >= 1), then every m-th one
        # with m spacing >= the period. A 1e-3 us margin keeps float error from turning into a
        # microsecond of violated dead time once times are floored to integers.
        dead = self.refractory_us + 1e-3
        j0 = np.maximum(np.ceil(((state.last_event_us[pixels] + dead - t0) * slope + a) / theta), 1)
        every = np.maximum(np.ceil(dead * slope / theta), 1)
        kept = np.where(j0 <= n, (n - j0) // every + 1, 0).astype(np.int64)
        # the reference moves by every threshold crossed, the lost ones too (v2e: emitted only)
        state.reference[pixels] += (sign * n * theta).astype(np.float32)
        fired = kept > 0
        last_level = j0 + (kept - 1) * every
        last_t = np.floor(t0 + (last_level * theta - a) / slope)
        state.last_event_us[pixels[fired]] = np.clip(last_t[fired], t0, t0 + dt).astype(np.int64)
        self.counts["refractory_lost"] += int(n.sum() - kept.sum())
        self.counts["on"] += int(kept[rising].sum())
        self.counts["off"] += int(kept[~rising].sum())
        return pixels, rising, kept, j0, every, theta, a, slope, t0, dt

    @staticmethod
    def _events_of(crossing) -> tuple:
        pixels, rising, kept, j0, every, theta, a, slope, t0, dt = crossing
        total = int(kept.sum())
        owner = np.repeat(np.arange(len(pixels)), kept)
        rank = np.arange(total) - np.repeat(np.cumsum(kept) - kept, kept)
        level = j0[owner] + rank * every[owner]
        t = t0 + (level * theta[owner] - a[owner]) / slope[owner]
        # float32 rounding can leave a difference a hair past a threshold: keep times in range
        t = np.clip(np.floor(t).astype(np.int64), t0, t0 + dt)
        return t, pixels[owner], rising[owner]

    def _shot_noise(self, t0: int, dt: int):
        n_pixels = self.width * self.height
        rate = self.shot_noise_rate_hz * dt * 1e-6 * n_pixels
        count = self.rng.poisson(rate) if rate > 0 else 0
        self.counts["shot_noise"] += int(count)
        where = self.rng.integers(0, n_pixels, count)
        t = t0 + self.rng.integers(0, max(dt, 1), count)
        return t, where, self.rng.random(count) < 0.5

    def _pack(self, t, flat_index, polarity) -> np.ndarray:
        events = np.empty(len(t), dtype=EVENT_DTYPE)
        events["t"] = t
        events["x"] = flat_index % self.width + self.origin[0]
        events["y"] = flat_index // self.width + self.origin[1]
        events["p"] = polarity
        return events
