"""One codec for zenoh and MCAP: messages <-> CDR, events <-> EVT 3.0 (third-party decoder)."""

import numpy as np
import pytest

from aec_events import codec
from aec_events.events import make_events, sort_events
from aec_events.messages import EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand


def random_events(n=5000, t0=1_000_000, span=40_000, seed=0):
    rng = np.random.default_rng(seed)
    return sort_events(make_events(t0 + rng.integers(0, span, n), rng.integers(0, 346, n),
                                   rng.integers(0, 260, n), rng.random(n) < 0.5))


def test_event_packets_round_trip_and_the_third_party_decoder_reads_them():
    import evt3
    events = random_events()
    packet = EventPacket("right", 1_000_000, 1_040_000, events, 7)
    typename, payload = codec.encode(packet)
    assert typename == "event_camera_msgs/msg/EventPacket"
    back = codec.decode(typename, payload)
    assert back.eye == "right" and back.t_start_us == 1_000_000 and back.t_end_us == 1_040_000
    assert np.array_equal(back.events, events)
    # the EVT 3.0 words inside, read by the evt3 package directly
    msg = codec.typestore().deserialize_cdr(payload, typename)
    assert msg.encoding == "evt3" and msg.width == 346 and msg.height == 260
    decoded = evt3.decode_bytes(bytes(msg.events), sensor_width=346, sensor_height=260)
    assert np.array_equal(decoded.x, events["x"]) and np.array_equal(decoded.y, events["y"])
    assert np.array_equal(decoded.polarity.astype(bool), events["p"])
    assert np.array_equal(decoded.timestamp.astype(np.int64) + msg.time_base // 1000, events["t"])


def test_the_other_messages_round_trip():
    for message in (SaccadeMarker("plan", 123_456, 4, (81.5, 60.25), (70.0, 62.0)),
                    SaccadeMarker("onset", 130_000, 4), Joints(77, 1.5, -2.25, 5.0, 3, "post"),
                    TorsionCommand(9, 2, 0.5, 1.0, -0.25, 2.0, 7), Reward(9, 2, -0.91, (0.5, 0.41))):
        back = codec.decode(*codec.encode(message))
        if isinstance(message, SaccadeMarker) and message.kind != "plan":
            assert np.isnan(back.target_left_px).all() and back.kind == message.kind
        else:
            assert back == message


def test_bad_payloads_are_clear_errors():
    typename, payload = codec.encode(Joints(1, 0.0, 0.0, 4.0))
    with pytest.raises(codec.CodecError, match="malformed"):
        codec.decode(typename, payload[:7])
    with pytest.raises(codec.CodecError, match="unknown message type"):
        codec.decode("aec_msgs/msg/Nope", payload)
    with pytest.raises(codec.CodecError, match="sorted"):
        codec.encode_evt3(random_events()[::-1], 1_000_000)
    with pytest.raises(codec.CodecError, match="whole number"):
        codec.decode_evt3(b"\x00\x80\x01", 0)
    msg = codec.to_ros(EventPacket("left", 0, 10, random_events(10, t0=0, span=10), 0))[1]
    msg.encoding = "mono"
    payload = bytes(codec.typestore().serialize_cdr(msg, "event_camera_msgs/msg/EventPacket"))
    with pytest.raises(codec.CodecError, match="only evt3"):
        codec.decode("event_camera_msgs/msg/EventPacket", payload)
