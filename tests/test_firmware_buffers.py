"""The chip's event rings: packing, both keep rules, time overflow, and the address filter with
them on a real recording."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from aec_events.address_filter import AddressFilter
from aec_events.build import build_address_filter, build_eyes, build_source
from aec_events.config import TrainConfig
from aec_events.events import EVENT_DTYPE
from firmware_model import formats as F
from firmware_model.blocks import FirmwareError
from firmware_model.buffers import EPOCH_US, EventRing, pack_events, unpack_events

RECORDING = Path(__file__).resolve().parents[1] / "recordings" / "emulator_o10.mcap"


def events(n, t0=5_000_000, seed=0):
    rng = np.random.default_rng(seed)
    e = np.empty(n, EVENT_DTYPE)
    e["t"] = t0 + np.cumsum(rng.integers(0, 40, n))
    e["x"] = rng.integers(0, 346, n)
    e["y"] = rng.integers(0, 260, n)
    e["p"] = rng.integers(0, 2, n).astype(bool)
    return e


def fill(ring, stream, chunks):
    for part in np.array_split(stream, chunks):
        ring.append(part)


def test_packed_events_are_eight_bytes_and_round_trip():
    e = events(1000)
    base = int(e["t"][0]) // EPOCH_US * EPOCH_US
    packed = np.empty(len(e), F.BUFFER_EVENT_DTYPE)
    pack_events(e, base, packed)
    assert F.BUFFER_EVENT_DTYPE.itemsize == 8
    assert np.array_equal(unpack_events(packed, base), e)


@pytest.mark.parametrize("chunks", [1, 3, 17])
def test_keep_oldest_holds_the_first_events_and_counts_the_rest(chunks):
    stream = events(1000)
    ring = EventRing(300, keep="oldest")
    fill(ring, stream, chunks)
    assert np.array_equal(ring.view(), stream[:300])
    assert ring.overflow == 700 and ring.size == 300


@pytest.mark.parametrize("chunks", [1, 3, 17, 1000])
def test_keep_newest_holds_the_last_events_in_order_across_wraps(chunks):
    stream = events(1000)
    ring = EventRing(300, keep="newest")
    fill(ring, stream, chunks)
    assert np.array_equal(ring.view(), stream[-300:])
    assert ring.overflow == 700 and ring.size == 300
    if len(stream) // chunks < 300:           # appends smaller than the ring: it wrapped
        assert ring.start == 100


def test_a_ring_below_capacity_holds_everything_and_clear_empties_it():
    for keep in ("oldest", "newest"):
        ring = EventRing(300, keep=keep)
        stream = events(250)
        fill(ring, stream, 5)
        assert np.array_equal(ring.view(), stream) and ring.overflow == 0
        ring.clear()
        assert len(ring.view()) == 0
        later = events(10, t0=9_000_000)
        ring.append(later)
        assert np.array_equal(ring.view(), later)


def test_the_base_is_epoch_aligned_so_ticks_keep_their_place_in_an_epoch():
    ring = EventRing(100)
    ring.append(events(50, t0=123_456_789))
    assert ring.base_us % (F.EPOCH_TICKS << F.TICK_SHIFT) == 0
    assert ring.base_us <= 123_456_789


def test_an_event_too_late_for_the_time_field_is_dropped_and_counted():
    e = events(3)
    e["t"] = [10_000_000, 10_000_000 + (1 << 30), 10_000_000 + (1 << 31) + EPOCH_US]
    ring = EventRing(10)
    ring.append(e)
    assert ring.time_overflow == 1 and ring.overflow == 1
    assert np.array_equal(ring.view(), e[:2])


def test_bad_rings_are_clear_errors():
    with pytest.raises(FirmwareError, match="capacity"):
        EventRing(0)
    with pytest.raises(FirmwareError, match="keep"):
        EventRing(10, keep="random")


def test_the_firmware_run_gets_rings_and_the_same_fixations_on_a_recording():
    config = TrainConfig(recording=str(RECORDING), prefetch_fixations=0, threads=1)
    got = {}
    for encoder in ("event", "firmware"):
        c = dataclasses.replace(config, encoder=encoder)
        _, eyes = build_eyes(c)
        address_filter = build_address_filter(c)
        source = build_source(c, eyes, address_filter, worker="thread")
        try:
            got[encoder] = [source.next().events for _ in range(4)]
        finally:
            source.close()
        ring = isinstance(address_filter.pre["left"], EventRing)
        assert ring == (encoder == "firmware")
    assert sum(len(f.post_left) + len(f.pre_left) for f in got["firmware"]) > 1000
    for a, b in zip(got["event"], got["firmware"]):
        for name in ("pre_left", "pre_right", "post_left", "post_right"):
            assert np.array_equal(getattr(a, name), getattr(b, name))


def test_a_full_pre_ring_keeps_the_target_events_nearest_the_onset():
    from aec_events.messages import EventPacket, SaccadeMarker
    from firmware_model.buffers import ring_buffers
    f = AddressFilter(capacity=100, buffers=ring_buffers(100))
    f.on_marker(SaccadeMarker("plan", 1_000_000, 0, (173.0, 130.0), (173.0, 130.0)))
    stream = events(500, t0=1_000_010)
    stream["x"], stream["y"] = 173, 130
    f.on_events(EventPacket("left", 1_000_000, 1_100_000, stream))
    assert np.array_equal(f.pre["left"].view(), stream[-100:])
    assert f.overflow == 400
