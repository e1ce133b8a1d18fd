"""A node's inbox: the samples its subscribers hand over, held until the node's own thread takes
them, within a fixed budget (docs/reliability.md, "Event storms and slow consumers").

The subscribers' callbacks run on zenoh's threads. They decode the small messages at once and
copy an event packet's bytes in here undecoded; the node's thread decodes the packet when it
takes it. So a node slower than its stream never makes zenoh push back on the router (which
would stall every node's traffic behind it): what it cannot hold is dropped here, counted by
reason, and the rest waits, in the order it came.

- Event packets are held while their CDR payloads stay within ``event_bytes`` together; one
  that would go beyond is dropped (``inbox_full``), as is one larger than ``max_packet_bytes``
  (``oversized``: a packet the node would need too much memory to decode). A dropped packet's
  events are counted from its words, without decoding it. The topic's EVT 3.0 decoder never
  sees it; our packets each carry their time and address base, so the next one decodes whole.
- Every other message (markers, joints, torsion commands, rewards: small, and each one needed
  to complete a fixation) is kept, up to ``small_messages`` held at once and
  ``small_message_bytes`` each, beyond which it is dropped too: a flood of them cannot take the
  memory either.
- The node may drop a packet it takes (``discard``), counted here too: the encoder, on the
  real-time clock, those of a fixation two older than the newest plan the inbox has heard
  (``superseded``: it will be skipped, so they are not decoded; ``newest_plan``).

Each item keeps the epoch its sample was tagged with (``aec_events.restart``; None untagged), so
the node's thread decodes a packet with that epoch's decoder and drops what is of another epoch.

Memory held is at most ``event_bytes + small_messages * small_message_bytes``.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from dataclasses import dataclass

from .codec import TYPES, packet_event_count
from .messages import EventPacket, SaccadeMarker

EVENT_PACKET_TYPE = TYPES[EventPacket]
MB = 1 << 20
MAX_PACKET_BYTES = 16 * MB    # 3.7 M events of a storm's 4.3 B each: 0.3 s of a DAVIS346 at its readout limit
SMALL_MESSAGES = 4096         # a fixation brings a node at most 15: minutes of backlog
SMALL_MESSAGE_BYTES = 4096    # ours are 60-200 B
DROP_REASONS = ("inbox_full", "oversized", "superseded")


@dataclass(frozen=True)
class PendingPacket:
    """An event packet as a subscriber got it, to be decoded: its key, CDR bytes and events."""
    key: str
    payload: bytes
    events: int


class Inbox:
    """A first-in first-out queue within a budget of ``PendingPacket``s and decoded messages,
    each with its receive time and epoch; thread-safe (``put_*`` from the subscribers' threads, ``get``
    from the node's)."""

    def __init__(self, event_bytes: int, max_packet_bytes: int = MAX_PACKET_BYTES,
                 small_messages: int = SMALL_MESSAGES, small_message_bytes: int = SMALL_MESSAGE_BYTES):
        self.event_bytes = int(event_bytes)
        self.max_packet_bytes = min(int(max_packet_bytes), self.event_bytes)
        self.small_messages, self.small_message_bytes = int(small_messages), int(small_message_bytes)
        self._items: deque = deque()   # (receive time ns, PendingPacket or message, epoch or None)
        self._ready = threading.Condition()
        self.held_event_bytes = 0
        self.held_small = 0
        self.peak_event_bytes = 0
        self.peak_small = 0
        self.largest_packet_bytes = 0  # of those held: its decoding is the node's largest transient
        self.newest_plan = -1          # the newest fixation a plan marker put here announced
        self.kept = {"event_packets": 0, "events": 0, "bytes": 0, "messages": 0}
        self.dropped = {reason: {"event_packets": 0, "events": 0, "bytes": 0, "messages": 0}
                        for reason in DROP_REASONS}

    def put_packet(self, t_ns: int, key: str, payload: bytes, epoch: int | None = None) -> str | None:
        """Hold an event packet's CDR bytes; None if held, else the reason it was dropped
        (counted, with its events)."""
        size, events = len(payload), packet_event_count(payload)
        with self._ready:
            if size > self.max_packet_bytes:
                reason = "oversized"
            else:
                reason = "inbox_full" if self.held_event_bytes + size > self.event_bytes else None
            self._count(self.kept if reason is None else self.dropped[reason], events, size)
            if reason is None:
                self.largest_packet_bytes = max(self.largest_packet_bytes, size)
                self.held_event_bytes += size
                self.peak_event_bytes = max(self.peak_event_bytes, self.held_event_bytes)
                self._hold(t_ns, PendingPacket(key, payload, events), epoch)
        return reason

    def discard(self, packet: PendingPacket, reason: str) -> None:
        """Count a packet taken from here that the node drops undecoded."""
        with self._ready:
            self._count(self.dropped[reason], packet.events, len(packet.payload))

    @staticmethod
    def _count(counts: dict, events: int, size: int) -> None:
        counts["event_packets"] += 1
        counts["events"] += events
        counts["bytes"] += size

    def put_message(self, t_ns: int, message, size: int, epoch: int | None = None) -> str | None:
        """Hold a decoded message of ``size`` bytes of CDR; None if held, else the reason it
        was dropped (counted)."""
        with self._ready:
            if size > self.small_message_bytes:
                reason = "oversized"
            else:
                reason = "inbox_full" if self.held_small >= self.small_messages else None
            (self.kept if reason is None else self.dropped[reason])["messages"] += 1
            if reason is None:
                if isinstance(message, SaccadeMarker) and message.kind == "plan":
                    self.newest_plan = max(self.newest_plan, message.fixation)
                self.held_small += 1
                self.peak_small = max(self.peak_small, self.held_small)
                self._hold(t_ns, message, epoch)
        return reason

    def _hold(self, t_ns: int, item, epoch: int | None) -> None:
        self._items.append((t_ns, item, epoch))
        self._ready.notify()

    def get(self, timeout: float | None = None) -> tuple:
        """(receive time ns, PendingPacket or message, epoch) of the oldest item, waiting up to
        ``timeout`` s for one (None: for ever); queue.Empty if none came."""
        with self._ready:
            if not self._ready.wait_for(lambda: self._items, timeout):
                raise queue.Empty
            t_ns, item, epoch = self._items.popleft()
            if isinstance(item, PendingPacket):
                self.held_event_bytes -= len(item.payload)
            else:
                self.held_small -= 1
            return t_ns, item, epoch

    def get_nowait(self) -> tuple:
        return self.get(timeout=0)

    def stats(self) -> dict:
        with self._ready:
            return {"event_bytes": self.event_bytes, "max_packet_bytes": self.max_packet_bytes,
                    "small_messages": self.small_messages, "small_message_bytes": self.small_message_bytes,
                    "peak_event_bytes": self.peak_event_bytes, "peak_small_messages": self.peak_small,
                    "largest_packet_bytes": self.largest_packet_bytes,
                    "kept": dict(self.kept), "dropped": {k: dict(v) for k, v in self.dropped.items()}}
