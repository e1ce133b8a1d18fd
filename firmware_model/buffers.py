"""The chip's event buffers (docs/firmware.md): rings of fixed capacity in packed 8-byte events.

The firmware model's address filter is the project's (``aec_events.address_filter``: its window
test is integer compares against bounds made once per packet) with these buffers in place of its
own (``build_address_filter`` gives them to ``--encoder firmware``). Each
is a ring of ``capacity`` events, allocated once; what does not fit is counted in ``overflow``:

- the pre-saccadic buffers keep the newest events (``keep="newest"``): a full ring overwrites
  its oldest. The pre halves weigh an event by its age at the saccade's onset, so the oldest
  events are the ones the code loses least by;
- the post-saccadic buffers keep the oldest (``keep="oldest"``): the blocks consume events in
  time order, so an event not yet consumed is never overwritten; the newest are dropped.

Times are stored relative to a base (``formats.BUFFER_EVENT_DTYPE``); an event more than
2^31 us after its buffer's base cannot be stored: it is dropped, counted in ``overflow`` and
apart in ``time_overflow``.
``view`` unpacks the events in time order to the project's event records.
"""

from __future__ import annotations

import numpy as np

from aec_events.events import EVENT_DTYPE

from . import formats as F
from .blocks import FirmwareError

KEEPS = ("newest", "oldest")
EPOCH_US = F.EPOCH_TICKS << F.TICK_SHIFT
TIME_MASK = (1 << F.BUFFER_TIME_BITS) - 1


def pack_events(events: np.ndarray, base_us: int, out: np.ndarray) -> None:
    """Write ``events`` (the project's records, times >= base_us and < base_us + 2^31) packed
    into ``out`` (BUFFER_EVENT_DTYPE, the same length)."""
    out["x"] = events["x"]
    out["y"] = events["y"]
    out["tp"] = ((events["t"] - base_us).astype(np.uint32)
                 | (events["p"].astype(np.uint32) << F.BUFFER_POLARITY_BIT))


def unpack_events(packed: np.ndarray, base_us: int) -> np.ndarray:
    """The project's event records of packed events stored against ``base_us``."""
    out = np.empty(len(packed), EVENT_DTYPE)
    out["x"] = packed["x"]
    out["y"] = packed["y"]
    out["t"] = (packed["tp"] & TIME_MASK).astype(np.int64) + base_us
    out["p"] = (packed["tp"] >> F.BUFFER_POLARITY_BIT).astype(bool)
    return out


class EventRing:
    """A fixed-capacity ring of packed events with the address filter's buffer interface
    (``clear``, ``append``, ``view``, ``size``, ``capacity``, ``overflow``). State: the packed
    events, where the oldest sits (``start``), how many are held (``size``), the base time."""

    def __init__(self, capacity: int, keep: str = "oldest"):
        if int(capacity) < 1:
            raise FirmwareError(f"an event ring needs a capacity >= 1, got {capacity}")
        if keep not in KEEPS:
            raise FirmwareError(f"keep must be one of {', '.join(KEEPS)}, got {keep!r}")
        self.capacity = int(capacity)
        self.keep = keep
        self._data = np.zeros(self.capacity, F.BUFFER_EVENT_DTYPE)
        self.start = 0
        self.size = 0
        self.base_us: int | None = None
        self.overflow = 0          # events lost: the ring was full, or too late to store
        self.time_overflow = 0     # of those, the ones too far after the base

    @property
    def nbytes(self) -> int:
        return self._data.nbytes

    def clear(self) -> None:
        self.start, self.size, self.base_us = 0, 0, None

    def append(self, events: np.ndarray) -> None:
        """Store events (the address filter's: on the sensor, in time order)."""
        if not len(events):
            return
        if self.base_us is None:
            self.base_us = int(events["t"][0]) // EPOCH_US * EPOCH_US
        late = events["t"] - self.base_us > TIME_MASK
        if late.any():
            self.time_overflow += int(late.sum())
            self.overflow += int(late.sum())
            events = events[~late]
        n = len(events)
        if self.keep == "oldest":
            take = min(n, self.capacity - self.size)
            self.overflow += n - take
            self._write((self.start + self.size) % self.capacity, events[:take])
            self.size += take
            return
        if n >= self.capacity:                    # the newest capacity events replace all
            self.overflow += self.size + n - self.capacity
            self.start, self.size = 0, 0
            events = events[n - self.capacity:]
            n = self.capacity
        lost = max(0, self.size + n - self.capacity)
        self.overflow += lost
        self._write((self.start + self.size) % self.capacity, events)
        self.start = (self.start + lost) % self.capacity
        self.size += n - lost

    def _write(self, at: int, events: np.ndarray) -> None:
        """Pack events into the ring from slot ``at`` on, wrapping once at most."""
        first = min(len(events), self.capacity - at)
        pack_events(events[:first], self.base_us, self._data[at:at + first])
        if first < len(events):
            pack_events(events[first:], self.base_us, self._data[:len(events) - first])

    def view(self) -> np.ndarray:
        """The held events, oldest first, as the project's event records (a copy)."""
        end = self.start + self.size
        if end <= self.capacity:
            packed = self._data[self.start:end]
        else:
            packed = np.concatenate([self._data[self.start:], self._data[:end - self.capacity]])
        return unpack_events(packed, self.base_us or 0)


def ring_buffers(capacity: int) -> dict:
    """The address filter's buffer factories of the chip: ``{"pre": ..., "post": ...}``."""
    return {"pre": lambda: EventRing(capacity, keep="newest"),
            "post": lambda: EventRing(capacity, keep="oldest")}
