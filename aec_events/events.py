"""Address events in memory (docs/conventions.md): a numpy structured array sorted by time.

Fields ``t`` int64 (microseconds), ``x`` uint16, ``y`` uint16, ``p`` bool (ON = True). The names
and units are tonic's, but not its types: tonic's transforms subtract addresses and assume them
signed (on uint16 fields ``ToAveragedTimesurface`` silently loses the neighbours above and to
the left), so hand tonic ``to_tonic(events)``. faery's type differs too (``faery.EVENTS_DTYPE``:
``t`` uint64, polarity named ``on``): the importers convert.
"""

from __future__ import annotations

import numpy as np

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "?")])
TONIC_DTYPE = np.dtype([("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])   # tonic's datasets' own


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


def to_tonic(events: np.ndarray) -> np.ndarray:
    """The events as tonic's transforms take them: signed x and y, t in microseconds, p 0/1 (with
    ``sensor_size=(width, height, 2)``)."""
    out = np.empty(len(events), TONIC_DTYPE)
    for k in TONIC_DTYPE.names:
        out[k] = events[k]
    return out
