"""Real recordings import into our MCAP; bad camera files are clear errors."""

from pathlib import Path

import numpy as np
import pytest

from aec_events.importers import export_aedat4, import_recording
from aec_events.recording import RecordingError, RecordingReader
from aec_events.transport import KEYS

SAMPLE = Path(__file__).resolve().parent / "data" / "davis346-sample.aedat4"   # tests/data/README.md


def test_the_real_davis346_file_imports_as_the_aedat_reader_sees_it(tmp_path):
    import aedat
    decoder = aedat.Decoder(str(SAMPLE))
    stream = next(s for s in decoder.id_to_stream().values() if s["type"] == "events")
    chunks = [p["events"] for p in decoder if "events" in p]
    t = np.concatenate([c["t"] for c in chunks]).astype(np.int64)

    summary = import_recording(tmp_path / "real.mcap", left=SAMPLE)
    reader = RecordingReader(tmp_path / "real.mcap")
    packets = [m for _, m, _ in reader.messages([KEYS["left_events"]])]
    events = np.concatenate([p.events for p in packets])
    assert len(events) == len(t) == summary["cameras"]["left"]["events"]
    assert (packets[0].width, packets[0].height) == (stream["width"], stream["height"]) == (346, 260)
    assert events["t"][0] == t[0] and events["t"][-1] == t[-1]
    assert "/aec/sensor/joints" in reader.info["absent"]
    # and back out to AEDAT4 for DV users: the same events
    assert export_aedat4(tmp_path / "real.mcap", tmp_path / "back.aedat4") == len(t)
    back = np.concatenate([p["events"]["t"] for p in aedat.Decoder(str(tmp_path / "back.aedat4")) if "events" in p])
    assert np.array_equal(back.astype(np.int64), t)


def test_a_silence_of_whole_packets_is_one_packet_so_an_import_costs_what_its_events_hold(tmp_path):
    # three events an hour apart: a packet each 10 ms over the span would be 720 000 packets
    t = np.array([0, 3_600_000_000, 7_200_000_005])
    np.savez(tmp_path / "quiet.npz", t=t, x=np.array([1, 2, 3]), y=np.array([4, 5, 6]), p=np.array([1, 0, 1]) > 0)
    summary = import_recording(tmp_path / "quiet.mcap", left=tmp_path / "quiet.npz")
    with RecordingReader(tmp_path / "quiet.mcap") as reader:
        packets = [m for _, m, _ in reader.messages([KEYS["left_events"]])]
    assert [(p.t_start_us, p.t_end_us, len(p.events)) for p in packets] == [
        (0, 10_000, 1), (10_000, 3_600_000_000, 0), (3_600_000_000, 3_600_010_000, 1),
        (3_600_010_000, 7_200_000_000, 0), (7_200_000_000, 7_200_010_000, 1)]
    assert summary["messages"]["aec/sensor/left/events"] == 5
    assert np.array_equal(np.concatenate([p.events["t"] for p in packets]), t)


def test_packets_without_a_silence_are_one_each_packet_us():
    from aec_events.importers import packet_edges
    t = np.array([5, 9_000, 10_005, 25_000, 31_000])  # one empty packet (20 005..30 005) stays one
    assert packet_edges(t, 10_000).tolist() == [5, 10_005, 20_005, 30_005, 40_005]


def test_npz_and_a_side_file_import_and_bad_files_are_named(tmp_path):
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(0, 50_000, 2000))
    np.savez(tmp_path / "cam.npz", t=t, x=rng.integers(0, 346, 2000), y=rng.integers(0, 260, 2000),
             p=rng.random(2000) < 0.5)
    side = tmp_path / "side.json"
    side.write_text('{"offset_deg": 10, "joints": [[0, 1, 2, 5, 0, "pre"], [30000, 3, 2, 6, 0, "post"]],'
                    ' "saccades": [[0, "plan", 0, 170, 130, 172, 130], [10000, "onset", 0, 0, 0, 0, 0],'
                    ' [30000, "offset", 0, 0, 0, 0, 0]]}')
    import_recording(tmp_path / "npz.mcap", left=tmp_path / "cam.npz", right=tmp_path / "cam.npz", side=side)
    reader = RecordingReader(tmp_path / "npz.mcap")
    assert reader.info["absent"] == [] and reader.info["config"]["offset_deg"] == 10
    assert reader.channels()[KEYS["joints"]][1] == 2 and reader.channels()[KEYS["saccade"]][1] == 3
    times = [t for _, _, t in reader.messages()]
    assert times == sorted(times)

    np.savez(tmp_path / "wrong.npz", a=np.zeros(3))
    with pytest.raises(RecordingError, match="wrong.npz: no event arrays"):
        import_recording(tmp_path / "x.mcap", left=tmp_path / "wrong.npz")
    np.savez(tmp_path / "back.npz", t=t[::-1], x=t * 0, y=t * 0, p=t > 0)
    with pytest.raises(RecordingError, match="back.npz: event times go backwards"):
        import_recording(tmp_path / "x.mcap", left=tmp_path / "back.npz")
    (tmp_path / "junk.aedat4").write_bytes(b"#!AER-DAT4.0\r\n" + b"\x00" * 40)
    with pytest.raises(RecordingError, match="junk.aedat4"):
        import_recording(tmp_path / "x.mcap", left=tmp_path / "junk.aedat4")
    import faery
    empty = np.zeros(0, faery.EVENTS_DTYPE)
    faery.events_stream_from_array(empty, dimensions=(346, 260)).to_file(str(tmp_path / "empty.aedat4"))
    with pytest.raises(RecordingError, match="empty.aedat4: the events stream holds no events"):
        import_recording(tmp_path / "x.mcap", left=tmp_path / "empty.aedat4")
