"""Address events in memory (docs/conventions.md): a numpy structured array sorted by time.

Fields ``t`` int64 (microseconds), ``x`` uint16, ``y`` uint16, ``p`` bool (ON = True): the names
and units of tonic and faery, so their transforms apply unchanged.
"""

from __future__ import annotations

import numpy as np

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "?")])


def empty_events(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=EVENT_DTYPE)


def make_events(t, x, y, p) -> np.ndarray:
    """Structured events from columns (broadcast, cast to the event dtype; not sorted here)."""
    t, x, y, p = np.broadcast_arrays(np.asarray(t), np.asarray(x), np.asarray(y), np.asarray(p))
    events = np.empty(t.shape[0] if t.ndim else 1, dtype=EVENT_DTYPE)
    events["t"], events["x"], events["y"], events["p"] = t, x, y, p
    return events


def sort_events(events: np.ndarray) -> np.ndarray:
    """Sorted by time; equal times keep their order (a stable sort)."""
    return events[np.argsort(events["t"], kind="stable")]
