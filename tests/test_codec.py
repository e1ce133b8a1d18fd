"""One codec for zenoh and MCAP: messages <-> CDR, events <-> EVT 3.0 in the upstream convention
(absolute 24-bit sensor time in the words, read by stateful decoders that ignore time_base)."""

from pathlib import Path

import numpy as np
import pytest

from aec_events import codec
from aec_events.events import make_events, sort_events
from aec_events.messages import EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand

BAG = Path(__file__).resolve().parent / "data" / "evt3_trigger_bag"
PACKET_TYPE = "event_camera_msgs/msg/EventPacket"


def random_events(n=5000, t0=1_000_000, span=40_000, seed=0):
    rng = np.random.default_rng(seed)
    return sort_events(make_events(t0 + rng.integers(0, span, n), rng.integers(0, 346, n),
                                   rng.integers(0, 260, n), rng.random(n) < 0.5))


def stream(eye, start_us, end_us, packet_us, seed):
    """Consecutive packets of random events (some empty) over [start_us, end_us)."""
    rng = np.random.default_rng(seed)
    return [EventPacket(eye, int(a), int(a) + packet_us,
                        random_events(int(rng.integers(0, 3)) * int(rng.integers(0, 40)), int(a), packet_us,
                                      seed + i))
            for i, a in enumerate(range(start_us, end_us, packet_us))]


def test_event_packets_round_trip_in_the_upstream_convention():
    import evt3
    events = random_events()
    packet = EventPacket("right", 1_000_000, 1_040_000, events)
    encoder = codec.MessageEncoder()
    typename, payload = encoder.encode(packet)
    assert typename == PACKET_TYPE
    back = codec.decode(typename, payload, "aec/sensor/right/events")
    assert back.eye == "right" and back.t_start_us == 1_000_000 and back.t_end_us == 1_040_000
    assert np.array_equal(back.events, events) and back.seq == 0
    msg = codec.typestore().deserialize_cdr(payload, typename)
    assert msg.encoding == "evt3" and msg.width == 346 and msg.height == 260 and msg.time_base == 0
    assert msg.header.frame_id == "right_camera_optical_frame"
    assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == int(events["t"][0]) * 1000
    words = np.frombuffer(bytes(msg.events), "<u2")
    assert list(words[:2] >> 12) == [8, 6]  # TIME_HIGH, TIME_LOW of the packet's start
    # the words carry absolute time: the evt3 package reads the events without time_base
    decoded = evt3.decode_bytes(bytes(msg.events), sensor_width=346, sensor_height=260)
    assert np.array_equal(decoded.x, events["x"]) and np.array_equal(decoded.y, events["y"])
    assert np.array_equal(decoded.polarity.astype(bool), events["p"])
    assert np.array_equal(decoded.timestamp.astype(np.int64), events["t"])
    # seq counts each topic's packets; an empty packet's stamp is its start
    assert [codec.typestore().deserialize_cdr(encoder.encode(p)[1], typename).seq
            for p in (packet, EventPacket("left", 5, 9, events[:0]), packet)] == [1, 0, 2]
    empty = codec.typestore().deserialize_cdr(encoder.encode(EventPacket("left", 5, 9, events[:0]))[1], typename)
    assert empty.header.stamp.nanosec == 5000
    # a bag's frame id is any string: the eye comes from the topic
    msg.header.frame_id = "camera0"
    foreign = bytes(codec.typestore().serialize_cdr(msg, typename))
    assert codec.decode(typename, foreign, "/stereo/left/events").eye == "left"
    with pytest.raises(codec.CodecError, match="neither names one eye"):
        codec.decode(typename, foreign, "/event_camera/events")


@pytest.mark.parametrize("start_s", [5, 16])
def test_a_stream_decodes_at_its_emitted_times_through_decoders_that_ignore_time_base(start_s):
    """>= 30 s of two topics (20 ms and 100 ms packets) from 5 s, or just before the 24-bit clock
    rolls over at 16.78 s: each topic's words through one stateful decoder, ours as upstream's
    (no stamps) and the evt3 package's, give the emitted times; so do our per-topic messages."""
    import evt3
    start_us = start_s * 1_000_000 + 700_000
    sent = {"left": stream("left", start_us, start_us + 31_000_000, 20_000, 1),
            "right": stream("right", start_us, start_us + 31_000_000, 100_000, 2)}
    encoder, messages = codec.MessageEncoder(), codec.MessageDecoder()
    for eye, packets in sent.items():
        ours, theirs = codec.Evt3Decoder(), evt3.Decoder(346, 260)
        got, got_evt3 = [], []
        for k, packet in enumerate(packets):
            typename, payload = encoder.encode(packet)
            msg = codec.typestore().deserialize_cdr(payload, typename)
            assert msg.seq == k and msg.time_base == 0
            got.append(ours.decode(msg.events))
            assert (ours.start_us, ours.time_us) == (packet.t_start_us, packet.t_end_us)
            got_evt3.append(np.asarray(theirs.feed(bytes(msg.events)).timestamp, np.int64))
            back = messages.decode(typename, payload, f"aec/sensor/{eye}/events")
            assert (back.t_start_us, back.t_end_us, back.seq) == (packet.t_start_us, packet.t_end_us, k)
            assert np.array_equal(back.events, packet.events)
        emitted = np.concatenate([p.events for p in packets])
        assert len(emitted) > 1000 and emitted["t"][-1] - emitted["t"][0] > 30_000_000
        assert np.array_equal(np.concatenate(got), emitted)
        assert np.array_equal(np.concatenate(got_evt3), emitted["t"])


def test_a_consumer_that_joins_mid_stream_and_the_rollover_rules_of_upstream():
    packets = stream("left", 40_000_000, 41_000_000, 10_000, 3)
    encoder = codec.MessageEncoder()
    payloads = [encoder.encode(p)[1] for p in packets]
    # ours carries the clock's upper bits in header.stamp: a late subscriber decodes exact times
    late = codec.MessageDecoder()
    for packet, payload in zip(packets[50:], payloads[50:]):
        back = late.decode(PACKET_TYPE, payload, "aec/sensor/left/events")
        assert np.array_equal(back.events, packet.events) and back.t_end_us == packet.t_end_us
    # upstream's decoder has only the words: it counts rollovers from where it joins
    bare = codec.Evt3Decoder()
    msg = codec.typestore().deserialize_cdr(payloads[50], PACKET_TYPE)
    events = bare.decode(msg.events)
    assert np.array_equal(events["t"], packets[50].events["t"] % codec.EVT3_CLOCK_US)
    # a stream that begins without time words: nothing until TIME_HIGH then TIME_LOW; a TIME_HIGH
    # back by <= 10 steps is no rollover, by more it is one
    words = np.array([0x2005, 0x8003, 0x0007, 0x2001, 0x6010, 0x2002, 0x8001, 0x6000, 0x2003,
                      0x8000 | 4095, 0x8002, 0x2004], "<u2")
    decoder = codec.Evt3Decoder()
    events = decoder.decode(words.tobytes())
    assert list(events["x"]) == [2, 3, 4] and list(events["y"]) == [0, 0, 0]
    assert list(events["t"]) == [3 << 12 | 0x10, 1 << 12, (1 << 24) + (2 << 12)]
    # the next packet goes on from there: no time words, the last y and time carry over
    assert list(decoder.decode(np.array([0x0009, 0x2008], "<u2").tobytes())[["t", "y"]].tolist()) == \
        [((1 << 24) + (2 << 12), 9)]


def test_vector_words_and_triggers_decode_as_upstream_reads_them():
    # TIME_HIGH, TIME_LOW, y 5, base x 100 (ON), VECT_12 bits 0 and 11, VECT_8 bit 1, trigger
    words = np.array([0x8001, 0x6002, 0x0005, 0x3800 | 100, 0x4000 | 0x801, 0x5002, 0xA101], "<u2")
    events, triggers = codec.Evt3Decoder().decode(words.tobytes(), triggers=True)
    assert list(events["x"]) == [100, 111, 113] and events["p"].all() and (events["y"] == 5).all()
    assert (events["t"] == 4098).all()
    assert triggers.tolist() == [(4098, 1, 1)]


def test_the_real_prophesee_bag_decodes_as_upstream_decodes_it():
    """event_camera_codecs' own evt3 test bag (a Prophesee camera through the ROS 2 driver):
    per-topic decoding gives the checksums of upstream's decoder test; the evt3 package agrees
    event by event; its events cut into packets round-trip through our encoder."""
    import evt3
    from rosbags.rosbag2 import Reader
    with Reader(BAG) as reader:
        raw = [(c.topic, data) for c, _, data in reader.messages()]
    messages = codec.MessageDecoder()
    with pytest.raises(codec.CodecError, match="/event_camera/events"):
        messages.decode(PACKET_TYPE, raw[0][1], raw[0][0])
    packets = [messages.decode(PACKET_TYPE, data, topic, eye="left") for topic, data in raw]
    assert [p.seq for p in packets] == list(range(packets[0].seq, packets[0].seq + len(raw)))
    events = np.concatenate([p.events for p in packets])
    # upstream's checksums (event_camera_codecs test/decoder_test.cpp, evt3_decode): ns, x, y, p
    assert int(events["t"].sum()) * 1000 == 1222326831810000
    assert (int(events["x"].sum()), int(events["y"].sum()), int(events["p"].sum())) == (42078718, 31656267, 41439)
    trigger_decoder, triggers = codec.Evt3Decoder(1280, 720), []
    for _, data in raw:
        triggers.append(trigger_decoder.decode(codec.typestore().deserialize_cdr(data, PACKET_TYPE).events,
                                               triggers=True)[1])
    triggers = np.concatenate(triggers)
    assert (int(triggers["t"].sum()) * 1000, int(triggers["edge"].sum()), int(triggers["id"].sum())) == \
        (29096982000, 1, 0)
    # many of the bag's packets start mid-stream (no leading TIME_HIGH); times never go back
    firsts = [np.frombuffer(bytes(codec.typestore().deserialize_cdr(d, PACKET_TYPE).events[:2]), "<u2")[0] >> 12
              for _, d in raw]
    assert sum(f != 8 for f in firsts) > 10 and np.all(np.diff(events["t"]) >= 0)
    theirs = evt3.Decoder(1280, 720)
    fed = [theirs.feed(bytes(codec.typestore().deserialize_cdr(d, PACKET_TYPE).events)) for _, d in raw]
    for name, column in (("timestamp", "t"), ("x", "x"), ("y", "y"), ("polarity", "p")):
        assert np.array_equal(np.concatenate([np.asarray(getattr(f, name)) for f in fed]).astype(events[column].dtype),
                              events[column])
    t = events["t"]
    edges = np.arange(int(t[0]), int(t[-1]) + 10_001, 10_000)
    cuts = np.searchsorted(t, edges)
    encoder, again = codec.MessageEncoder(), codec.MessageDecoder()
    back = [again.decode(*encoder.encode(EventPacket("left", int(a), int(b), events[i:j], -1, 1280, 720)),
                         "aec/sensor/left/events").events
            for a, b, i, j in zip(edges[:-1], edges[1:], cuts[:-1], cuts[1:])]
    assert np.array_equal(np.concatenate(back), events)


def test_the_other_messages_round_trip():
    for message in (SaccadeMarker("plan", 123_456, 4, (81.5, 60.25), (70.0, 62.0)),
                    SaccadeMarker("onset", 130_000, 4), Joints(77, 1.5, -2.25, 5.0, 3, "post"),
                    TorsionCommand(9, 2, 0.5, 1.0, -0.25, 2.0, 7),
                    TorsionCommand(9, 2, 0.5, 1.0, -0.25, 2.0, 7, "controller", 1_765_000_000_000_001),
                    Reward(9, 2, -0.91, (0.5, 0.41))):
        back = codec.decode(*codec.encode(message))
        if isinstance(message, SaccadeMarker) and message.kind != "plan":
            assert np.isnan(back.target_left_px).all() and back.kind == message.kind
        else:
            assert back == message


def test_a_torsion_command_of_the_layout_before_controller_and_seq_reads_without_them():
    from aec_events.recording import RecordingReader
    layout = codec.EARLIER_LAYOUTS[codec.TYPES[TorsionCommand]]
    earlier = codec.typestore().types[layout]
    header = codec.to_ros(Reward(9, 0, 0.0))[1].header
    payload = bytes(codec.typestore().serialize_cdr(earlier(
        header=header, iteration=2, fixation=0, cycloversion_deg=0.5, cyclovergence_deg=1.0, left_deg=0.0,
        right_deg=1.0, pre_cycloversion_deg=-0.25, pre_cyclovergence_deg=2.0), layout))
    assert codec.decode(codec.TYPES[TorsionCommand], payload) == TorsionCommand(9, 2, 0.5, 1.0, -0.25, 2.0, 0)
    with pytest.raises(codec.CodecError, match="malformed"):   # neither layout
        codec.decode(codec.TYPES[TorsionCommand], payload[:-4])
    # the shipped lock-step recording holds 20 of them
    shipped = Path(__file__).resolve().parents[1] / "recordings" / "up_lockstep.mcap"
    recorded = [m for _, m, _ in RecordingReader(shipped).messages(
        keys=["aec/controller/torsion"])]
    assert len(recorded) == 20 and {(m.controller, m.seq) for m in recorded} == {("", 0)}


def test_bad_payloads_are_clear_errors():
    typename, payload = codec.encode(Joints(1, 0.0, 0.0, 4.0))
    with pytest.raises(codec.CodecError, match="malformed"):
        codec.decode(typename, payload[:7])
    with pytest.raises(codec.CodecError, match="unknown message type"):
        codec.decode("aec_msgs/msg/Nope", payload)
    with pytest.raises(codec.CodecError, match="sorted"):
        codec.encode_evt3(random_events()[::-1], 1_000_000)
    with pytest.raises(codec.CodecError, match="outside the 300 x 260 sensor"):
        codec.encode_evt3(random_events(), 1_000_000, None, 300, 260)
    with pytest.raises(codec.CodecError, match="whole number"):
        codec.decode_evt3(b"\x00\x80\x01")
    with pytest.raises(codec.CodecError, match="word 2: code 9 is not EVT 3.0"):
        codec.decode_evt3(np.array([0x8000, 0x6000, 0x9000], "<u2").tobytes())
    msg = codec.to_ros(EventPacket("left", 0, 10, random_events(10, t0=0, span=10)))[1]
    msg.encoding = "mono"
    payload = bytes(codec.typestore().serialize_cdr(msg, PACKET_TYPE))
    with pytest.raises(codec.CodecError, match="only evt3"):
        codec.decode(PACKET_TYPE, payload, "aec/sensor/left/events")
