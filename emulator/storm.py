"""An event storm: a flickering light seen by the whole array (docs/reliability.md).

A light that flickers over the scene makes every pixel of the sensor fire, whatever the eyes
look at. Here that is a Poisson stream of ON and OFF events at uniformly random addresses of
the full array, ``rate_hz`` events per second from both cameras together (half each), over the
sensor-time interval [start_us, start_us + duration_us). The event camera adds it to each
packet it makes in that interval (``EventSensor``), so the storm travels in the sensor's own
stream, one stream per eye. The storm ignores the refractory period: at 6 M events/s per
camera a pixel fires every 15 ms on average, far apart from its 100 us dead time.

The storm draws from a stream of its own, seeded apart from the sensor's, so a run without a
storm draws the same numbers as before and a run with one the same storm for the same seed.
"""

from __future__ import annotations

import numpy as np

from aec_events.events import EVENT_DTYPE
from aec_events.geometry import SENSOR_HEIGHT, SENSOR_WIDTH

STORM_STREAM = 0x5707  # mixed into the sensor's seed: the storm's random stream


class EventStorm:
    """Flicker events over one sensor-time interval; ``events(t0_us, t1_us)`` gives one
    camera's in [t0_us, t1_us), sorted by time."""

    def __init__(self, rate_hz: float, start_us: int, duration_us: int, seed: int = 0,
                 width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT):
        if not rate_hz >= 0 or not np.isfinite(rate_hz):
            raise ValueError(f"storm rate must be a finite number >= 0 events/s, got {rate_hz}")
        if start_us < 0 or duration_us < 0:
            raise ValueError(f"storm start and duration must be >= 0 us, got {start_us}, {duration_us}")
        self.rate_per_camera_hz = rate_hz / 2.0
        self.start_us, self.end_us = int(start_us), int(start_us) + int(duration_us)
        self.width, self.height = width, height
        self.rng = np.random.default_rng([int(seed), STORM_STREAM])
        self.emitted = 0

    def overlaps(self, t0_us: int, t1_us: int) -> bool:
        return self.rate_per_camera_hz > 0 and t0_us < self.end_us and self.start_us < t1_us

    def events(self, t0_us: int, t1_us: int) -> np.ndarray:
        """One camera's storm events in [t0_us, t1_us): a Poisson count per microsecond."""
        a, b = max(int(t0_us), self.start_us), min(int(t1_us), self.end_us)
        if b <= a or self.rate_per_camera_hz <= 0:
            return np.empty(0, EVENT_DTYPE)
        per_us = self.rng.poisson(self.rate_per_camera_hz * 1e-6, b - a)
        n = int(per_us.sum())
        events = np.empty(n, EVENT_DTYPE)
        events["t"] = np.repeat(np.arange(a, b, dtype=np.int64), per_us)
        events["x"] = self.rng.integers(0, self.width, n)
        events["y"] = self.rng.integers(0, self.height, n)
        events["p"] = self.rng.random(n) < 0.5
        self.emitted += n
        return events

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "emitted": self.emitted}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.emitted = int(state["emitted"])


def merge_sorted(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two time-sorted event arrays as one; at equal times ``a``'s events come first."""
    if not len(b):
        return a
    if not len(a):
        return b
    out = np.empty(len(a) + len(b), EVENT_DTYPE)
    at = np.searchsorted(b["t"], a["t"], side="left") + np.arange(len(a))
    is_a = np.zeros(len(out), bool)
    is_a[at] = True
    out[at] = a
    out[~is_a] = b
    return out
