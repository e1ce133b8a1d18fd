"""MCAP recordings: third-party readers read them; a recorded run replays to the same learning."""

from pathlib import Path

import numpy as np
import pytest
import torch

from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.policy_file import policy_state
from aec_events.messages import PICTURES, EventPacket, Reward
from aec_events.recording import RecordedSensor, RecordingError, RecordingReader, RecordingWriter
from aec_events.build import build_eyes
from aec_events.codec import FORMAT, PICTURE_TYPES

CONFIG = TrainConfig(iterations=30, n_subspaces=16, threads=1, seed=2)


@pytest.fixture(scope="module")
def sensor_messages():
    _, eyes = build_eyes(CONFIG)
    return [m for _ in range(3) for m in eyes.deliver().messages]


def write(path, messages, chunk_size=1 << 20, **info):
    with RecordingWriter(path, info, chunk_size=chunk_size) as writer:
        for message in messages:
            writer.write(message)
    return path


def test_a_recording_reads_with_the_mcap_packages_and_the_evt3_decoder(tmp_path, sensor_messages):
    import evt3
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path = write(tmp_path / "r.mcap", sensor_messages, config=CONFIG.to_dict())
    packets = [m for m in sensor_messages if isinstance(m, EventPacket)]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert all(chunk.compression == "zstd" for chunk in summary.chunk_indexes)
        assert any(m.name == "aec-events" for m in reader.iter_metadata())
        decoded = [(channel.topic, msg) for schema, channel, _, msg in reader.iter_decoded_messages(log_time_order=False)
                   if schema.name not in PICTURE_TYPES.values()]  # the pictures: tests/test_pictures.py
    assert len(decoded) == len(sensor_messages)
    event_msgs = [(topic, msg) for topic, msg in decoded if topic.endswith("/events")]
    assert len(event_msgs) == len(packets)
    decoders = {topic: evt3.Decoder(346, 260) for topic, _ in event_msgs}  # one per topic, as upstream
    for (topic, msg), packet in zip(event_msgs, packets):
        assert msg.encoding == "evt3" and msg.header.frame_id == f"{packet.eye}_camera_optical_frame"
        assert topic == f"/aec/sensor/{packet.eye}/events" and msg.time_base == 0
        events = decoders[topic].feed(bytes(msg.events))
        assert np.array_equal(events.x, packet.events["x"]) and np.array_equal(events.y, packet.events["y"])
        assert np.array_equal(events.timestamp.astype(np.int64), packet.events["t"])
        assert np.array_equal(events.polarity.astype(bool), packet.events["p"])
    assert [msg.seq for topic, msg in event_msgs if topic.endswith("left/events")] == list(range(len(packets) // 2))


def test_our_reader_gives_back_the_messages_and_names_bad_files(tmp_path, sensor_messages):
    path = write(tmp_path / "r.mcap", sensor_messages, chunk_size=1 << 16, config=CONFIG.to_dict())
    reader = RecordingReader(path)
    assert reader.info["config"]["seed"] == CONFIG.seed and not reader.truncated
    assert reader.format == FORMAT and reader.info["format"] == FORMAT
    back = [m for _, m, _ in reader.messages() if not isinstance(m, PICTURES)]
    assert len(back) == len(sensor_messages)
    for a, b in zip(back, sensor_messages):
        assert type(a) is type(b)
        if isinstance(a, EventPacket):
            assert np.array_equal(a.events, b.events)
        else:
            assert a == b or a.kind != "plan" and a.kind == b.kind
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) * 2 // 3])
    cut = RecordingReader(tmp_path / "cut.mcap")
    assert cut.truncated
    with pytest.raises(RecordingError, match="cut.mcap: truncated or corrupt"):
        list(cut.messages())
    kept = [m for _, m, _ in cut.messages(allow_truncated=True) if not isinstance(m, PICTURES)]  # to its last whole chunk
    assert 0 < len(kept) < len(sensor_messages)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="junk.mcap: not an MCAP file"):
        RecordingReader(tmp_path / "junk.mcap")
    future = write(tmp_path / "future.mcap", [Reward(1, 0, -1.0)], format=FORMAT + 1)
    with pytest.raises(RecordingError, match=f"future.mcap: wire format {FORMAT + 1}, newer"):
        RecordingReader(future)
    only_rewards = write(tmp_path / "rewards.mcap", [Reward(1, 0, -1.0)])
    with pytest.raises(RecordingError, match="rewards.mcap: no channel /aec/sensor/joints"):
        RecordedSensor(only_rewards)


def test_a_recorded_sensor_loops_forward_in_time(tmp_path, sensor_messages):
    sensor = RecordedSensor(write(tmp_path / "r.mcap", sensor_messages))
    fixations = [sensor.next_fixation() for _ in range(7)]
    assert [f.index for f in fixations] == list(range(7))
    starts = [f.pre_commanded.t_us for f in fixations]
    assert all(b > a for a, b in zip(starts, starts[1:]))
    assert fixations[3].post_commanded.as_array() == pytest.approx(fixations[0].post_commanded.as_array())


def test_training_from_a_recording_learns_what_the_live_run_learned(tmp_path):
    live = EmbeddedTrainer(CONFIG, record=tmp_path / "live.mcap")
    live.train(progress=False)
    replayed = TrainConfig(**{**CONFIG.to_dict(), "recording": str(tmp_path / "live.mcap")})
    replay = EmbeddedTrainer(replayed, record=tmp_path / "replay.mcap")
    replay.train(progress=False)

    def rewards(path):
        return [m for k, m, _ in RecordingReader(path).messages() if isinstance(m, Reward)]
    assert len(rewards(tmp_path / "live.mcap")) == CONFIG.iterations
    assert rewards(tmp_path / "replay.mcap") == rewards(tmp_path / "live.mcap")
    for name, parameters in policy_state(live)["policies"].items():
        assert torch.equal(policy_state(replay)["policies"][name], parameters)
    # a run longer than its recording goes round it again
    longer = EmbeddedTrainer(TrainConfig(**{**replayed.to_dict(), "iterations": 70}))
    longer.train(progress=False)
    assert longer.iteration == 70 and longer.source.state_dict()["position"] == 7


RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def test_the_sample_recordings_hold_what_their_readme_says():
    from aec_events.transport import KEYS
    emulated = RecordingReader(RECORDINGS / "emulator_o10.mcap")
    assert emulated.info["config"]["offset_deg"] == 10 and emulated.info["fixations"] == 3
    assert set(emulated.channels()) == {KEYS["joints"], KEYS["saccade"], KEYS["left_events"], KEYS["right_events"]}
    assert emulated.channels()[KEYS["joints"]][1] == 6
    run = RecordingReader(RECORDINGS / "up_lockstep.mcap").channels()
    assert run[KEYS["torsion"]][1] == 20 and run[KEYS["reward"]][1] == 20
    real = RecordingReader(RECORDINGS / "davis346_sample.mcap")
    assert real.info["cameras"]["left"]["events"] == 117_667
    assert sum(len(m.events) for _, m, _ in real.messages()) == 117_667
    assert all(RecordingReader(RECORDINGS / name).format == FORMAT for name in
               ("emulator_o10.mcap", "up_lockstep.mcap", "davis346_sample.mcap"))


def test_a_recording_of_the_first_format_still_reads_and_replays_in_the_current_one():
    """tests/data/davis346_sample_format1.mcap: the DAVIS346 sample as aec-events 0.1.0 wrote it
    (event times after each packet's time_base, no format in the metadata)."""
    from aec_events.codec import MessageDecoder
    from aec_events.importers import read_aedat4
    old = RecordingReader(Path(__file__).resolve().parent / "data" / "davis346_sample_format1.mcap")
    assert old.format == 1 and "format" not in old.info
    events = np.concatenate([m.events for _, m, _ in old.messages()])
    assert np.array_equal(events, read_aedat4(Path(__file__).resolve().parent / "data" / "davis346-sample.aedat4")[0])
    new = [m for _, m, _ in RecordingReader(RECORDINGS / "davis346_sample.mcap").messages()]
    back = [m for _, m, _ in old.messages()]
    assert [(m.t_start_us, m.t_end_us) for m in back] == [(m.t_start_us, m.t_end_us) for m in new]
    # what a replay publishes: the packets in the current convention, at their times (~1.6e15 us)
    decoder = MessageDecoder()
    again = [decoder.decode(r.typename, r.payload, r.key) for r in old.wire_records()]
    assert all(np.array_equal(a.events, b.events) for a, b in zip(again, back)) and len(again) == len(back)
