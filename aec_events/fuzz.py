"""Hostile input (docs/reliability.md): every decoder and parser fed what a broken or malicious
producer could send, by property-based fuzzing (hypothesis).

A ``Target`` is one decoder: a strategy of inputs, what ``run`` does with one (decode it, and
hand what is accepted to the stage that consumes it), the errors that count as a clear
rejection (the module's named error, whose message names the file, the key or the message
type) and the text such a message must hold. ``attempt`` runs one input and sorts it:
``rejected`` (a clear error), ``accepted``, or a ``Crash``: any other exception, a rejection
that does not name its input, an event the consumer neither kept nor counted as dropped, an
input that ran longer than ``EXAMPLE_LIMIT_S`` of CPU (an import: and ``MESSAGE_S`` a message it
wrote) or hung (``HANG_S`` of CPU without a result: CPU, not wall time, so that a run starved of
the CPU by other work is not taken for a hang).
``run_target`` draws ``examples`` inputs of one target; the tests (tests/test_fuzz.py) run a few
hundred of each, ``aec-events bench fuzz`` 10^5 and more.

Inputs are made three ways: structure-aware (valid messages and files with fields out of
range, non-finite, of the wrong type or shape), mutations of real files (bit flips, overwritten
spans, truncations of the sample recordings, the camera files, the shipped policies) and
random bytes. The sample files are read from the source checkout (recordings/, tests/data/).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import resource
import signal
import threading
import time
import traceback
import warnings
import zipfile
import zlib
from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
from hypothesis import HealthCheck, Phase, given, seed as hypothesis_seed, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_LIMIT_S = 2.0   # CPU seconds one input may take, plus MESSAGE_S for each message it makes
MESSAGE_S = 1e-4        # an import writes a packet each --packet-us that holds events, one per silence
HANG_S = 60.0           # CPU seconds without a result after which an input counts as hung
# what a run may go without progress in wall time before it counts as hung even without using
# the CPU (a decoder blocked on something), as a multiple of HANG_S: generous, since a process
# starved by other work also goes without progress
WALL_HANG_FACTOR = 20
MEMORY_LIMIT_MB = 512   # growth of the peak RSS over one target's run that counts as a blow-up
# Inputs per hypothesis run: its record of the choices it has made grows with the inputs drawn
# (some 145 MB over 5 000 with a decoder that does nothing, 295 MB over 20 000), so a long run is
# drawn as several, and what grows beyond the first is the decoder's.
CHUNK_EXAMPLES = 5_000


class Crash(Exception):
    """An input a decoder did not handle: the reason, the input's description, the traceback."""


class Hang(BaseException):
    """Raised in the main thread by the alarm of an input that has used HANG_S of CPU."""


class UsageError(ValueError):
    """The command line's own rejection (argparse exits with status 2), with its message."""


@dataclass(frozen=True)
class Target:
    name: str
    what: str                                # the decoder, for the docs and the bench table
    strategy: Callable[[], st.SearchStrategy]
    run: Callable[[object, Path], object]    # (input, scratch file) -> accepted result
    clear: tuple[type, ...]                  # the errors that are a clear rejection
    names: Callable[[Path, object], tuple[str, ...]] = field(default=lambda path, example: (path.name,))
    suffix: str = ""
    made: Callable[[object], int] = field(default=lambda result: 0)  # messages an accepted input made


# --- generic strategies ------------------------------------------------------------------------
# aec_events.gassom flushes denormals to zero (torch.set_flush_denormal), so no subnormal floats
NORMAL = {"allow_subnormal": False}
FLOATS = st.floats(**NORMAL)
POSITIONS = st.one_of(st.integers(0, 512), st.integers(-8192, -1), st.integers(0, 2 ** 31))


@dataclass(frozen=True)
class Mutation:
    """Seed file ``seed`` of ``seeds`` with bits flipped, spans overwritten and the end cut off
    at ``cut``; ``bytes()`` makes it (kept small until then: hypothesis holds on to inputs)."""
    seeds: tuple = field(repr=False)
    seed: int
    flips: tuple
    spans: tuple
    cut: int | None

    def __bytes__(self) -> bytes:
        data = bytearray(self.seeds[self.seed])
        n = len(data)
        for at, bit in self.flips if n else ():
            data[at % n] ^= 1 << bit
        for at, chunk in self.spans if n else ():
            data[at % n:at % n + len(chunk)] = chunk
        if self.cut is not None:
            del data[self.cut % (len(data) + 1):]
        return bytes(data)


def mutations(seeds) -> st.SearchStrategy:
    """Mutations of one of ``seeds`` (positions near the start, near the end, or anywhere)."""
    seeds = tuple(seeds)
    return st.builds(Mutation, st.just(seeds), st.integers(0, len(seeds) - 1),
                     st.lists(st.tuples(POSITIONS, st.integers(0, 7)), max_size=8).map(tuple),
                     st.lists(st.tuples(POSITIONS, st.binary(min_size=1, max_size=16)), max_size=2).map(tuple),
                     st.none() | POSITIONS)


WORDS = ("", "evt3", "left", "right", "pre", "post", "plan", "onset", "offset", "mono8", "both",
         "none", "events", "frames", "dense", "event", "firmware", "fisher", "fixation")
INT64 = st.integers(-2 ** 63, 2 ** 63 - 1)
HUGE = st.integers(-2 ** 80, 2 ** 80) | st.sampled_from([10 ** 400, -10 ** 400])  # the last no float holds
SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-8, 8), INT64, HUGE, FLOATS,
                    st.text(max_size=12), st.sampled_from(WORDS))


def json_values(keys=()) -> st.SearchStrategy:
    """Any JSON value (with NaN and infinities, as Python's json reads them), dict keys
    drawn from ``keys`` or any text."""
    key = st.sampled_from(list(keys) + ["", "x"]) | st.text(max_size=8)
    return st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                        | st.dictionaries(key, inner, max_size=4), max_leaves=8)


def nested_json() -> st.SearchStrategy:
    """JSON text nested up to 10^5 deep (past the json module's recursion limit), brackets
    matched or not."""
    return st.builds(lambda n, open_, close: open_ * n + close * n, st.integers(1, 100_000),
                     st.sampled_from("[{"), st.sampled_from("]}")).map(
        lambda text: text.replace("{", '{"a":').replace('{"a":}', "{}"))


def _counted_by_filter(events: np.ndarray, eye: str = "left") -> None:
    """Events handed to the address filter (after a whole saccade, fixating) are each kept
    or counted as dropped."""
    from .address_filter import AddressFilter
    from .geometry import PRINCIPAL_POINT
    from .messages import EventPacket, SaccadeMarker
    f = AddressFilter(capacity=1 << 10)
    for kind in ("plan", "onset", "offset"):
        f.on_marker(SaccadeMarker(kind, 0, 0, PRINCIPAL_POINT, PRINCIPAL_POINT))
    f.on_events(EventPacket(eye, 0, 1, events))
    buffer = f.post[eye] if eye in f.post else None
    kept = buffer.size + buffer.overflow if buffer is not None else 0
    if kept + sum(f.dropped.values()) != len(events):
        raise Crash(f"address filter: {len(events)} events, {kept} kept, "
                    f"dropped {dict(f.dropped)}: not all accounted for")


# --- EVT 3.0 -----------------------------------------------------------------------------------
EVT3_TYPES = (0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0xA, 0xE, 0xF)
SIZES = st.sampled_from([(346, 260), (0, 0), (1, 1), (2048, 2048), (65535, 65535),
                         (2 ** 32 - 1, 2 ** 32 - 1), (346, 0)])


def evt3_words() -> st.SearchStrategy:
    """EVT 3.0 payloads: typed words in any order (vectors without a base, addresses off the
    sensor, time going backwards), random words, valid packets with words spliced in, odd bytes."""
    from .codec import encode_evt3
    from .events import EVENT_DTYPE
    typed = st.builds(lambda kind, value: (kind << 12) | value, st.sampled_from(EVT3_TYPES),
                      st.integers(0, 0xFFF))
    word = typed | st.integers(0, 0xFFFF)

    def valid(times, xs, ys, ps):
        n = min(len(times), len(xs), len(ys), len(ps))
        events = np.zeros(n, EVENT_DTYPE)
        events["t"], events["x"], events["y"], events["p"] = sorted(times[:n]), xs[:n], ys[:n], ps[:n]
        return encode_evt3(events, 0).view("<u2").tolist()

    coord = st.lists(st.integers(0, 2047), max_size=60)
    packets = st.builds(valid, st.lists(st.integers(0, (1 << 24) - 1), max_size=60), coord, coord,
                        st.lists(st.booleans(), max_size=60))

    def splice(words, inserts):
        for at, w in inserts:
            words.insert(at % (len(words) + 1), w)
        return words

    spliced = st.builds(splice, packets, st.lists(st.tuples(st.integers(0, 200), word), max_size=6))
    as_bytes = (st.lists(word, max_size=300) | spliced).map(lambda w: np.array(w, "<u2").tobytes())
    return as_bytes | st.binary(max_size=64)


def evt3_streams() -> st.SearchStrategy:
    """One topic's packets (1 to 4, each with the stamp of its first event, a wrong one, or none)
    and the sensor size: state carries from packet to packet (time may go back between them)."""
    stamp = st.none() | st.integers(0, 2 ** 40) | st.integers(0, 3).map(lambda k: k << 24)
    return st.tuples(st.lists(st.tuples(evt3_words(), stamp), min_size=1, max_size=4), SIZES)


def _run_evt3(example, path):
    from .codec import Evt3Decoder
    packets, (width, height) = example
    decoder = Evt3Decoder(width, height)
    for payload, stamp_us in packets:
        _counted_by_filter(decoder.decode(payload, stamp_us))
    return decoder


# --- CDR ---------------------------------------------------------------------------------------
_NUMPY_OF = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
             "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
             "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


# the values our decoder expects of some string fields, drawn as often as any other
EXPECTED = {"frame_id": ("left", "right"), "encoding": ("evt3",), "kind": ("plan", "onset", "offset"),
            "phase": ("pre", "post")}


def _base(name: str, field_name: str = "") -> st.SearchStrategy:
    if name == "string":
        return st.sampled_from(EXPECTED.get(field_name, WORDS)) | st.sampled_from(WORDS) | st.text(max_size=16)
    if name == "bool":
        return st.booleans()
    if name.startswith("float"):
        return st.floats(width=int(name[5:]), **NORMAL)
    info = np.iinfo(_NUMPY_OF[name])
    return st.sampled_from([int(info.min), int(info.max), 0]) | st.integers(int(info.min), int(info.max))


def _field(store, name: str, node) -> st.SearchStrategy:
    kind, detail = int(node[0]), node[1]
    if kind == 1:
        return _base(detail[0], name)
    if kind == 2:
        return ros_messages(detail)
    inner, length = detail
    if int(inner[0]) == 1 and inner[1][0] in _NUMPY_OF:
        dtype = np.dtype(_NUMPY_OF[inner[1][0]])
        arrays = hnp.arrays(dtype, length if length else st.integers(0, 32), elements=NORMAL)
        if name == "events":  # EVT 3.0 words as bytes
            arrays = arrays | evt3_words().map(lambda b: np.frombuffer(b, np.uint8).copy())
        return arrays
    items = _field(store, name, inner)
    return st.lists(items, min_size=length, max_size=length) if length else st.lists(items, max_size=4)


@lru_cache(maxsize=None)
def ros_messages(typename: str) -> st.SearchStrategy:
    """rosbags messages of ``typename`` with every field any value its wire type holds: in
    range for CDR, out of range for us (strings that are no kind, NaN angles, huge sizes)."""
    from .codec import typestore
    store = typestore()
    _, fields = store.fielddefs[typename]
    return st.builds(store.types[typename], **{name: _field(store, name, node) for name, node in fields})


@lru_cache(maxsize=None)
def sample_payloads(typename: str) -> tuple[bytes, ...]:
    """CDR payloads of ``typename`` from the sample recordings (the first few of each); for the
    pictures, which the samples predate, of the pictures drawn of their messages."""
    from .codec import PICTURE_TYPES, MessageEncoder
    from .pictures import Pictures
    from .recording import RecordingReader
    out = []
    with RecordingReader(ROOT / "recordings" / "up_lockstep.mcap") as reader:
        if typename in PICTURE_TYPES.values():
            pictures, encoder = Pictures(), MessageEncoder()
            for _, message, _ in reader.messages():
                out += [payload for name, payload in map(encoder.encode, pictures.take(message)) if name == typename]
            return tuple(out[:3])
        for record in reader.records():
            if record.typename == typename and len(out) < 3:
                out.append(bytes(record.payload))
    return tuple(out)


TOPICS = st.sampled_from([None, "aec/sensor/left/events", "aec/sensor/right/events", "/event_camera/events",
                          "/stereo/left_right/events", ""])


def cdr_payloads(typename: str) -> st.SearchStrategy:
    """One topic's CDR payloads of ``typename`` (1 to 3: an event topic's decoder carries its
    state): hostile messages serialized, recorded payloads mutated, bytes."""
    from .codec import typestore
    store = typestore()
    hostile = ros_messages(typename).map(lambda m: bytes(store.serialize_cdr(m, typename)))
    payload = st.one_of(hostile, mutations(sample_payloads(typename)), st.binary(max_size=256))
    return st.tuples(st.lists(payload, min_size=1, max_size=3), TOPICS)


def _run_cdr(typename):
    def run(example, path):
        from .address_filter import AddressFilter
        from .codec import MessageDecoder
        from .messages import EventPacket, SaccadeMarker
        payloads, topic = example
        decoder = MessageDecoder()
        for payload in payloads:
            message = decoder.decode(typename, bytes(payload), topic)
            if isinstance(message, EventPacket):
                _counted_by_filter(message.events, message.eye)
            elif isinstance(message, SaccadeMarker):
                f = AddressFilter()
                if not f.on_marker(message) and not sum(f.dropped.values()):
                    raise Crash(f"address filter: marker {message} neither applied nor counted")
    return run


# --- MCAP --------------------------------------------------------------------------------------
@lru_cache(maxsize=None)
def mcap_seeds() -> tuple[bytes, ...]:
    """The sample recordings (one in the old wire format 1), and one rewritten unchunked and
    uncompressed (as other tools write MCAP: every message record bare, no CRC to catch a
    flipped payload)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    seeds = [(ROOT / "recordings" / name).read_bytes()
             for name in ("davis346_sample.mcap", "up_lockstep.mcap", "emulator_o10.mcap")]
    seeds.append((ROOT / "tests" / "data" / "davis346_sample_format1.mcap").read_bytes())  # wire format 1
    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.NONE, use_chunking=False)
    writer.start(profile="ros2", library="fuzz")
    with open(ROOT / "recordings" / "up_lockstep.mcap", "rb") as f:
        reader = make_reader(f)
        for metadata in reader.iter_metadata():
            writer.add_metadata(metadata.name, metadata.metadata)
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages():
            if channel.id in channels and message.sequence % 4:  # a quarter of them, the first of each channel
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
    writer.finish()
    return tuple(seeds) + (out.getvalue(),)


def _run_mcap(data, path):
    from .codec import FORMAT
    from .recording import RecordingReader
    path.write_bytes(bytes(data))
    with RecordingReader(path) as reader:
        channels = None if reader.truncated else reader.channels()
        for allow in (True, False):
            for record in reader.records(allow_truncated=allow):
                if channels is not None and record.key not in channels:
                    raise Crash(f"record on {record.key}, a channel the summary lacks")
        # event payloads are the codec's to fuzz; the others decode here
        keys = [k for k, (typename, _) in (channels or {}).items() if "EventPacket" not in typename]
        messages = list(reader.messages(keys, allow_truncated=True)) if keys else []
        if reader.format != FORMAT:  # what a replay publishes: an old file's packets coded again
            list(reader.wire_records(allow_truncated=True))
        return messages


# --- importers ---------------------------------------------------------------------------------
DATA = ROOT / "tests" / "data"
VGA = (640, 480)


@lru_cache(maxsize=None)
def real_events(n: int = 3000) -> np.ndarray:
    """The first ``n`` events of the real EVT 2.0 sample (faery's EVTS_DTYPE), to write other
    formats from."""
    import faery
    chunks = [p["events"] for p in faery.evt.Decoder(str(DATA / "evt2-cut.raw"), VGA, None) if "events" in p]
    return np.concatenate(chunks)[:n]


def _written(write, suffix: str) -> bytes:
    import tempfile
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"seed{suffix}"
        write(path)
        return path.read_bytes()


def _evt21(path: Path) -> None:
    """An EVT 2.1 file of the real events (no library here writes one): a TIME_HIGH word per
    64 us and a CD word per event, its header naming the size."""
    events = real_events(600)
    t = events["t"].astype(np.uint64)
    words = []
    for high in np.unique(t >> np.uint64(6)):
        words.append((np.uint64(0x8) << np.uint64(60)) | (high << np.uint64(32)))
        for e in events[(t >> np.uint64(6)) == high]:
            words.append((np.uint64(int(e["on"])) << np.uint64(60)) | ((np.uint64(int(e["t"])) & np.uint64(0x3F)) << np.uint64(54))
                         | (np.uint64(int(e["x"])) << np.uint64(43)) | (np.uint64(int(e["y"])) << np.uint64(32)) | np.uint64(1))
    header = b"% evt 2.1\n% format EVT21;height=480;width=640\n% end\n"
    path.write_bytes(header + np.array(words, "<u8").tobytes())


def _hdf5(layout: str):
    def write(path: Path) -> None:
        import h5py
        real = real_events()
        with h5py.File(path, "w") as f:
            if layout == "prophesee":
                cd = np.zeros(len(real), [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
                cd["x"], cd["y"], cd["p"], cd["t"] = real["x"], real["y"], real["on"], real["t"]
                f.attrs["geometry"] = "640x480"
                f.create_dataset("CD/events", data=cd, compression="gzip")
            else:
                for k, column in zip("xytp", (real["x"], real["y"], real["t"], real["on"].astype(np.uint8))):
                    f.create_dataset(f"events/{k}", data=column)
                f.create_dataset("t_offset", data=1000)
    return write


def _faery(version: str):
    def write(path: Path) -> None:
        import faery
        faery.events_stream_from_array(real_events(), dimensions=VGA).to_file(str(path), version=version)
    return write


def _stereo_aedat4(path: Path) -> None:
    """Two event tracks (both eyes) of the real DAVIS346 events, by faery's encoder."""
    import faery
    A = faery.aedat
    events = next(p for t, p in A.Decoder(str(DATA / "davis346-sample.aedat4")) if t.data_type == "events")[:2000]

    def output(i, name):
        attributes = {"compression": A.DescriptionAttribute("string", "LZ4"),
                      "originalOutputName": A.DescriptionAttribute("string", name),
                      "typeIdentifier": A.DescriptionAttribute("string", "EVTS")}
        info = A.DescriptionNode("info", f"/mainloop/Recorder/outInfo/{i}/info/",
                                 {"sizeX": A.DescriptionAttribute("int", 346), "sizeY": A.DescriptionAttribute("int", 260),
                                  "source": A.DescriptionAttribute("string", f"DAVIS346_{name}")}, [])
        return A.DescriptionNode(str(i), f"/mainloop/Recorder/outInfo/{i}/", attributes, [info])
    description = [A.DescriptionNode("outInfo", "/mainloop/Recorder/outInfo/", {}, [output(0, "left"), output(1, "right")])]
    with A.Encoder(str(path), description, A.LZ4_DEFAULT) as encoder:
        encoder.write(0, events)
        encoder.write(1, events)


def _sqlite_bag(path: Path) -> None:
    """The first 15 evt3 packets of the real ROS 2 sample as a rosbag2 SQLite file, by
    rosbags' writer (the samples of that storage hold encodings that are not decoded)."""
    import tempfile
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Writer
    from .importers import bag_typestore
    store = bag_typestore()
    with AnyReader([DATA / "events-cut.mcap"], default_typestore=store) as reader:
        connection = reader.connections[0]
        raws = [raw for _, _, raw in list(reader.messages(connections=[connection]))[:15]]
    with tempfile.TemporaryDirectory() as folder:
        with Writer(Path(folder) / "bag", version=8) as writer:
            out = writer.add_connection(connection.topic, connection.msgtype, typestore=store)
            for k, raw in enumerate(raws):
                writer.write(out, k, raw)
        path.write_bytes(next((Path(folder) / "bag").glob("*.db3")).read_bytes())


# format -> (suffix, seed files: real samples, or the real events written by the format's own library)
CAMERA_SEEDS = {
    "aedat4": (".aedat4", lambda: [(DATA / "davis346-sample.aedat4").read_bytes(), _written(_stereo_aedat4, ".aedat4")]),
    "raw": (".raw", lambda: [(DATA / "evt2-cut.raw").read_bytes()[:166 + 4 * 20_000], _written(_faery("evt3"), ".raw"),
                             _written(_evt21, ".raw")]),
    "dat": (".dat", lambda: [_written(_faery("dat2"), ".dat")]),
    "hdf5": (".h5", lambda: [_written(_hdf5("prophesee"), ".h5"), _written(_hdf5("flat"), ".h5")]),
    "rosbag": (".bag", lambda: [(DATA / "events-cut.bag").read_bytes()]),
    "rosbag2": (".mcap", lambda: [(DATA / "events-cut.mcap").read_bytes()]),
    "sqlite": (".db3", lambda: [_written(_sqlite_bag, ".db3"), (DATA / "mono-cd.db3").read_bytes()]),
}


@lru_cache(maxsize=None)
def camera_seeds(fmt: str) -> tuple[bytes, ...]:
    return tuple(CAMERA_SEEDS[fmt][1]())


def camera_files(fmt: str) -> st.SearchStrategy:
    """Mutations of a format's seed files, with a sensor size given or not."""
    seeds = camera_seeds(fmt)
    return st.tuples(mutations(seeds), st.none() | st.sampled_from([VGA, (346, 260), (0, 0), (5000, 5000)]))


def _run_camera(example, path):
    """What ``import`` reads of a camera file: its one stream, or both eyes of a stereo file."""
    from .importers import STREAMS, _format, read_camera, read_stereo
    data, sensor_size = example
    path.write_bytes(bytes(data))
    fmt = _format(path, None)
    if fmt in STREAMS and len(STREAMS[fmt](path)) > 1:
        return read_stereo(path, sensor_size=sensor_size)
    return read_camera(path, sensor_size=sensor_size)


def _npz_bytes(arrays: dict, compressed: bool) -> bytes:
    out = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(out, **arrays)
    return out.getvalue()


def _npy_member(descr: str, fortran: bool, shape, data: bytes) -> bytes:
    header = repr({"descr": descr, "fortran_order": fortran, "shape": tuple(shape)})
    header = (header + " " * (-(len(header) + 11) % 64) + "\n").encode("latin1")
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + data


def _zip_members(members) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        for name, data in members:
            z.writestr(name, data)
    return out.getvalue()


def plausible_events(max_size: int = 300) -> st.SearchStrategy:
    """t, x, y, p columns like a camera's (times rising by up to 2 ms, addresses around the
    sensor's), perhaps with one step far ahead or back."""
    odd_step = st.integers(-10_000, -1) | st.integers(2 ** 34, 2 ** 62) | INT64

    def columns(t0, steps, odd, xs, ys):
        n = min(len(steps), len(xs), len(ys))
        steps = steps[:n]
        if odd is not None and n:
            steps[odd[0] % n] = odd[1]
        t = [min(max(v, -2 ** 63), 2 ** 63 - 1) for v in np.cumsum(np.array([t0] + steps, dtype=object))[1:]]
        return {"t": np.array(t, np.int64), "x": np.array(xs[:n], np.int64),
                "y": np.array(ys[:n], np.int64), "p": np.arange(n) % 2 == 0}

    def coord(size):  # inside the sensor, or a few just outside
        return st.lists(st.integers(0, size - 1), min_size=1, max_size=max_size) \
            | st.lists(st.integers(-2, size + 50), min_size=1, max_size=max_size)
    return st.builds(columns, st.integers(0, 2 ** 40) | INT64,
                     st.lists(st.integers(0, 2_000), min_size=1, max_size=max_size),
                     st.none() | st.tuples(st.integers(0, max_size), odd_step), coord(346), coord(260))


def npz_files() -> st.SearchStrategy:
    """.npz files: event columns of any dtype and shape, structured ``events`` arrays, files
    whose members declare huge or bad shapes, mutated valid files."""
    dtypes = st.one_of(hnp.integer_dtypes(endianness="<"), hnp.unsigned_integer_dtypes(endianness="<"),
                       hnp.floating_dtypes(endianness="<"), hnp.boolean_dtypes(),
                       hnp.complex_number_dtypes(endianness="<"), hnp.unicode_string_dtypes(max_len=3),
                       hnp.byte_string_dtypes(max_len=3), hnp.datetime64_dtypes(endianness="<"))
    column = hnp.arrays(dtypes, hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=20),
                        elements=NORMAL)
    names = st.sampled_from(["t", "x", "y", "p", "events", "on", "a"])
    loose = st.dictionaries(names, column, max_size=5)
    structured = st.builds(lambda a: {"events": a}, hnp.arrays(
        st.builds(lambda kinds: np.dtype(list(zip(("t", "x", "y", "p"), kinds))),
                  st.tuples(*[st.sampled_from(["<i8", "<u2", "<f4", "?", "<i1", "S2"])] * 4)),
        st.integers(0, 20), elements=NORMAL))

    def with_column(arrays, name, value):
        return {**arrays, name: value}

    near_valid = st.builds(with_column, plausible_events(), names, column) | plausible_events()
    files = st.builds(_npz_bytes, loose | structured | near_valid, st.booleans())
    shape = st.lists(st.integers(0, 2 ** 62) | st.integers(-3, 40), max_size=3)
    descr = st.sampled_from(["<i8", "<u2", "|b1", "<f8", "|O", "|V8", "<U3", ">i8", "bogus"])
    members = st.lists(st.tuples(st.sampled_from(["t.npy", "x.npy", "y.npy", "p.npy", "events.npy"]),
                                 st.builds(_npy_member, descr, st.booleans(), shape, st.binary(max_size=64))),
                       max_size=4)
    seed = _npz_bytes({"t": np.arange(50) * 100, "x": np.arange(50) % 346, "y": np.arange(50) % 260,
                       "p": np.arange(50) % 2 == 0}, False)
    valid = st.builds(_npz_bytes, plausible_events(), st.booleans())
    return st.one_of(valid, valid, files, members.map(_zip_members), mutations([seed]), st.binary(max_size=64))


def _messages_written(summary: dict) -> int:
    return sum(summary["messages"].values())


def _run_npz(data, path):
    from .importers import import_recording
    path.write_bytes(bytes(data))
    return import_recording(path.with_name("out.mcap"), left=path)


def side_camera(folder: Path) -> Path:
    """A small real camera file beside the side file (its events span the side's times)."""
    path = folder / "camera.npz"
    if not path.exists():
        n = 200
        np.savez(path, t=np.arange(n) * 150, x=np.arange(n) % 346, y=np.arange(n) % 260, p=np.arange(n) % 2 == 0)
    return path


def side_files() -> st.SearchStrategy:
    """Side files: rows of the right length with any values, any JSON, deep nesting, bytes."""
    value = SCALARS | json_values()
    joints = st.lists(st.lists(value, min_size=6, max_size=6) | st.lists(value, max_size=8)
                      | st.builds(lambda t, v, tl, vg, k, ph: [t, v, tl, vg, k, ph], st.integers(0, 30_000),
                                  FLOATS, FLOATS, FLOATS, st.integers(-2, 3),
                                  st.sampled_from(["pre", "post", "x"])), max_size=4)
    saccades = st.lists(st.lists(value, min_size=7, max_size=7)
                        | st.builds(lambda t, kind, k, *px: [t, kind, k, *px], st.integers(0, 30_000),
                                    st.sampled_from(["plan", "onset", "offset", "x"]), st.integers(-2, 3),
                                    FLOATS, FLOATS, FLOATS, FLOATS), max_size=4)
    documents = st.fixed_dictionaries({}, optional={"offset_deg": value, "joints": joints | value,
                                                    "saccades": saccades | value}) | json_values()
    text = documents.map(json.dumps) | nested_json()
    return text.map(str.encode) | st.binary(max_size=64)


def _run_side(data, path):
    from .importers import import_recording
    path.write_bytes(data)
    return import_recording(path.with_name("out.mcap"), left=side_camera(path.parent), side=path)


# --- the run config ----------------------------------------------------------------------------
@lru_cache(maxsize=None)
def _override_keys() -> dict[str, list[str]]:
    from dataclasses import fields
    from emulator.sensor import SensorConfig
    from .config import DVS_KEYS
    from .event_encoder import EventEncoderParams
    from .gassom import GassomParams
    from .learner import ActorParams
    names = lambda cls: [f.name for f in fields(cls)]
    actor = names(ActorParams)
    return {"gassom": names(GassomParams), "actor": actor + [f"{p}.{k}" for p in ("cycloversion",
                                                                                  "cyclovergence", "x") for k in actor[:3]],
            "sensor": names(SensorConfig), "event_encoder": names(EventEncoderParams), "dvs": list(DVS_KEYS)}


def _value_for(hint, choices) -> st.SearchStrategy:
    import typing
    options = typing.get_args(hint) or (hint,)
    values = [SCALARS]
    if choices:
        values.append(st.sampled_from(list(choices)))
    if int in options:
        values.append(st.integers(-3, 20_000))
    if float in options:
        values.append(st.floats(-1e3, 1e3, **NORMAL) | FLOATS)
    if list in options:
        values.append(st.lists(st.none() | st.floats(-10, 100, **NORMAL) | SCALARS, max_size=3))
    return st.one_of(values)


def config_dicts() -> st.SearchStrategy:
    """Config files' contents: the defaults (or nothing) with one to three fields changed to
    any value (overrides with known parameter names), an unknown key, or no dict at all."""
    import typing
    from dataclasses import fields
    from .config import TrainConfig
    keys = _override_keys()
    hints = typing.get_type_hints(TrainConfig)
    values = {}
    for f in fields(TrainConfig):
        if f.name in keys:
            inner = st.dictionaries(st.sampled_from(keys[f.name]) | st.text(max_size=6),
                                    SCALARS | st.floats(0, 1e4, **NORMAL) | st.integers(-2, 5000), max_size=3)
            if f.name == "sensor":
                inner = inner | st.builds(lambda s, d: {**s, "dvs": d}, inner, st.dictionaries(
                    st.sampled_from(keys["dvs"]), SCALARS | st.floats(0, 10, **NORMAL), max_size=2) | SCALARS)
            values[f.name] = inner | json_values()
        else:
            values[f.name] = _value_for(hints[f.name], f.metadata.get("choices"))
    change = st.sampled_from(sorted(values)).flatmap(lambda name: st.tuples(st.just(name), values[name]))
    base = st.sampled_from([{}, TrainConfig().to_dict()])
    changed = st.builds(lambda d, changes: {**d, **dict(changes)}, base, st.lists(change, min_size=1, max_size=3))
    unknown = st.builds(lambda d, k, v: {**d, k: v}, base, st.text(max_size=8), SCALARS)
    return st.one_of(changed, changed, unknown, json_values([f.name for f in fields(TrainConfig)]))


def _run_config(value, path):
    from .config import TrainConfig
    return TrainConfig.from_dict(value)


def _config_names(path, example) -> tuple[str, ...]:
    from dataclasses import fields
    from .config import TrainConfig
    return ("config",) + tuple(f.name for f in fields(TrainConfig))


@lru_cache(maxsize=None)
def _train_parser():
    from .cli import build_parser
    return build_parser()


@lru_cache(maxsize=None)
def _train_options() -> tuple:
    """The argparse actions of ``aec-events train``'s options (no --help)."""
    parser = _train_parser()
    train = next(a for a in parser._actions if a.dest == "command").choices["train"]
    return tuple(a for a in train._actions if a.option_strings and "--help" not in a.option_strings)


def _train_flags() -> tuple[str, ...]:
    return tuple(s for a in _train_options() for s in a.option_strings)


def _flag_words(action, override: st.SearchStrategy) -> st.SearchStrategy:
    """Words for one option of the parser: what its type and choices take, or not quite."""
    if action.nargs == 0:
        return st.just([])
    if action.nargs in ("*", "+"):
        return st.lists(override, max_size=3)
    if action.choices:
        word = st.sampled_from(list(action.choices))
    elif action.type is int:
        word = st.builds(str, st.integers(-3, 30_000))
    elif action.type is float:
        word = st.builds(str, st.floats(-50, 50, **NORMAL) | FLOATS)
    else:
        word = st.sampled_from(WORDS) | st.text(max_size=8)
    return st.lists(word, min_size=1, max_size=1)


def cli_arguments() -> st.SearchStrategy:
    """``aec-events train`` command lines: each option with words its type takes, or any
    words (numbers, JSON, KEY=VALUE overrides with known and unknown keys), in any order."""
    keys = [k for ks in _override_keys().values() for k in ks]
    number = st.builds(str, st.integers(-5, 10 ** 6) | FLOATS | HUGE)
    override = st.builds(lambda k, v: f"{k}={v}", st.sampled_from(keys) | st.text(max_size=6),
                         number | SCALARS.map(json.dumps) | st.text(max_size=6))
    word = st.one_of(number, override, st.sampled_from(WORDS), st.text(max_size=10),
                     json_values().map(json.dumps))
    options = [a for a in _train_options()]
    typed = st.sampled_from(options).flatmap(
        lambda a: st.tuples(st.just(a.option_strings[-1]), _flag_words(a, override)))
    hostile = st.tuples(st.sampled_from([a.option_strings[-1] for a in options]), st.lists(word, max_size=3))
    pairs = st.lists(typed | typed | hostile, max_size=5).map(
        lambda items: [w for f, words in items for w in (f, *words)])
    return pairs | pairs | st.lists(st.sampled_from(_train_flags()) | word, max_size=10)


def _run_cli(argv, path):
    from .cli import config_from_args
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            args = _train_parser().parse_args(["train", *argv])
    except SystemExit as exc:
        if exc.code == 0:  # an abbreviation of --help
            return None
        text = stderr.getvalue()
        raise UsageError(text[text.find("error:"):].strip()) from None  # argparse's error, after its usage
    return config_from_args(args)


def _cli_names(path, argv) -> tuple[str, ...]:
    """A field, argparse's words for an option, or a file the command line names."""
    return _config_names(path, argv) + ("argument", "unrecognized arguments", "expects KEY=VALUE") \
        + tuple(w for w in argv if w)


# --- policy and checkpoint files ---------------------------------------------------------------
def tensors() -> st.SearchStrategy:
    """Tensors of any shape and dtype torch keeps, NaN and infinities among the floats."""
    import torch
    dtypes = st.sampled_from([np.float32, np.float64, np.int64, np.bool_, np.uint8, np.int32])
    arrays = hnp.arrays(dtypes, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=60),
                         elements=NORMAL)
    return arrays.map(lambda a: torch.from_numpy(np.ascontiguousarray(a)))


DELETE = "<deleted>"  # a change that removes the entry


@dataclass(frozen=True)
class StateChange:
    """A seed state (a policy's or a checkpoint's) with entries at ``paths`` replaced by values
    or deleted; ``state()`` makes it, copying along each changed path, the seed untouched."""
    seed: dict = field(repr=False)
    changes: tuple

    def state(self) -> dict:
        state = dict(self.seed)
        for path, value in self.changes:
            d = state
            for k in path[:-1]:
                if not isinstance(d.get(k), dict):
                    break
                d[k] = dict(d[k])
                d = d[k]
            else:
                if value is DELETE:
                    d.pop(path[-1], None)
                else:
                    d[path[-1]] = value
        return state


def _hostile_state(seed: dict) -> st.SearchStrategy:
    """``seed`` with one to three entries, at depth 1 to 3, replaced by a hostile value
    (a tensor of any shape and dtype, any JSON value, another format) or removed."""
    paths = []

    def walk(d, prefix):
        for k, v in d.items():
            paths.append(prefix + (k,))
            if isinstance(v, dict) and len(prefix) < 2:
                walk(v, prefix + (k,))
    walk(seed, ())
    formats = st.sampled_from(["aec-events-policy/1", "aec-events-checkpoint/1", "aec-events-policy/2",
                               "aec-events-checkpoint/0"])
    value = st.one_of(tensors(), json_values(), formats, st.just(DELETE))
    return st.builds(StateChange, st.just(seed),
                     st.lists(st.tuples(st.sampled_from(paths), value), min_size=1, max_size=3).map(tuple))


def _saved(state) -> bytes:
    import torch
    out = io.BytesIO()
    torch.save(state, out)
    return out.getvalue()


def _write_file(example, path: Path) -> None:
    """A changed state saved as torch saves it, else the bytes."""
    path.write_bytes(_saved(example.state()) if isinstance(example, StateChange) else bytes(example))


@lru_cache(maxsize=None)
def policy_seeds() -> tuple[dict, ...]:
    """Two shipped policies cut to 4 snapshots and 200 visited states, so that evaluating an
    accepted one stays fast; still whole policy files."""
    import torch
    out = []
    for name in ("events-o+15-seed0", "recorded-o+10-seed0"):
        state = torch.load(ROOT / "aec_events" / "pretrained" / f"{name}.pt", weights_only=True)
        snaps = state.get("snapshots", {})
        if snaps:
            state["snapshots"] = {k: v[-4:] for k, v in snaps.items()}
        state["visited_states"] = state["visited_states"][:200]
        out.append(state)
    return tuple(out)


def policy_files() -> st.SearchStrategy:
    seeds = policy_seeds()
    return st.one_of(*[_hostile_state(s) for s in seeds], mutations([_saved(s) for s in seeds]),
                     st.binary(max_size=64), st.just(b""))


def _run_policy(data, path):
    """What ``aec-events eval`` does with a file (on a 4^3 grid): load, evaluate, print."""
    from .metrics import evaluate, format_table
    from .policy_file import load_policy
    _write_file(data, path)
    result = evaluate(load_policy(path), n=4)
    return json.dumps(result), format_table(result)


@lru_cache(maxsize=None)
def checkpoint_trainer():
    """A small trainer (16 subspaces, no worker) after 20 iterations, and its state: the seed
    checkpoint."""
    from .config import TrainConfig
    from .embedded import EmbeddedTrainer
    config = TrainConfig(iterations=20, n_subspaces=16, threads=1, prefetch_fixations=0,
                         sensor_worker="thread", snapshots=4)
    trainer = EmbeddedTrainer(config)
    trainer.train(progress=False, log=lambda *line: None)
    state = trainer.state_dict()  # its timings zeroed: the same seed bytes every run
    state["wall_seconds"], state["stage_seconds"] = 0.0, dict.fromkeys(state["stage_seconds"], 0.0)
    return trainer, state


def checkpoint_files() -> st.SearchStrategy:
    _, seed = checkpoint_trainer()
    return st.one_of(_hostile_state(seed), mutations([_saved(seed)]), st.just(b""))


def _run_checkpoint(data, path):
    """What ``aec-events train --resume`` reads: the file, its config and each stage's state,
    loaded into the seed's trainer where the config is the seed's (a trainer per config would
    take a second an input; what a load leaves behind is overwritten by the next: none reads
    the trainer's state before); then the policies, as ``eval`` reads a checkpoint."""
    from .embedded import read_resumable
    from .policy_file import load_policy
    _write_file(data, path)
    state, config = read_resumable(path)
    trainer, _ = checkpoint_trainer()
    if config == trainer.config:
        trainer.restore(path, state)
    return load_policy(path)


# --- the firmware blob -------------------------------------------------------------------------
@lru_cache(maxsize=None)
def blob_seed() -> bytes:
    from firmware_model.blob import Region, write_blob
    arrays = [np.arange(12, dtype=np.int16).reshape(3, 4), np.array([-1, 2 ** 31 - 1], np.int32),
              np.zeros((2, 2, 2, 2), np.uint8), np.array(7, np.int64), np.zeros(0, np.int8)]
    return write_blob([Region(f"r{k}", a, k - 2) for k, a in enumerate(arrays)])


@dataclass(frozen=True)
class WithCrc:
    """A mutated blob with its header's CRC made right again, so that the mutation reaches
    the region table."""
    blob: Mutation

    def __bytes__(self) -> bytes:
        data = bytes(self.blob)
        if len(data) < 32:
            return data
        return data[:20] + zlib.crc32(data[32:]).to_bytes(4, "little") + data[24:]


def blobs() -> st.SearchStrategy:
    from firmware_model.blob import Region, write_blob
    name = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,15}", fullmatch=True)
    array = hnp.arrays(st.sampled_from([np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32,
                                        np.int64, np.uint64]),
                       hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
    regions = st.lists(st.builds(Region, name, array, st.integers(-128, 127)), max_size=5,
                       unique_by=lambda r: r.name).map(write_blob)
    mutated = mutations([blob_seed()]) | regions.flatmap(lambda b: mutations([b]))
    return st.one_of(mutated.map(WithCrc), mutated, regions, st.binary(max_size=128))


def _run_blob(data, path):
    from firmware_model.blob import read_blob, write_blob
    regions = read_blob(bytes(data))
    again = read_blob(write_blob(regions.values()))  # (the layout it was read from may differ)
    if [(r.name, r.frac_bits, r.array.dtype, r.array.shape, r.array.tobytes()) for r in again.values()] != \
            [(r.name, r.frac_bits, r.array.dtype, r.array.shape, r.array.tobytes()) for r in regions.values()]:
        raise Crash("the regions of an accepted blob do not write and read back the same")
    return regions


# --- rmw_zenoh samples ------------------------------------------------------------------------
def _with_chunk(key: str, index: int, chunk: str) -> str:
    parts = key.split("/")
    parts[index % len(parts)] = chunk
    return "/".join(parts)


def rmw_samples() -> st.SearchStrategy:
    """(key, attachment) as a subscriber on rmw_zenoh's keys hears them: our topics' keys and ones
    with a chunk replaced, any text; attachments valid, absent, mutated or random bytes."""
    from .ros_zenoh import Attachment, topic_key
    from .transport import key_types
    keys = st.sampled_from([topic_key(0, topic, ros_type) for topic, ros_type in key_types().items()])
    valid = Attachment(1, 1_700_000_000_000_000_000, bytes(range(16))).encode()
    key = keys | st.builds(_with_chunk, keys, st.integers(0, 8), st.text(max_size=80)) | st.text(max_size=200)
    return st.tuples(key, st.none() | mutations([valid]) | st.binary(max_size=64))


def _run_rmw(example, path):
    from types import SimpleNamespace
    from .ros_zenoh import qualified, read_sample
    from .transport import key_types
    key, attachment = example
    sample = SimpleNamespace(key_expr=key, payload=b"", attachment=None if attachment is None else
                             SimpleNamespace(to_bytes=lambda: bytes(attachment)))
    return read_sample(sample, {qualified(topic): ros_type for topic, ros_type in key_types().items()})


# --- the targets -------------------------------------------------------------------------------
def _targets() -> dict[str, Target]:
    from firmware_model.blob import BlobError
    from .checkpoint import CheckpointError
    from .codec import TYPES, CodecError
    from .config import ConfigError
    from .recording import RecordingError
    from .ros_zenoh import RmwFormatError
    out = {}
    for typename in TYPES.values():
        short = typename.rsplit("/", 1)[1]
        out[f"cdr-{short}"] = Target(
            f"cdr-{short}", f"codec.MessageDecoder of a topic's {short} CDR, then the address filter",
            lambda typename=typename: cdr_payloads(typename), _run_cdr(typename), (CodecError,),
            lambda path, example, typename=typename: (typename, typename.rsplit("/", 1)[1], "evt3"))
    targets = [
        Target("evt3", "codec.Evt3Decoder of a topic's EVT 3.0 packets, then the address filter", evt3_streams,
               _run_evt3, (CodecError,), lambda path, example: ("evt3",)),
        Target("mcap", "recording.RecordingReader: summary, records, messages", lambda: mutations(mcap_seeds()),
               _run_mcap, (RecordingError,), suffix=".mcap"),
        *[Target(fmt, f"importers.read_camera (or read_stereo) of a {suffix} file", lambda fmt=fmt: camera_files(fmt),
                 _run_camera, (RecordingError,), suffix=suffix) for fmt, (suffix, _) in CAMERA_SEEDS.items()],
        Target("npz", "importers.import_recording of an .npz camera file", npz_files, _run_npz,
               (RecordingError,), suffix=".npz", made=_messages_written),
        Target("side", "importers.import_recording with a side file", side_files, _run_side,
               (RecordingError,), suffix=".json", made=_messages_written),
        Target("config", "config.TrainConfig.from_dict", config_dicts, _run_config, (ConfigError,),
               _config_names),
        Target("cli", "aec-events train's options: cli.config_from_args", cli_arguments, _run_cli,
               (ConfigError, RecordingError, UsageError), _cli_names),
        Target("policy", "policy_file.load_policy, then metrics.evaluate", policy_files, _run_policy,
               (CheckpointError,), suffix=".pt"),
        Target("checkpoint", "embedded.read_resumable and restore, policy_file.load_policy",
               checkpoint_files, _run_checkpoint, (CheckpointError, ConfigError), suffix=".pt"),
        Target("blob", "firmware_model.blob.read_blob", blobs, _run_blob, (BlobError,), lambda path, example: ()),
        Target("rmw", "ros_zenoh.read_sample: a sample's rmw_zenoh key and attachment", rmw_samples, _run_rmw,
               (RmwFormatError,), lambda path, example: (example[0],)),
    ]
    out.update({t.name: t for t in targets})
    return out


TARGETS = _targets()


# --- running -----------------------------------------------------------------------------------
def _describe(example) -> str:
    text = repr(example)
    return text if len(text) <= 300 else f"{text[:300]}... ({len(text)} characters)"


def _on_alarm(signum, frame):
    raise Hang(f"no result after {HANG_S:.0f} CPU s")


def cpu_s() -> float:
    """This process's CPU seconds and its reaped children's (a reader run in a child of its own)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def attempt(target: Target, example, path: Path) -> tuple[str, float]:
    """("rejected" | "accepted", CPU seconds, the children's included) of one input; a ``Crash``
    for anything else."""
    main = threading.current_thread() is threading.main_thread()
    if main:
        previous = signal.signal(signal.SIGPROF, _on_alarm)
        signal.setitimer(signal.ITIMER_PROF, HANG_S)  # the process's CPU time
    cpu0 = cpu_s()
    try:
        made = target.made(target.run(example, path))
        outcome = "accepted"
    except target.clear as exc:
        message, names = str(exc), target.names(path, example)
        if not message or (names and not any(n in message for n in names)):
            raise Crash(f"{target.name}: a rejection that does not name {' or '.join(names) or 'the problem'}: "
                        f"{type(exc).__name__}: {message!r}\ninput: {_describe(example)}") from None
        outcome = "rejected"
    except Crash as exc:
        raise Crash(f"{target.name}: {exc}\ninput: {_describe(example)}") from None
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # Hang, MemoryError, RecursionError, a Rust panic, ...
        raise Crash(f"{target.name}: {type(exc).__name__}: {exc}\ninput: {_describe(example)}\n"
                    + "".join(traceback.format_exception(exc)[-6:])) from None
    finally:
        if main:
            signal.setitimer(signal.ITIMER_PROF, 0)
            signal.signal(signal.SIGPROF, previous)
    cpu = cpu_s() - cpu0
    limit_s = EXAMPLE_LIMIT_S + MESSAGE_S * (made if outcome == "accepted" else 0)
    if cpu > limit_s:
        raise Crash(f"{target.name}: {cpu:.1f} CPU s for one input (limit {limit_s:.1f} s)\n"
                    f"input: {_describe(example)}")
    return outcome, cpu


def _resume(state: Path | None, key: dict, counts: Counter, slowest: list, jump: list, crashes: list):
    """(the first draw to make, the wall seconds already spent) from ``state``, whose counts are
    put into the run's (in place); (0, 0.0) without a state of the same run."""
    if state is None or not state.exists():
        return 0, 0.0
    saved = json.loads(state.read_text())
    theirs = {k: saved.get(k) for k in key}
    if theirs != key:
        raise ValueError(f"{state}: the state of another run ({theirs}, not {key})")
    counts.update(saved["counts"])
    slowest[:], jump[:], crashes[:] = saved["slowest"], saved["jump"], saved["crashes"]
    return int(saved["chunks_done"]), float(saved["wall_s"])


def _write_state(state: Path, value: dict) -> None:
    partial = state.with_name(state.name + ".tmp")
    partial.write_text(json.dumps(value))
    os.replace(partial, state)   # a run killed mid-write leaves the state before whole


def peak_rss_mb() -> float:
    """The peak resident memory of this process or of its largest reaped child."""
    return max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024


@contextlib.contextmanager
def _stderr_silenced(quiet: bool):
    """File descriptor 2 to /dev/null: native decoders (aedat's Rust panics) write there."""
    if not quiet:
        yield
        return
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def chunk_seed(seed: int, chunk: int) -> int | str:
    """The hypothesis seed of a run's ``chunk``-th draw of ``CHUNK_EXAMPLES`` inputs: ``seed`` for
    the first, so a short run draws the same inputs however long a run it starts; "seed/chunk"
    (a text: no other run's seed) for the others."""
    return seed if chunk == 0 else f"{seed}/{chunk}"


def run_target(target: Target, examples: int, workdir: Path, seed: int = 0, derandomize: bool = False,
               raise_crashes: bool = False, keep: int = 5, quiet: bool = False, journal: Path | None = None,
               progress=None, state: Path | None = None) -> dict:
    """Draw ``examples`` inputs of ``target`` (hypothesis, reproducible from ``seed``, in draws
    of ``CHUNK_EXAMPLES``) and count them: rejected, accepted, crashes (the first ``keep``
    described). With ``raise_crashes`` the first crash fails the run, shrunk by hypothesis to a
    minimal input; ``quiet``: what native code writes to stderr is dropped; ``journal``: each
    input is described there before it runs (what killed a process, if one dies);
    ``progress(done, examples, wall s)`` is called after each draw; ``state``: the counts are
    written there after each draw, and a run given the state of an interrupted one with the same
    target, examples and seed goes on from the draw after its last (each draw is seeded by its
    index, so the counts are those of an uninterrupted run). ``rss_growth_mb`` is the peak
    RSS's growth over the run (a resumed run: over its own part), ``rss_growth_after_first_mb``
    its growth after the first draw: the decoder's, not hypothesis's own record."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / f"input{target.suffix}"
    counts: Counter = Counter()
    slowest, jump = [0.0, ""], [0.0, ""]  # the slowest input, the input that raised the peak RSS most
    crashes: list[str] = []
    strategy = target.strategy()  # its seed files read before the memory is measured
    rss0 = peak_rss_mb()

    def draw(example):
        if journal is not None:
            journal.write_text(f"{sum(counts.values())} inputs done; then {_describe(example)}")
        before = peak_rss_mb()
        try:
            outcome, cpu = attempt(target, example, path)
        except Crash as crash:
            if raise_crashes:
                raise
            counts["crashes"] += 1
            if len(crashes) < keep:
                crashes.append(str(crash))
            return
        counts[outcome] += 1
        if cpu > slowest[0]:
            slowest[:] = [cpu, _describe(example)[:120]]
        if peak_rss_mb() - before > jump[0]:
            jump[:] = [peak_rss_mb() - before, _describe(example)[:120]]

    wall0, rss_first = time.perf_counter(), None
    per_draw = examples if derandomize else CHUNK_EXAMPLES  # (derandomized draws would repeat)
    key = {"decoder": target.name, "examples": examples, "seed": seed, "per_draw": per_draw}
    first_chunk, wall_before = _resume(state, key, counts, slowest, jump, crashes)
    for chunk, start in enumerate(range(0, examples, per_draw)):
        if chunk < first_chunk:
            continue
        draws = settings(max_examples=min(per_draw, examples - start), database=None, deadline=None,
                         derandomize=derandomize, print_blob=False, suppress_health_check=list(HealthCheck),
                         phases=(Phase.generate, Phase.shrink) if raise_crashes else (Phase.generate,)
                         )(given(strategy)(draw))
        with warnings.catch_warnings(), _stderr_silenced(quiet):  # hostile input warns by design
            warnings.simplefilter("ignore")
            (draws if derandomize else hypothesis_seed(chunk_seed(seed, chunk))(draws))()
        rss_first = peak_rss_mb() if rss_first is None else rss_first
        if state is not None:
            _write_state(state, {**key, "chunks_done": chunk + 1, "counts": dict(counts), "slowest": slowest,
                                 "jump": jump, "crashes": crashes,
                                 "wall_s": wall_before + time.perf_counter() - wall0})
        if progress is not None:
            progress(sum(counts.values()), examples, wall_before + time.perf_counter() - wall0)
    rss1 = peak_rss_mb()
    result = {"decoder": target.name, "what": target.what,
              "examples": sum(counts[k] for k in ("rejected", "accepted", "crashes")),
              "rejected": counts["rejected"], "accepted": counts["accepted"], "crashes": counts["crashes"],
              "slowest_cpu_s": slowest[0], "slowest_input": slowest[1],
              "wall_s": wall_before + time.perf_counter() - wall0, "resumed_at_draw": first_chunk,
              "peak_rss_mb": rss1, "rss_growth_mb": rss1 - rss0,
              "rss_growth_after_first_mb": rss1 - (rss_first if rss_first is not None else rss0),
              "largest_rss_step_mb": jump[0],
              "largest_rss_step_input": jump[1], "crash_reports": crashes}
    result["memory_blowup"] = result["rss_growth_mb"] > MEMORY_LIMIT_MB
    return result
