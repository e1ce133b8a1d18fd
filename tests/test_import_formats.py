"""Each camera format imports as its reader library sees it, on real files (tests/data/README.md);
bad files are clear errors naming the file."""

from pathlib import Path

import numpy as np
import pytest

from aec_events.events import EVENT_DTYPE, to_tonic
from aec_events.importers import (assign_eyes, decode_evt21, import_recording, read_camera,
                                  read_stereo)
from aec_events.recording import RecordingError, RecordingReader
from aec_events.transport import KEYS

DATA = Path(__file__).resolve().parent / "data"
EVT2 = DATA / "evt2-cut.raw"        # a real Prophesee Gen3 VGA recording, EVT 2.0, header without size
VGA = (640, 480)


def faery_events(path, size=None):
    import faery
    return np.concatenate([p["events"] for p in faery.evt.Decoder(str(path), size, None) if "events" in p])


def span(t):
    return int(t[0]), int(t[-1])


# --- Prophesee --------------------------------------------------------------------------------
def test_a_real_evt2_file_reads_as_faery_sees_it_and_evt3_and_dat_as_faery_writes_them(tmp_path):
    import evt3
    import faery
    reference = faery_events(EVT2, VGA)
    events, size = read_camera(EVT2, sensor_size=VGA)
    assert events.dtype == EVENT_DTYPE and size == VGA
    assert len(events) == len(reference) == 148_872 and span(events["t"]) == span(reference["t"])
    assert np.array_equal(events["x"], reference["x"]) and np.array_equal(events["p"], reference["on"])

    # EVT 3.0 and DAT of the same real events, written by faery's own encoder (t0 in the header)
    stream = faery.events_stream_from_array(reference, dimensions=VGA)
    stream.to_file(str(tmp_path / "cam.raw"), version="evt3")
    stream.to_file(str(tmp_path / "cam.dat"), version="dat2")
    for name in ("cam.raw", "cam.dat"):
        events, size = read_camera(tmp_path / name)   # the size from faery's header
        assert size == VGA and len(events) == len(reference)
        assert np.array_equal(events["t"], reference["t"].astype(np.int64))
        assert np.array_equal(events["y"], reference["y"]) and np.array_equal(events["p"], reference["on"])
    # the evt3 package, another decoder, agrees on the EVT 3.0 file (its times start at the header's t0)
    other = evt3.decode_file(str(tmp_path / "cam.raw"))
    assert len(other) == len(reference)
    assert int(other.timestamp[-1] - other.timestamp[0]) == int(reference["t"][-1] - reference["t"][0])
    # EVT 3.0's 24-bit time rolls over at 16.8 s: times stretched across it, both decoders follow
    wrapped = reference.copy()
    wrapped["t"] = (reference["t"] - reference["t"][0]) * 100 + 16_000_000
    faery.events_stream_from_array(wrapped, dimensions=VGA).to_file(str(tmp_path / "wrap.raw"), version="evt3",
                                                                    zero_t0=False)
    events, _ = read_camera(tmp_path / "wrap.raw")
    assert np.array_equal(events["t"], wrapped["t"].astype(np.int64)) and events["t"][-1] > 1 << 24
    assert np.array_equal(evt3.decode_file(str(tmp_path / "wrap.raw")).timestamp, wrapped["t"])

    with pytest.raises(RecordingError, match="evt2-cut.raw: the header holds no sensor size"):
        read_camera(EVT2)
    (tmp_path / "text.raw").write_bytes(b"not an event file\n" * 20)
    with pytest.raises(RecordingError, match="text.raw: not a Prophesee .raw file"):
        read_camera(tmp_path / "text.raw", sensor_size=VGA)
    (tmp_path / "short.dat").write_bytes((tmp_path / "cam.dat").read_bytes()[:40])
    with pytest.raises(RecordingError, match="short.dat"):
        read_camera(tmp_path / "short.dat")
    with pytest.raises(RecordingError, match="davis346-sample.aedat4: not a Prophesee .raw file"):
        read_camera(DATA / "davis346-sample.aedat4", fmt="raw")
    (tmp_path / "odd.raw").write_bytes(b"% evt 9.0\n% geometry 640x480\n" + bytes(64))
    with pytest.raises(RecordingError, match="odd.raw: not a readable Prophesee .raw"):
        read_camera(tmp_path / "odd.raw")


def evt21_words(cases):
    """openeb's EVT 2.1 decoder test (hal/cpp/test/decoders_evt21_decoder_gtest.cpp): its words."""
    def time_high(t):
        return (0x8 << 60) | (t << 32)

    def event_2d(x, y, ts, on, valid=1):
        return (int(on) << 60) | (ts << 54) | (x << 43) | (y << 32) | valid
    return [[time_high(a) if kind == "th" else event_2d(*a) for kind, a in case] for case in cases]


def test_evt21_decodes_as_openebs_own_decoder_test_expects(tmp_path):
    # openeb's cases: (words, expected (x, y, p, t)); faery and evt3 do not decode EVT 2.1
    cases = [([("th", 0), ("cd", (2, 1, 0, False)), ("cd", (3, 1, 0, True))], [(2, 1, 0, 0), (3, 1, 1, 0)]),
             ([("cd", (2, 1, 0, False)), ("th", 3), ("cd", (5, 4, 0, False))], [(5, 4, 0, 3 << 6)]),
             ([("th", 0), ("cd", (5, 4, 0, False, 1 << 7 | 1 << 3 | 1)), ("cd", (10, 6, 0, True, 1 << 14 | 1 << 10 | 1 << 4))],
              [(5, 4, 0, 0), (8, 4, 0, 0), (12, 4, 0, 0), (14, 6, 1, 0), (20, 6, 1, 0), (24, 6, 1, 0)]),
             ([("th", 0), ("cd", (5, 4, 5, False)), ("cd", (10, 6, 20, True)), ("th", 15), ("cd", (5, 4, 5, False)),
               ("cd", (10, 6, 20, True))], [(5, 4, 0, 5), (10, 6, 1, 20), (5, 4, 0, (15 << 6) + 5), (10, 6, 1, (15 << 6) + 20)]),
             ([("th", 0), ("cd", (5, 4, 5, False)), ("th", (1 << 28) - 1), ("th", 0), ("cd", (5, 4, 5, False)),
               ("th", (1 << 28) - 1), ("th", 0), ("cd", (5, 4, 5, False))],
              [(5, 4, 0, 5), (5, 4, 0, (1 << 34) + 5), (5, 4, 0, (2 << 34) + 5)]),
             ([("th", 1 << 25), ("cd", (5, 4, 5, False))], [(5, 4, 0, ((1 << 25) << 6) + 5)])]
    for words, (_, expected) in zip(evt21_words([c for c, _ in cases]), cases):
        events = decode_evt21(np.array(words, np.uint64))
        assert [tuple(int(e[k]) for k in "xypt") for e in events] == expected
    # in a file, as openeb writes the header; legacy endianness swaps the 32-bit halves
    words = np.array(evt21_words([cases[3][0]])[0], "<u8")
    header = b"% evt 2.1\n% format EVT21;height=720;width=1280\n% end\n"
    (tmp_path / "cam.raw").write_bytes(header + words.tobytes())
    (tmp_path / "legacy.raw").write_bytes(header.replace(b"1280\n", b"1280;endianness=legacy\n")
                                          + ((words << np.uint64(32)) | (words >> np.uint64(32))).tobytes())
    for name in ("cam.raw", "legacy.raw"):
        events, size = read_camera(tmp_path / name)
        assert size == (1280, 720) and [int(t) for t in events["t"]] == [t for *_, t in cases[3][1]]
    (tmp_path / "nosize.raw").write_bytes(b"% evt 2.1\n" + words.tobytes())
    with pytest.raises(RecordingError, match="nosize.raw: the header holds no sensor size"):
        read_camera(tmp_path / "nosize.raw")
    (tmp_path / "none.raw").write_bytes(header + words[1:2].tobytes())   # no TIME_HIGH: nothing to time
    with pytest.raises(RecordingError, match="none.raw: the file holds no events"):
        read_camera(tmp_path / "none.raw")


# --- HDF5 -------------------------------------------------------------------------------------
def test_hdf5_in_prophesees_and_the_flat_layout_reads_as_h5py_sees_it(tmp_path):
    import h5py
    real = faery_events(EVT2, VGA)   # the real events, written by h5py in each layout
    cd = np.zeros(len(real), [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    cd["x"], cd["y"], cd["p"], cd["t"] = real["x"], real["y"], real["on"], real["t"]
    with h5py.File(tmp_path / "psee.hdf5", "w") as f:
        f.attrs["geometry"] = "640x480"
        f.create_dataset("CD/events", data=cd, compression="gzip")
    with h5py.File(tmp_path / "flat.h5", "w") as f:
        for k, column in zip("xytp", (real["x"], real["y"], real["t"] - 1000, real["on"].astype(np.uint8))):
            f.create_dataset(f"events/{k}", data=column)
        f.create_dataset("t_offset", data=1000)
    for name, size in (("psee.hdf5", None), ("flat.h5", VGA)):
        events, got_size = read_camera(tmp_path / name, sensor_size=size)
        with h5py.File(tmp_path / name) as f:
            count = len(f["CD/events"] if "CD" in f else f["events/t"])
        assert got_size == VGA and len(events) == count == len(real)
        assert span(events["t"]) == span(real["t"]) and np.array_equal(events["p"], real["on"])

    with h5py.File(tmp_path / "ecf.hdf5", "w") as f:   # as Prophesee writes it: ECF, a plugin filter
        f.create_dataset("CD/events", data=cd, chunks=True, compression=0x8ECF, allow_unknown_filter=True)
    with pytest.raises(RecordingError, match="ecf.hdf5: /CD/events is compressed with HDF5 filter 36559.*ECF"):
        read_camera(tmp_path / "ecf.hdf5", sensor_size=VGA)
    with pytest.raises(RecordingError, match="flat.h5: no sensor size"):
        read_camera(tmp_path / "flat.h5")
    (tmp_path / "cut.h5").write_bytes((tmp_path / "psee.hdf5").read_bytes()[:3000])
    with pytest.raises(RecordingError, match="cut.h5: not a readable HDF5 file"):
        read_camera(tmp_path / "cut.h5")


# --- AEDAT4 stereo ----------------------------------------------------------------------------
def write_stereo_aedat4(path, tracks):
    """An AEDAT4 file with an events track per (output name, camera, events), by faery's encoder."""
    import faery
    A = faery.aedat

    def output(i, name, camera):
        attributes = {"compression": A.DescriptionAttribute("string", "LZ4"),
                      "originalOutputName": A.DescriptionAttribute("string", name),
                      "typeIdentifier": A.DescriptionAttribute("string", "EVTS")}
        info = A.DescriptionNode("info", f"/mainloop/Recorder/outInfo/{i}/info/",
                                 {"sizeX": A.DescriptionAttribute("int", 346), "sizeY": A.DescriptionAttribute("int", 260),
                                  "source": A.DescriptionAttribute("string", camera)}, [])
        return A.DescriptionNode(str(i), f"/mainloop/Recorder/outInfo/{i}/", attributes, [info])
    description = [A.DescriptionNode("outInfo", "/mainloop/Recorder/outInfo/", {},
                                     [output(i, n, c) for i, (n, c, _) in enumerate(tracks)])]
    with A.Encoder(str(path), description, A.LZ4_DEFAULT) as encoder:
        for i, (_, _, events) in enumerate(tracks):
            encoder.write(i, events)


def test_a_stereo_aedat4_file_gives_left_and_right_by_order_or_by_choice(tmp_path):
    import aedat
    import faery
    real = np.concatenate([p for t, p in faery.aedat.Decoder(str(DATA / "davis346-sample.aedat4"))
                           if t.data_type == "events"])
    half = real[::2]
    write_stereo_aedat4(tmp_path / "stereo.aedat4", [("events", "DVXplorer_DXA00463", real),
                                                    ("events", "DVXplorer_DXA00462", half)])
    by_stream = {}
    for packet in aedat.Decoder(str(tmp_path / "stereo.aedat4")):   # the other AEDAT4 reader
        by_stream.setdefault(packet["stream_id"], []).append(packet["events"]["t"])
    counts = {k: sum(map(len, v)) for k, v in by_stream.items()}
    assert counts == {0: len(real), 1: len(half)}

    eyes = read_stereo(tmp_path / "stereo.aedat4")   # no name says left or right: track order
    assert {eye: (s, len(e)) for eye, (s, e, _) in eyes.items()} == {"left": ("0", len(real)), "right": ("1", len(half))}
    eyes = read_stereo(tmp_path / "stereo.aedat4", left_stream="DVXplorer_DXA00462")
    assert {eye: s for eye, (s, _, _) in eyes.items()} == {"left": "1", "right": "0"}
    assert span(eyes["left"][1]["t"]) == span(np.concatenate(by_stream[1]))

    summary = import_recording(tmp_path / "stereo.mcap", stereo=tmp_path / "stereo.aedat4", right_stream="0")
    assert summary["cameras"]["right"]["events"] == len(real) and summary["cameras"]["left"]["events"] == len(half)
    with RecordingReader(tmp_path / "stereo.mcap") as reader:
        assert {KEYS["left_events"], KEYS["right_events"]} <= set(reader.channels())

    with pytest.raises(RecordingError, match="stereo.aedat4: 2 event streams .*DVXplorer_DXA00463"):
        read_camera(tmp_path / "stereo.aedat4")
    assert len(read_camera(tmp_path / "stereo.aedat4", stream="1")[0]) == len(half)
    with pytest.raises(RecordingError, match="davis346-sample.aedat4: a stereo import needs two event streams"):
        read_stereo(DATA / "davis346-sample.aedat4")
    with pytest.raises(RecordingError, match="stereo.aedat4: no event stream named 'nope'"):
        read_stereo(tmp_path / "stereo.aedat4", left_stream="nope")


def test_the_left_right_rule_prefers_names_then_order():
    assert assign_eyes({"/a_right/events": (), "/b_left/events": ()}) == {"left": "/b_left/events",
                                                                          "right": "/a_right/events"}
    assert assign_eyes({"/cam0/events": (), "/cam1/events": ()}) == {"left": "/cam0/events", "right": "/cam1/events"}
    assert assign_eyes({"0": ("events", "A"), "1": ("events", "B")}, right="A") == {"left": "1", "right": "0"}


# --- ROS bags ---------------------------------------------------------------------------------
def bag_messages(path, topic=None):
    """The messages of a bag (of one topic) as rosbags reads them."""
    from rosbags.highlevel import AnyReader
    from aec_events.importers import bag_typestore
    with AnyReader([path], default_typestore=bag_typestore()) as reader:
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                if topic is None or c.topic == topic]


def independent_evt3(messages):
    """The evt3 package's own stateful decoder over the packets' bytes (not the codec's)."""
    import evt3
    decoder = evt3.Decoder(sensor_width=messages[0].width, sensor_height=messages[0].height)
    parts = [decoder.feed(bytes(m.events)) for m in messages]
    return np.concatenate([p.t for p in parts]).astype(np.int64), sum(len(p.x) for p in parts)


def test_evt3_event_packet_bags_read_as_upstream_and_the_evt3_decoder_see_them():
    # event_camera_codecs' own test bag: its test's checksums (x, y, ON count, t in ns)
    events, size = read_camera(DATA / "evt3_trigger_bag")
    assert size == (1280, 720)
    assert int(events["x"].astype(np.int64).sum()) == 42078718 and int(events["y"].astype(np.int64).sum()) == 31656267
    assert int(events["p"].sum()) == 41439
    assert int(events["t"].sum()) * 1000 == 1222326831810000
    t, count = independent_evt3(bag_messages(DATA / "evt3_trigger_bag"))
    assert len(events) == count == 82469 and span(events["t"]) == span(t)
    # ROS 1 .bag and ROS 2 .mcap, cut from event_camera_py's test bags
    for name in ("events-cut.bag", "events-cut.mcap"):
        events, size = read_camera(DATA / name)
        t, count = independent_evt3(bag_messages(DATA / name))
        assert size == VGA and len(events) == count == 31104 and span(events["t"]) == span(t)


def test_other_encodings_and_bad_bags_are_named(tmp_path):
    with pytest.raises(RecordingError, match="mono-cd.db3: topic /event_camera/events: events in 'mono' encoding"):
        read_camera(DATA / "mono-cd.db3")
    with pytest.raises(RecordingError, match="libcaer-cut.db3: .*'libcaer' encoding, which is not decoded"):
        read_camera(DATA / "libcaer-cut.db3")
    (tmp_path / "cut.bag").write_bytes((DATA / "events-cut.bag").read_bytes()[:5000])
    with pytest.raises(RecordingError, match="cut.bag: not a readable ROS bag"):
        read_camera(tmp_path / "cut.bag")
    (tmp_path / "x.db3").write_bytes(b"SQLite format 3\0" + b"\0" * 100)
    with pytest.raises(RecordingError, match="x.db3: not a readable ROS bag"):
        read_camera(tmp_path / "x.db3")
    with pytest.raises(RecordingError, match="events-cut.bag: no event stream named '/nope'"):
        read_camera(DATA / "events-cut.bag", stream="/nope")
    with pytest.raises(RecordingError, match="evt2-cut.raw: a raw file holds one event stream"):
        read_camera(EVT2, stream="0")


DVS_EVENT = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
DVS_ARRAY = "Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"


def write_dvs_bag(path, topics):
    """A ROS 1 bag of dvs_msgs/EventArray, 1000 events a message, by rosbags' own writer."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(DVS_EVENT, "dvs_msgs/msg/Event"),
                    **get_types_from_msg(DVS_ARRAY, "dvs_msgs/msg/EventArray")})
    T, Header, Time = (store.types[k] for k in ("dvs_msgs/msg/Event", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    with Writer(path) as writer:
        for topic, events in topics:
            connection = writer.add_connection(topic, "dvs_msgs/msg/EventArray", typestore=store)
            for start in range(0, len(events), 1000):
                chunk = events[start:start + 1000]
                ts = [Time(sec=int(t) // 1_000_000, nanosec=int(t) % 1_000_000 * 1000) for t in chunk["t"]]
                msg = store.types["dvs_msgs/msg/EventArray"](
                    header=Header(seq=start, stamp=ts[-1], frame_id=""), height=260, width=346,
                    events=[T(x=int(e["x"]), y=int(e["y"]), ts=t, polarity=bool(e["on"])) for e, t in zip(chunk, ts)])
                writer.write(connection, int(chunk["t"][-1]) * 1000, store.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))


def test_dvs_msgs_bags_read_as_rosbags_sees_them_and_two_topics_are_a_stereo_pair(tmp_path):
    import faery
    real = np.concatenate([p for t, p in faery.aedat.Decoder(str(DATA / "davis346-sample.aedat4"))
                           if t.data_type == "events"])[:20_000]
    write_dvs_bag(tmp_path / "dvs.bag", [("/a_right/events", real[::2]), ("/b_left/events", real)])
    eyes = read_stereo(tmp_path / "dvs.bag")   # by names: left is /b_left/events
    assert eyes["left"][0] == "/b_left/events" and eyes["right"][0] == "/a_right/events"
    for eye, (topic, events, size) in eyes.items():
        messages = bag_messages(tmp_path / "dvs.bag", topic)
        first, last = messages[0].events[0].ts, messages[-1].events[-1].ts
        assert size == (346, 260) and len(events) == sum(len(m.events) for m in messages)
        assert span(events["t"]) == (first.sec * 10**6 + first.nanosec // 1000, last.sec * 10**6 + last.nanosec // 1000)
    assert len(eyes["left"][1]) == len(real) and len(eyes["right"][1]) == len(real[::2])
    assert np.array_equal(eyes["left"][1]["t"], real["t"].astype(np.int64))
    assert np.array_equal(eyes["left"][1]["x"], real["x"]) and np.array_equal(eyes["left"][1]["p"], real["on"])
    with pytest.raises(RecordingError, match="dvs.bag: 2 event streams"):
        read_camera(tmp_path / "dvs.bag")

    # ROS 2: the same messages in CDR, a bag folder written by rosbags.rosbag2.Writer
    from rosbags.rosbag2 import Writer
    from aec_events.importers import bag_typestore
    store = bag_typestore()
    Event, Header, Time = (store.types[k] for k in ("dvs_msgs/msg/Event", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    with Writer(tmp_path / "dvs2", version=8) as writer:
        connection = writer.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        for m in bag_messages(tmp_path / "dvs.bag", "/b_left/events"):
            events = [Event(x=e.x, y=e.y, ts=Time(sec=e.ts.sec, nanosec=e.ts.nanosec), polarity=e.polarity) for e in m.events]
            msg = store.types["dvs_msgs/msg/EventArray"](header=Header(stamp=m.header.stamp, frame_id="left"),
                                                       height=m.height, width=m.width, events=events)
            writer.write(connection, 0, store.serialize_cdr(msg, "dvs_msgs/msg/EventArray"))
    events, size = read_camera(tmp_path / "dvs2")
    assert size == (346, 260) and np.array_equal(events, eyes["left"][1])


# --- the command ------------------------------------------------------------------------------
def test_the_import_command_takes_each_format(tmp_path, capsys):
    from aec_events.cli import main
    out = tmp_path / "out.mcap"
    assert main(["import", str(out), "--left", str(EVT2), "--sensor-size", "640", "480",
                 "--right", str(DATA / "events-cut.mcap")]) == 0
    assert "left: " in capsys.readouterr().out
    with RecordingReader(out) as reader:
        assert reader.info["cameras"]["left"]["format"] == "raw" and reader.info["cameras"]["left"]["events"] == 148_872
        assert reader.info["cameras"]["right"]["format"] == "rosbag"
    assert main(["import", str(out), "--left", str(DATA / "mono-cd.db3")]) == 2
    assert "mono-cd.db3: topic /event_camera/events: events in 'mono' encoding" in capsys.readouterr().err
    assert main(["import", str(out), "--left", str(DATA / "README.md")]) == 2
    assert "README.md: unknown extension '.md'" in capsys.readouterr().err
    assert main(["import", str(out), "--left", str(DATA / "README.md"), "--format", "hdf5"]) == 2
    assert "README.md: not a readable HDF5 file" in capsys.readouterr().err


# --- tonic ------------------------------------------------------------------------------------
def test_tonic_sees_the_neighbours_on_every_side_through_to_tonic():
    from tonic.transforms import ToAveragedTimesurface
    surface = ToAveragedTimesurface(sensor_size=(10, 10, 2), surface_size=3, cell_size=10, time_window=100, tau=10)
    for dx in (-1, 1):   # a neighbour left (right) of (5, 5), 10 us before the event there
        events = np.zeros(2, EVENT_DTYPE)
        events["t"], events["x"], events["y"], events["p"] = [0, 10], [5 + dx, 5], [5, 5], True
        tonic_events = to_tonic(events)
        assert tonic_events.dtype.names == ("x", "y", "t", "p") and tonic_events["x"].dtype.kind == "i"
        expected = np.zeros((3, 3))
        expected[1, 1], expected[1, 1 + dx] = 1.0, np.exp(-1.0) / 2   # averaged over the cell's two events
        assert np.allclose(surface(tonic_events)[0, 1], expected, atol=1e-6)
