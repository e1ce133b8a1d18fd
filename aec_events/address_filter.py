"""Address filter (the paper's discussion; docs/event-path.md): route events by window and saccade phase.

A state machine driven by the sensor's saccade markers:

    fixating --plan--> planned --onset--> saccade --offset--> fixating

- ``planned`` (between the plan and the saccade's onset): events inside each eye's pre-saccadic
  target window (centred on the plan's target pixel) go to that eye's pre buffer;
- ``saccade``: every event is suppressed (counted);
- ``fixating`` (from the offset on): events of the foveal window go to the post buffers.

Windows are the 110 px encoding window plus a margin, so the torsion remap downstream still
finds every event it needs. Buffers have a fixed capacity: events past it are dropped and
counted, memory never grows. Bad input is dropped and counted by reason, never raised: events
outside the sensor, events older than the last one seen on that eye, markers out of order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .events import EVENT_DTYPE
from .geometry import PRINCIPAL_POINT, SENSOR_HEIGHT, SENSOR_WIDTH
from .messages import EYES, EventPacket, SaccadeMarker

# marker kind -> (states it may arrive in, state it leads to)
TRANSITIONS = {"plan": (("fixating", "idle"), "planned"),
               "onset": (("planned",), "saccade"),
               "offset": (("saccade",), "fixating")}


class EventBuffer:
    """Fixed-capacity store of events; what does not fit is counted in ``overflow``."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self._data = np.empty(self.capacity, dtype=EVENT_DTYPE)
        self.size = 0
        self.overflow = 0

    def clear(self) -> None:
        self.size = 0

    def append(self, events: np.ndarray) -> None:
        room = self.capacity - self.size
        take = min(room, len(events))
        self._data[self.size:self.size + take] = events[:take]
        self.size += take
        self.overflow += len(events) - take

    def view(self) -> np.ndarray:
        return self._data[:self.size]


@dataclass(frozen=True)
class FixationEvents:
    """What the encoder needs from one saccade: the four buffers and the plan's targets."""
    pre_left: np.ndarray
    post_left: np.ndarray
    pre_right: np.ndarray
    post_right: np.ndarray
    target_left_px: tuple[float, float]
    target_right_px: tuple[float, float]
    fixation: int
    post_start_us: int = 0  # the saccade's offset: where the post-saccadic slices begin


def window_bounds(centre_px, size_px: float) -> tuple[int, int, int, int]:
    """The integer addresses (x_lo, x_hi, y_lo, y_hi) of the size_px square centred at centre_px
    (x, y), bounds included: an integer x has |x - c| <= size/2 exactly when
    ceil(c - size/2) <= x <= floor(c + size/2). Computed once per packet, so the test of each
    event is four integer compares, as a chip makes it."""
    half = size_px / 2.0
    (x_lo, y_lo), (x_hi, y_hi) = np.ceil(np.subtract(centre_px, half)), np.floor(np.add(centre_px, half))
    return int(x_lo), int(x_hi), int(y_lo), int(y_hi)


def in_window(events: np.ndarray, bounds: tuple[int, int, int, int]) -> np.ndarray:
    """Mask of events whose address lies within ``window_bounds``' (x_lo, x_hi, y_lo, y_hi)."""
    x_lo, x_hi, y_lo, y_hi = bounds
    x, y = events["x"].astype(np.int64), events["y"].astype(np.int64)
    return (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi)


class AddressFilter:
    def __init__(self, window_px: int = 110, margin_px: int = 16, capacity: int = 1 << 17,
                 width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT,
                 principal_point=PRINCIPAL_POINT, buffers: dict | None = None):
        """``buffers``: {"pre": factory, "post": factory} of the buffers to hold the events
        (another store with EventBuffer's interface, as the firmware model's rings); default
        ``EventBuffer(capacity)``."""
        self.region_px = window_px + 2 * margin_px
        self.width, self.height = width, height
        self.principal_point = principal_point
        self.state = "idle"
        self.fixation = -1
        self.targets = {eye: (np.nan, np.nan) for eye in EYES}
        make = buffers or {"pre": lambda: EventBuffer(capacity), "post": lambda: EventBuffer(capacity)}
        self.pre = {eye: make["pre"]() for eye in EYES}
        self.post = {eye: make["post"]() for eye in EYES}
        self.last_t_us = {eye: np.iinfo(np.int64).min for eye in EYES}
        self.last_marker_us = np.iinfo(np.int64).min
        self.post_start_us = 0
        self.dropped = {"outside_sensor": 0, "time_backwards": 0, "suppressed": 0,
                        "outside_windows": 0, "before_first_plan": 0, "marker_out_of_order": 0,
                        "marker_time_backwards": 0, "bad_marker": 0, "unknown_eye": 0}

    # --- inputs -------------------------------------------------------------------------------
    def on_marker(self, marker: SaccadeMarker) -> bool:
        """Apply a marker; False (and counted) if it is dropped."""
        if marker.kind not in TRANSITIONS:
            self.dropped["bad_marker"] += 1
            return False
        if marker.t_us < self.last_marker_us:
            self.dropped["marker_time_backwards"] += 1
            return False
        allowed, after = TRANSITIONS[marker.kind]
        if self.state not in allowed or (marker.kind != "plan" and marker.fixation != self.fixation):
            self.dropped["marker_out_of_order"] += 1
            return False
        if marker.kind == "plan":
            targets = (marker.target_left_px, marker.target_right_px)
            if not np.all(np.isfinite(targets)):
                self.dropped["bad_marker"] += 1
                return False
            self.targets = dict(zip(EYES, targets))
            self.fixation = marker.fixation
            for buffer in self.pre.values():
                buffer.clear()
        elif marker.kind == "offset":
            for buffer in self.post.values():
                buffer.clear()
            self.post_start_us = marker.t_us
        self.state = after
        self.last_marker_us = marker.t_us
        return True

    def on_events(self, packet: EventPacket) -> None:
        if packet.eye not in EYES:
            self.dropped["unknown_eye"] += len(packet.events)
            return
        events = packet.events
        inside = (events["x"] < self.width) & (events["y"] < self.height)
        # events must not go back in time on one eye: older ones than any before are dropped
        t = np.where(inside, events["t"], np.iinfo(np.int64).min)
        running = np.maximum.accumulate(np.r_[self.last_t_us[packet.eye], t])
        ordered = t >= running[:-1]
        self.last_t_us[packet.eye] = int(running[-1])
        valid = inside & ordered
        n_valid = int(valid.sum())
        self.dropped["outside_sensor"] += int(len(events) - inside.sum())
        self.dropped["time_backwards"] += int(inside.sum()) - n_valid
        if self.state == "idle":
            self.dropped["before_first_plan"] += n_valid
        elif self.state == "saccade":
            self.dropped["suppressed"] += n_valid
        else:
            pre = self.state == "planned"
            centre = self.targets[packet.eye] if pre else self.principal_point
            keep = valid & in_window(events, window_bounds(centre, self.region_px))
            self.dropped["outside_windows"] += n_valid - int(keep.sum())
            (self.pre if pre else self.post)[packet.eye].append(events[keep])

    def handle(self, message) -> None:
        """Route any sensor message (markers and packets; others are ignored here)."""
        if isinstance(message, SaccadeMarker):
            self.on_marker(message)
        elif isinstance(message, EventPacket):
            self.on_events(message)

    # --- persistence: the machine, not the buffers (a plan and an offset refill those) ----------
    def state_dict(self) -> dict:
        return {"state": self.state, "fixation": self.fixation, "targets": dict(self.targets),
                "last_t_us": dict(self.last_t_us), "last_marker_us": self.last_marker_us,
                "post_start_us": self.post_start_us,
                "dropped": dict(self.dropped)}

    def load_state_dict(self, state: dict) -> None:
        self.state, self.fixation = state["state"], state["fixation"]
        self.targets = dict(state["targets"])
        self.last_t_us = dict(state["last_t_us"])
        self.last_marker_us = state["last_marker_us"]
        self.post_start_us = state.get("post_start_us", 0)
        self.dropped.update(state["dropped"])
        for buffer in (*self.pre.values(), *self.post.values()):
            buffer.clear()

    # --- output -------------------------------------------------------------------------------
    def fixation_events(self) -> FixationEvents:
        """Copies of the buffers of the current fixation (pre from its plan, post since offset)."""
        return FixationEvents(self.pre["left"].view().copy(), self.post["left"].view().copy(),
                              self.pre["right"].view().copy(), self.post["right"].view().copy(),
                              self.targets["left"], self.targets["right"], self.fixation,
                              self.post_start_us)

    @property
    def overflow(self) -> int:
        return sum(b.overflow for b in (*self.pre.values(), *self.post.values()))

    def counts(self) -> dict:
        return {**self.dropped, "overflow": self.overflow}
