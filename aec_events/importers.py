"""Real recordings into our MCAP, and events back out for DV users.

Camera files, one reader per format, each giving the events of one camera stream
(``aec_events.events``) and the sensor size (width, height); ``read_camera`` picks the reader by
the file's extension or by ``fmt``:

- ``aedat4``: AEDAT4 (iniVation DV), read by faery; a file may hold several event streams (a
  stereo recording), each named by its track id, its output name and its camera;
- ``raw``: Prophesee EVT 2.0 and 3.0, read by faery, and EVT 2.1, which faery does not decode
  yet, by ``decode_evt21`` (the header names version and size);
- ``dat``: Prophesee DAT (CD events), read by faery;
- ``hdf5``: HDF5, read by h5py: Prophesee's layout (``CD/events``, fields x, y, p, t) or the flat
  one of DSEC and others (``events/x``, ``y``, ``t``, ``p``). Prophesee compresses with its ECF
  codec, an HDF5 filter plugin that must be on ``HDF5_PLUGIN_PATH``;
- ``rosbag``: ROS 1 ``.bag``, ROS 2 ``.db3`` and ``.mcap`` (or a bag folder), read by rosbags:
  topics of ``event_camera_msgs/EventPacket`` (and of its predecessor
  ``event_array_msgs/EventArray``) in ``evt3`` encoding, and of ``dvs_msgs/EventArray`` (and
  ``prophesee_event_msgs/EventArray``); each topic is one stream;
- ``npz``: event arrays, either one structured array ``events`` (fields t, x, y, p) or four
  arrays ``t``, ``x``, ``y``, ``p``.

A stereo file (two event streams) gives both eyes (``read_stereo``): the streams asked for, else
the ones whose names say left and right, else the first two in the file's order (AEDAT4 track
ids, bag topics sorted by name) as left and right.

A side file (JSON) may add what a camera file cannot hold: the commanded gaze and the saccade
markers, and the camera offset. Without it those channels are marked absent in the metadata,
and training from the file says they are missing.

Events become ``EventPacket`` messages of ``packet_us`` each, merged in time with the side
file's messages. Times stay those of the file (microseconds). Export writes one eye's events
to AEDAT4 with ``faery``.

Side file::

    {"offset_deg": 10.0,
     "joints":   [[t_us, version, tilt, vergence, fixation, "pre" | "post"], ...],
     "saccades": [[t_us, "plan" | "onset" | "offset", fixation, lx, ly, rx, ry], ...]}
"""

from __future__ import annotations

import importlib
import io
import json
import math
import re
import zipfile
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

import numpy as np

from .codec import EVT3_CLOCK_US, MSG_DIR, TYPES, CodecError, decode_evt3, msg_definition, typestore
from .events import EVENT_DTYPE, make_events
from .messages import EYES, MARKER_KINDS, PHASES, EventPacket, Joints, SaccadeMarker
from .recording import RecordingError, RecordingReader, RecordingWriter
from .transport import KEYS

FORMATS = {".aedat4": "aedat4", ".raw": "raw", ".dat": "dat", ".h5": "hdf5", ".hdf5": "hdf5",
           ".bag": "rosbag", ".db3": "rosbag", ".mcap": "rosbag", ".npz": "npz"}
ECF_FILTER = 0x8ECF   # Prophesee's HDF5 filter id
HDF5_CPU_S = 1        # an HDF5 file's reader: this many CPU s, and 1 more per MB of file
PACKET_TYPES = ("event_camera_msgs/msg/EventPacket", "event_array_msgs/msg/EventArray")
ARRAY_TYPES = ("dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray")
MAX_TIME_US = (1 << 31) * 1_000_000 - EVT3_CLOCK_US  # a stamp's seconds are int32, less a packet
MAX_PACKETS = 1_000_000           # event packets an import makes, all held in memory
MAX_SPAN_US = 40_000 * 1_000_000  # 11 h: each 4096 us of it is a TIME_HIGH word of the packets


@contextmanager
def _reading(path, what: str):
    """The reader library's own error, named with the file (a Rust panic is a BaseException)."""
    try:
        yield
    except (RecordingError, KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:
        text = str(exc).splitlines()[0][:200] if str(exc) else ""
        raise RecordingError(f"{path}: not a readable {what} file ({type(exc).__name__}: {text})") from None


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError as exc:  # e.g. a name too long
        raise RecordingError(f"{path}: {exc.strerror}") from None


def _concatenated(chunks, path, where: str) -> np.ndarray:
    if not chunks or not sum(len(c) for c in chunks):
        raise RecordingError(f"{path}: {where} holds no events")
    return np.concatenate(chunks)


def _listing(streams: dict) -> str:
    return "; ".join(f"{k} ({', '.join(n)})" if n else k for k, n in streams.items()) or "none"


def _pick(streams: dict, choice, path) -> str:
    """The key of the one event stream that ``choice`` names (any of its names), or of the only one."""
    listing = _listing(streams)
    if choice is None:
        if len(streams) == 1:
            return next(iter(streams))
        raise RecordingError(f"{path}: {len(streams)} event streams ({listing}): choose one "
                             "(--left-stream / --right-stream), or import two with --stereo")
    hits = [k for k, names in streams.items() if str(choice) == k or str(choice) in names]
    if len(hits) != 1:
        raise RecordingError(f"{path}: {'no' if not hits else 'more than one'} event stream named "
                             f"{choice!r} (streams: {listing})")
    return hits[0]


def assign_eyes(streams: dict, left=None, right=None, path="") -> dict[str, str]:
    """{eye: stream key} of a stereo file: the streams asked for; else those whose names say
    left and right; else the first two in the file's order as left and right."""
    eyes = {eye: _pick(streams, choice, path) for eye, choice in zip(EYES, (left, right)) if choice is not None}
    rest = [k for k in streams if k not in eyes.values()]
    for eye in EYES:
        named = [k for k in rest if any(eye in n.lower() for n in (k, *streams[k]))]
        if eye not in eyes and len(named) == 1:
            eyes[eye] = named[0]
            rest.remove(named[0])
    for eye in EYES:
        if eye not in eyes and rest:
            eyes[eye] = rest.pop(0)
    if len(eyes) < 2 or eyes["left"] == eyes["right"]:
        raise RecordingError(f"{path}: a stereo import needs two event streams; "
                             f"found {len(streams)}: {_listing(streams)}")
    return {eye: eyes[eye] for eye in EYES}


# --- AEDAT4 -----------------------------------------------------------------------------------
AEDAT4_MAGIC = b"#!AER-DAT4.0\r\n"


def _check_aedat4_layout(path: Path) -> None:
    """What faery's AEDAT4 decoder would trust, checked first: the description (the XML string
    of the IOHeader flatbuffer) must be UTF-8, on which the decoder aborts the whole process,
    and no packet may declare more bytes than the file holds before its data table, which the
    decoder would allocate (GBs from a flipped bit) before finding them missing."""
    import struct
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(len(AEDAT4_MAGIC) + 4)
        if len(head) < len(AEDAT4_MAGIC) + 4 or not head.startswith(AEDAT4_MAGIC):
            return  # not AEDAT4 at all: the decoder says so
        header_size = struct.unpack_from("<I", head, len(AEDAT4_MAGIC))[0]
        buf = f.read(min(header_size, size))  # no more than the file holds
        table_at, text = 0, b""
        try:  # root table -> its vtable -> field 1 (the data table's position), 2 (the description)
            table = struct.unpack_from("<I", buf, 0)[0]
            vtable = table - struct.unpack_from("<i", buf, table)[0]
            fields = struct.unpack_from(f"<{(struct.unpack_from('<H', buf, vtable)[0] - 4) // 2}H", buf, vtable + 4)
            table_at = struct.unpack_from("<q", buf, table + fields[1])[0] if len(fields) > 1 and fields[1] else 0
            if len(fields) > 2 and fields[2]:
                at = table + fields[2]
                start = at + struct.unpack_from("<I", buf, at)[0]
                text = buf[start + 4:start + 4 + struct.unpack_from("<I", buf, start)[0]]
        except struct.error:  # offsets off the header: the decoder may still read one, so the packets are checked
            table_at, text = 0, b""
        try:
            text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{path}: not a readable AEDAT4 file (its description is not UTF-8: "
                                 f"{exc})") from None
        at, end = len(head) + header_size, table_at if 0 < table_at <= size else size
        while at + 8 <= end:  # packets: stream id i32, byte size u32, the bytes
            f.seek(at + 4)
            declared = struct.unpack("<I", f.read(4))[0]
            if declared > end - at - 8:
                raise RecordingError(f"{path}: not a readable AEDAT4 file (the packet at byte {at} declares "
                                     f"{declared} bytes, {end - at - 8} are left)")
            at += 8 + declared


def aedat4_streams(path) -> dict[str, tuple[str, ...]]:
    """{track id: (output name, camera)} of the event streams of an AEDAT4 file."""
    import faery
    _check_aedat4_layout(Path(path))
    with _reading(path, "AEDAT4"):
        decoder = faery.aedat.Decoder(str(path))
        outputs = {node.name: node for top in decoder.description() if top.name == "outInfo"
                   for node in top.nodes}
        streams = {}
        for track in (t for t in decoder.tracks() if t.data_type == "events"):
            node = outputs.get(str(track.id))
            output = {} if node is None else node.attributes
            info = next((n.attributes for n in (node.nodes if node else []) if n.name == "info"), {})
            streams[str(track.id)] = tuple(str(attributes[k].value) for attributes, k in
                                           ((output, "originalOutputName"), (info, "source")) if k in attributes)
    return streams


def read_aedat4(path, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of one event stream of an AEDAT4 file (its only one, or ``stream``)."""
    import faery
    key = _pick(aedat4_streams(path), stream, path)
    with _reading(path, "AEDAT4"):
        decoder = faery.aedat.Decoder(str(path))
        size = next(t.dimensions for t in decoder.tracks() if str(t.id) == key)
        chunks = [packet for track, packet in decoder if str(track.id) == key]
    raw = _concatenated(chunks, path, "the events stream" + (f" {key}" if stream is not None else ""))
    return make_events(raw["t"].astype(np.int64), raw["x"], raw["y"], raw["on"]), (int(size[0]), int(size[1]))


# --- Prophesee .raw and .dat (faery) -----------------------------------------------------------
def _no_size(path):
    return RecordingError(f"{path}: the header holds no sensor size: give it (--sensor-size W H)")


def raw_header(path) -> tuple[dict[str, str], int]:
    """({field: value}, data offset) of a Prophesee .raw header: its leading ``% field value`` lines."""
    fields, offset = {}, 0
    with open(path, "rb") as f:
        for line in iter(f.readline, b""):
            if not line.startswith(b"%"):
                break
            offset += len(line)
            key, _, value = line[1:].decode("ascii", "replace").strip().partition(" ")
            fields[key] = value.strip()
            if key == "end":
                break
    return fields, offset


def _evt21_size(fields: dict) -> tuple[int, int] | None:
    found = dict(re.findall(r"(width|height)=(\d+)", fields.get("format", "")))
    geometry = re.fullmatch(r"(\d+)x(\d+)", fields.get("geometry", ""))
    if len(found) == 2:
        return int(found["width"]), int(found["height"])
    return (int(geometry[1]), int(geometry[2])) if geometry else None


def decode_evt21(words: np.ndarray) -> np.ndarray:
    """Events of EVT 2.1 words (uint64), as Prophesee's decoder (openeb) reads them: a 4-bit type;
    TIME_HIGH (0x8) sets time bits 6-33, each CD word (0x0 OFF, 0x1 ON) adds 6 bits of time and
    holds 32 pixels from x; words before the first TIME_HIGH are dropped; a TIME_HIGH falling by
    the full range starts a new 2^34 us loop."""
    kind = (words >> np.uint64(60)).astype(np.uint8)
    high_at = np.flatnonzero(kind == 0x8)
    high = ((words[high_at] >> np.uint64(32)) & np.uint64((1 << 28) - 1)).astype(np.int64) << 6
    loops = np.r_[0, np.cumsum(high[:-1] - high[1:] >= ((1 << 28) - 1) << 6)]
    last_high = np.searchsorted(high_at, np.arange(len(words)), side="right") - 1
    cd = np.flatnonzero((kind <= 1) & (last_high >= 0))
    word, base = words[cd], (high + (loops << 34))[last_high[cd]]
    t = base + ((word >> np.uint64(54)) & np.uint64(0x3F)).astype(np.int64)
    x = ((word >> np.uint64(43)) & np.uint64(0x7FF)).astype(np.int64)
    y = ((word >> np.uint64(32)) & np.uint64(0x7FF)).astype(np.int64)
    mask = (word & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    row, offset = np.nonzero((mask[:, None] >> np.arange(32, dtype=np.uint32)) & 1)   # ascending x per word
    return make_events(t[row], x[row] + offset, y[row], kind[cd][row] == 1)


def read_raw(path, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of a Prophesee .raw file, EVT 2.0, 2.1 or 3.0 as its header says;
    ``sensor_size`` where the header has none. faery decodes EVT 2.0 and 3.0; EVT 2.1, which
    faery does not decode yet, is ``decode_evt21``'s."""
    import faery
    with _reading(path, "Prophesee .raw (EVT 2.0 / 2.1 / 3.0)"):
        fields, offset = raw_header(path)
        if not offset:
            raise RecordingError(f"{path}: not a Prophesee .raw file (no '% ...' header)")
        if fields.get("evt") == "2.1" or fields.get("format", "").split(";")[0] in ("EVT21", "EVT2.1"):
            size = sensor_size or _evt21_size(fields)
            if size is None:
                raise _no_size(path)
            data = Path(path).read_bytes()[offset:]
            words = np.frombuffer(data[:len(data) // 8 * 8], "<u8")
            if "legacy" in (fields.get("endianness", ""), *re.findall(r"endianness=(\w+)", fields.get("format", ""))):
                words = (words << np.uint64(32)) | (words >> np.uint64(32))   # the 32-bit halves swapped
            events = decode_evt21(words)
            if not len(events):
                raise RecordingError(f"{path}: the file holds no events")
            return events, (int(size[0]), int(size[1]))
        try:
            decoder = faery.evt.Decoder(str(path), None if sensor_size is None else tuple(sensor_size), None)
        except RuntimeError as exc:
            if "no size" in str(exc):
                raise _no_size(path) from None
            raise
        size = decoder.dimensions
        chunks = [packet["events"] for packet in decoder if "events" in packet]
    raw = _concatenated(chunks, path, "the file")
    return make_events(raw["t"].astype(np.int64), raw["x"], raw["y"], raw["on"]), (int(size[0]), int(size[1]))


def read_dat(path, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of a Prophesee .dat file of CD events."""
    import faery
    with _reading(path, "Prophesee .dat"):
        decoder = faery.dat.Decoder(str(path), None if sensor_size is None else tuple(sensor_size), None)
        if decoder.event_type not in ("cd", "2d"):
            raise RecordingError(f"{path}: a .dat file of {decoder.event_type} events, not of CD events")
        size = decoder.dimensions
        if size is None:
            raise _no_size(path)
        chunks = list(decoder)
    raw = _concatenated(chunks, path, "the file")
    # a CD event's payload is its polarity
    return make_events(raw["t"].astype(np.int64), raw["x"], raw["y"], raw["payload"] > 0), (int(size[0]), int(size[1]))


# --- HDF5 (h5py) ------------------------------------------------------------------------------
def _readable(dataset, path):
    """Raise if ``dataset`` needs an HDF5 filter this HDF5 library does not have (ECF: Prophesee's)."""
    import h5py
    plist = dataset.id.get_create_plist()
    for i in range(plist.get_nfilters()):
        code, _, _, name = plist.get_filter(i)
        if not h5py.h5z.filter_avail(code):
            hint = (": Prophesee's ECF codec, whose HDF5 plugin (hdf5_ecf) must be on HDF5_PLUGIN_PATH"
                    if code == ECF_FILTER else " (pip install hdf5plugin may have it)")
            raise RecordingError(f"{path}: {dataset.name} is compressed with HDF5 filter {code} "
                                 f"({name.decode(errors='replace') if isinstance(name, bytes) else name}), "
                                 f"not available here{hint}")


def in_bounded_process(function, args, cpu_s: int, wall_s: float):
    """``function(*args)`` in a forked child process held to ``cpu_s`` CPU seconds (RLIMIT_CPU)
    and ``wall_s`` of wall time; its result, pickled back. For C libraries that can loop without
    end or die on a damaged file, which no Python signal interrupts: a RecordingError the
    function raises is raised here; a child that runs out of time or dies is a RecordingError
    saying so (the caller names the file)."""
    import faulthandler
    import os
    import pickle
    import resource
    import select
    import signal
    import time
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: nothing but the function, then out without the parent's exit handlers
        try:
            os.close(read_end)
            faulthandler.disable()  # a crash is the parent's to report, in one line
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # no core file where it is stopped
            resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
            try:
                payload = pickle.dumps((True, function(*args)), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException as exc:
                payload = pickle.dumps((False, str(exc) if isinstance(exc, RecordingError)
                                        else f"{type(exc).__name__}: {exc}"))
            view = memoryview(payload)
            while view:
                view = view[os.write(write_end, view):]
        finally:
            os._exit(0)
    os.close(write_end)
    chunks, deadline, status = [], time.monotonic() + wall_s, None
    try:
        while True:
            ready, _, _ = select.select([read_end], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise RecordingError(f"its reader took more than {wall_s:.0f} s")
            chunk = os.read(read_end, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
        status = os.waitpid(pid, 0)[1]
    finally:
        os.close(read_end)
        if status is None:  # timed out or interrupted: the child must not outlive the call
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        if sig in (signal.SIGXCPU, signal.SIGKILL):
            raise RecordingError(f"its reader ran past {cpu_s} CPU s")
        raise RecordingError(f"its reader died of {signal.Signals(sig).name}")
    if not chunks:
        raise RecordingError("its reader ended without a result")
    ok, value = pickle.loads(b"".join(chunks))
    if not ok:
        raise RecordingError(value)
    return value


def read_hdf5(path, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of an HDF5 file in Prophesee's layout (``CD/events``, size from its
    ``geometry`` attribute "WxH") or the flat one (``events/x, y, t, p``, times plus a ``t_offset``
    where there is one); ``sensor_size`` where the file has none. libhdf5 can spin without end on
    a damaged file (docs/reliability.md), so the file is read in a process of its own, held to
    HDF5_CPU_S plus 1 CPU s per MB of file."""
    import os
    size_mb = os.path.getsize(path) / 2 ** 20
    try:
        columns, geometry = in_bounded_process(_hdf5_contents, (path,), cpu_s=HDF5_CPU_S + int(size_mb),
                                               wall_s=60 + 10 * (HDF5_CPU_S + size_mb))
    except RecordingError as exc:
        message = str(exc)
        raise RecordingError(message if message.startswith(f"{path}:")
                             else f"{path}: not a readable HDF5 file ({message})") from None
    geometry = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", geometry)
    if sensor_size is not None:
        size = tuple(sensor_size)
    elif geometry:
        size = (int(geometry[1]), int(geometry[2]))
    else:
        raise RecordingError(f"{path}: no sensor size (a 'geometry' attribute \"WxH\"): give it (--sensor-size W H)")
    if len({len(c) for c in columns}) != 1 or not len(columns[0]):
        raise RecordingError(f"{path}: the event arrays are empty or of different lengths")
    return make_events(columns[0].astype(np.int64), *columns[1:3], columns[3] > 0), (int(size[0]), int(size[1]))


def _hdf5_contents(path) -> tuple[list, str]:
    """([t, x, y, p] columns, the root's geometry attribute as text) of an HDF5 file."""
    import h5py
    try:  # registers blosc, zstd, ... with h5py where it is installed
        importlib.import_module("hdf5plugin")
    except ImportError:
        pass
    with _reading(path, "HDF5"), h5py.File(path, "r") as f:
        if isinstance(f.get("CD/events"), h5py.Dataset):
            dataset = f["CD/events"]
            _readable(dataset, path)
            raw = dataset[()]
            columns = [raw[k] for k in "txyp"]
        elif isinstance(f.get("events"), h5py.Group) and {"t", "x", "y", "p"} <= set(f["events"]):
            for k in "txyp":
                _readable(f["events"][k], path)
            columns = [f["events"][k][()] for k in "txyp"]
            if isinstance(f.get("t_offset"), h5py.Dataset):
                columns[0] = columns[0].astype(np.int64) + int(f["t_offset"][()])
        else:
            raise RecordingError(f"{path}: no events (expected CD/events, or events/x, y, t, p; found "
                                 f"{', '.join(f) or 'nothing'})")
        return columns, str(f.attrs.get("geometry", ""))


# --- ROS bags (rosbags) -----------------------------------------------------------------------
@lru_cache(maxsize=1)
def bag_typestore():
    """The event messages of bags and what they hold (ROS 2 bags need not carry their
    definitions): EventPacket, event_array_msgs/EventArray (EventPacket's fields), dvs_msgs'
    Event and EventArray, std_msgs/Header, builtin_interfaces/Time, and nothing else: rosbags'
    reader registers a bag's default typestore anew at each open, and the codec's whole one
    (ROS 2 Humble's types) would cost 0.08 s an open (docs/reliability.md)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    whole = typestore()
    definitions = get_types_from_msg(msg_definition(TYPES[EventPacket]), PACKET_TYPES[1])
    for typename in ("dvs_msgs/msg/Event", "dvs_msgs/msg/EventArray"):
        package, _, name = typename.split("/")
        definitions.update(get_types_from_msg((MSG_DIR / f"{package}.{name}.msg").read_text(), typename))
    definitions.update({k: whole.fielddefs[k] for k in (TYPES[EventPacket], "std_msgs/msg/Header",
                                                        "builtin_interfaces/msg/Time")})
    store = get_typestore(Stores.EMPTY)
    store.register(definitions)
    return store


def rosbag_streams(path) -> dict[str, tuple[str, ...]]:
    """{topic: (message type,)} of the event topics of a bag, sorted by topic."""
    from rosbags.highlevel import AnyReader
    with _reading(path, "ROS bag"), AnyReader([Path(path)], default_typestore=bag_typestore()) as reader:
        return {c.topic: (c.msgtype,) for c in sorted(reader.connections, key=lambda c: c.topic)
                if c.msgtype in PACKET_TYPES + ARRAY_TYPES}


def decode_evt3_stream(payloads, width: int, height: int) -> np.ndarray:
    """Events of one topic's evt3 packets, by the codec's decoder, as one stream (as upstream's
    one stateful decoder per topic reads them): the words hold the sensor times themselves, with
    the 24-bit clock unwrapped, counted from 0 (the packets' ``time_base`` is not used)."""
    return decode_evt3(b"".join(bytes(p) for p in payloads), width, height)


def _array_events(messages) -> np.ndarray:
    """Events of dvs_msgs-style arrays: rosbags gives each event as an object, read in one pass."""
    rows = np.array([(e.ts.sec * 1_000_000 + e.ts.nanosec // 1000, e.x, e.y, e.polarity)
                     for m in messages for e in m.events], np.int64).reshape(-1, 4)
    return make_events(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3] > 0)


def read_rosbag(path, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of one event topic of a ROS bag (its only one, or ``stream``)."""
    from rosbags.highlevel import AnyReader
    topic = _pick(rosbag_streams(path), stream, path)
    with _reading(path, "ROS bag"), AnyReader([Path(path)], default_typestore=bag_typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        messages = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
    if not messages:
        raise RecordingError(f"{path}: topic {topic} holds no messages")
    # the fields read from here on are the bag's own definition's: a damaged one lacks them
    with _reading(path, "ROS bag"):
        size = (int(messages[0].width), int(messages[0].height))
        if connections[0].msgtype in ARRAY_TYPES:
            events = _array_events(messages)
        else:
            other = sorted({m.encoding for m in messages} - {"evt3"})
            if other:
                raise RecordingError(f"{path}: topic {topic}: events in {', '.join(map(repr, other))} encoding, "
                                     "which is not decoded here (only evt3 is)")
            try:
                events = decode_evt3_stream([m.events for m in messages], *size)
            except CodecError as exc:
                raise RecordingError(f"{path}: topic {topic}: {exc}") from None
    if not len(events):
        raise RecordingError(f"{path}: topic {topic} holds no events")
    if size[0] == 0 or size[1] == 0:
        if sensor_size is None:
            raise RecordingError(f"{path}: topic {topic} gives no sensor size: give it (--sensor-size W H)")
        size = tuple(sensor_size)
    return events, size


READERS = {"aedat4": read_aedat4, "raw": read_raw, "dat": read_dat, "hdf5": read_hdf5, "rosbag": read_rosbag}
STREAMS = {"aedat4": aedat4_streams, "rosbag": rosbag_streams}


def _npy(path, archive, member: str) -> np.ndarray:
    """One array of an .npz, its declared shape checked against the bytes it holds before
    anything is allocated for it (numpy would allocate what the header says)."""
    raw = archive.read(member)  # decompressed as far as it goes, the CRC checked
    fp = io.BytesIO(raw)
    version = np.lib.format.read_magic(fp)
    if version not in ((1, 0), (2, 0)):
        raise RecordingError(f"{path}: {member}: .npy format version {version} is not read")
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran_order, dtype = read_header(fp)
    held = len(raw) - fp.tell()
    if dtype.hasobject or not dtype.itemsize or math.prod(shape) * dtype.itemsize != held:
        raise RecordingError(f"{path}: {member} declares {shape} of {dtype}, not the {held} bytes it holds")
    array = np.frombuffer(raw, dtype, math.prod(shape), fp.tell())
    return array.reshape(shape[::-1]).T if fortran_order else array.reshape(shape)


# the integer range each column takes, and whether it may be bool
NPZ_COLUMNS = {"t": (0, (1 << 63) - 1, False), "x": (0, 0xFFFF, False), "y": (0, 0xFFFF, False),
               "p": (0, 1, True)}


def _column(path, name: str, column: np.ndarray) -> np.ndarray:
    low, high, boolean = NPZ_COLUMNS[name]
    kinds = "biu" if boolean else "iu"
    if column.ndim != 1 or column.dtype.kind not in kinds:
        raise RecordingError(f"{path}: event column {name} is {column.dtype} of shape {column.shape}, "
                             f"expected one dimension of {'bools or ' if boolean else ''}integers")
    if len(column) and (column.min() < low or column.max() > high):
        raise RecordingError(f"{path}: event column {name} holds values outside {low}..{high}")
    return column


def read_npz(path) -> np.ndarray:
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            members = {name.removesuffix(".npy"): name for name in archive.namelist()}
            if "events" in members:
                raw = _npy(path, archive, members["events"])
                if raw.dtype.names is None or not {"t", "x", "y", "p"} <= set(raw.dtype.names):
                    raise RecordingError(f"{path}: 'events' must be a structured array with fields t, x, y, p")
                columns = {k: raw[k] for k in "txyp"}
            elif {"t", "x", "y", "p"} <= set(members):
                columns = {k: _npy(path, archive, members[k]) for k in "txyp"}
            else:
                raise RecordingError(f"{path}: no event arrays (expected 'events', or 't', 'x', 'y', 'p'; "
                                     f"found {', '.join(members) or 'nothing'})")
    except RecordingError:
        raise
    except Exception as exc:  # zipfile's and numpy's errors for a damaged file, named
        raise RecordingError(f"{path}: not a readable .npz file ({type(exc).__name__}: {exc})") from None
    columns = {k: _column(path, k, c) for k, c in columns.items()}
    if len({len(c) for c in columns.values()}) != 1 or not len(columns["t"]):
        raise RecordingError(f"{path}: the event arrays are empty or of different lengths")
    events = np.empty(len(columns["t"]), EVENT_DTYPE)
    for k, c in columns.items():
        events[k] = c
    return events


def check_events(events: np.ndarray, size, path) -> np.ndarray:
    """Events sorted in time and inside the sensor, or a clear error."""
    width, height = size
    if width > 2048 or height > 2048:
        raise RecordingError(f"{path}: a {width} x {height} sensor is beyond EVT 3.0's 2048 x 2048")
    if np.any(np.diff(events["t"]) < 0):
        raise RecordingError(f"{path}: event times go backwards")
    if events["t"][0] < 0 or events["t"][-1] >= MAX_TIME_US:
        raise RecordingError(f"{path}: event times {events['t'][0]}..{events['t'][-1]} us are outside "
                             f"0..{MAX_TIME_US} us (a message stamp's range)")
    outside = (events["x"] >= width) | (events["y"] >= height)
    if outside.any():
        raise RecordingError(f"{path}: {int(outside.sum())} events outside the {width} x {height} sensor")
    return events


def _side_rows(path, side: dict, key: str, length: int, make) -> list:
    rows = side.get(key, [])
    if not isinstance(rows, list):
        raise RecordingError(f"{path}: {key} must be a list of rows, got {type(rows).__name__}")
    out = []
    for k, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != length:
            raise RecordingError(f"{path}: {key}[{k}] must be a row of {length} values, got {row!r}"[:300])
        try:
            message = make(*row)
        except (ValueError, TypeError, OverflowError) as exc:
            raise RecordingError(f"{path}: {key}[{k}] {row!r}: {exc}"[:300]) from None
        if not -MAX_TIME_US <= message.t_us < MAX_TIME_US or not 0 <= message.fixation < 1 << 63:
            raise RecordingError(f"{path}: {key}[{k}]: time {message.t_us} us or fixation "
                                 f"{message.fixation} out of range")
        out.append(message)
    return out


def _joints(t, version, tilt, vergence, fixation, phase) -> Joints:
    joints = Joints(int(t), float(version), float(tilt), float(vergence), int(fixation), phase)
    if phase not in PHASES or not np.all(np.isfinite(joints.as_array())):
        raise ValueError(f"want finite angles and a phase of {', '.join(PHASES)}")
    return joints


def _saccade(t, kind, fixation, lx, ly, rx, ry) -> SaccadeMarker:
    if kind not in MARKER_KINDS:
        raise ValueError(f"kind {kind!r} is none of {', '.join(MARKER_KINDS)}")
    return SaccadeMarker(kind, int(t), int(fixation), (float(lx), float(ly)), (float(rx), float(ry)))


def read_side(path) -> tuple[list, dict]:
    """(messages, info) of a side file; anything else in it is a RecordingError naming the row."""
    path = Path(path)
    try:
        side = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        raise RecordingError(f"{path}: not a valid side file ({type(exc).__name__}: {exc})") from None
    if not isinstance(side, dict):
        raise RecordingError(f"{path}: a side file is a JSON object (offset_deg, joints, saccades), "
                             f"got {type(side).__name__}")
    messages = _side_rows(path, side, "joints", 6, _joints) + _side_rows(path, side, "saccades", 7, _saccade)
    offset = side.get("offset_deg", 0.0)
    if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not -360 <= offset <= 360:
        raise RecordingError(f"{path}: offset_deg must be a number of degrees (-360..360), got {offset!r}"[:300])
    info = {k: side[k] for k in ("offset_deg",) if k in side}
    return messages, info


def packet_edges(t: np.ndarray, packet_us: int) -> np.ndarray:
    """The edges of consecutive packets of ``packet_us`` from the first of the sorted times ``t``
    to past the last; a silence of whole packets is one empty packet, so there are at most twice
    as many packets as times, whatever time they span."""
    occupied = np.unique((t.astype(np.int64) - int(t[0])) // packet_us)
    return int(t[0]) + packet_us * np.union1d(occupied, occupied + 1)


def packets(events: np.ndarray, eye: str, packet_us: int, size, edges=None) -> list[EventPacket]:
    """The packets of the events between ``edges`` (default: ``packet_edges``)."""
    t = events["t"]
    edges = packet_edges(t, packet_us) if edges is None else edges
    cuts = np.searchsorted(t, edges)
    return [EventPacket(eye, int(a), int(b), events[i:j], -1, *size) for a, b, i, j in
            zip(edges[:-1], edges[1:], cuts[:-1], cuts[1:])]


def _format(path: Path, fmt) -> str:
    fmt = fmt or ("rosbag" if path.is_dir() else FORMATS.get(path.suffix.lower()))
    if fmt not in READERS and fmt != "npz":
        raise RecordingError(f"{path}: {'format ' + repr(fmt) if fmt else 'unknown extension ' + repr(path.suffix)}: "
                             f"name one of {', '.join([*READERS, 'npz'])} (--format)")
    return fmt


def read_camera(path, fmt=None, stream=None, sensor_size=None) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of one camera stream of a file, checked (``check_events``); the
    reader by ``fmt`` or by the file's extension; ``stream`` names one of several (AEDAT4, bags)."""
    from .geometry import SENSOR_HEIGHT, SENSOR_WIDTH
    path = Path(path)
    if not _exists(path):
        raise RecordingError(f"{path}: no such file")
    fmt = _format(path, fmt)
    if stream is not None and fmt not in STREAMS:
        raise RecordingError(f"{path}: a {fmt} file holds one event stream: a stream name applies "
                             f"to {' and '.join(STREAMS)} files")
    if fmt == "npz":
        events, size = read_npz(path), tuple(sensor_size or (SENSOR_WIDTH, SENSOR_HEIGHT))
    else:
        events, size = READERS[fmt](path, stream, sensor_size)
    return check_events(events, size, path), size


def read_stereo(path, fmt=None, left_stream=None, right_stream=None, sensor_size=None) -> dict[str, tuple]:
    """{eye: (stream, events, (width, height))} of a file with two event streams (``assign_eyes``)."""
    path = Path(path)
    if not _exists(path):
        raise RecordingError(f"{path}: no such file")
    fmt = _format(path, fmt)
    if fmt not in STREAMS:
        raise RecordingError(f"{path}: a {fmt} file holds one camera; a stereo file is AEDAT4 or a ROS bag")
    eyes = assign_eyes(STREAMS[fmt](path), left_stream, right_stream, path)
    return {eye: (key, *read_camera(path, fmt, key, sensor_size)) for eye, key in eyes.items()}


def import_recording(out, left=None, right=None, side=None, packet_us: int = 10_000, fmt=None,
                     stereo=None, left_stream=None, right_stream=None, sensor_size=None) -> dict:
    """Write our MCAP from camera files per eye (``left``, ``right``: any format of ``read_camera``)
    or from one stereo file (``stereo``), and an optional side file."""
    if stereo is not None and (left is not None or right is not None):
        raise RecordingError("import takes --stereo FILE or --left/--right files, not both")
    if stereo is None and left is None and right is None:
        raise RecordingError("import needs --left and/or --right, or --stereo")
    if not 1 <= packet_us <= EVT3_CLOCK_US:
        raise RecordingError(f"--packet-us must be 1..{EVT3_CLOCK_US} (the EVT 3.0 clock's period), "
                             f"got {packet_us}")
    if stereo is not None:
        cameras = {eye: (stereo, *camera) for eye, camera in read_stereo(stereo, fmt, left_stream, right_stream,
                                                                     sensor_size).items()}
    else:
        cameras = {eye: (path, stream, *read_camera(path, fmt, stream, sensor_size))
                   for eye, path, stream in (("left", left, left_stream), ("right", right, right_stream))
                   if path is not None}
    messages, info, sources = [], {"source": "import"}, {}
    for eye, (path, stream, events, size) in cameras.items():
        sources[eye] = {"file": str(path), "format": _format(Path(path), fmt), "events": int(len(events)),
                        "width": size[0], "height": size[1],
                        "t_first_us": int(events["t"][0]), "t_last_us": int(events["t"][-1])}
        if stream is not None:
            sources[eye]["stream"] = stream
        span = int(events["t"][-1]) - int(events["t"][0])
        if span > MAX_SPAN_US:
            raise RecordingError(f"{path}: events span {span / 1e6:.0f} s: more than the "
                                 f"{MAX_SPAN_US / 3.6e9:.0f} h an import holds")
        edges = packet_edges(events["t"], packet_us)
        if len(edges) - 1 > MAX_PACKETS:
            raise RecordingError(f"{path}: {len(edges) - 1} packets of {packet_us} us (--packet-us): more "
                                 f"than the {MAX_PACKETS} an import holds")
        messages += packets(events, eye, packet_us, size, edges)
    if side is not None:
        extra, side_info = read_side(side)
        messages += extra
        info.update(side_info)
        if "offset_deg" in side_info:
            info["config"] = {"offset_deg": side_info["offset_deg"]}
    present = {KEYS[f"{eye}_events"] for eye in sources}
    present |= {KEYS["joints"] for m in messages if isinstance(m, Joints)}
    present |= {KEYS["saccade"] for m in messages if isinstance(m, SaccadeMarker)}
    info["absent"] = ["/" + k for k in (KEYS["joints"], KEYS["saccade"], KEYS["left_events"],
                                        KEYS["right_events"]) if k not in present]
    info["cameras"] = sources
    # in time order; at equal times the markers and joints first (a packet ends at its time)
    messages.sort(key=lambda m: (m.t_end_us if isinstance(m, EventPacket) else m.t_us,
                                 isinstance(m, EventPacket)))
    with RecordingWriter(out, info, calibrated=False) as writer:  # a real camera: its lens unknown
        for message in messages:
            writer.write(message)
    return {"messages": dict(writer.counts), "cameras": sources, "absent": info["absent"]}


def export_aedat4(recording, out, eye: str = "left") -> int:
    """One eye's events of a recording into an AEDAT4 file (faery); the event count."""
    import faery
    with RecordingReader(recording) as reader:
        reader.require([KEYS[f"{eye}_events"]])
        packets_of_eye = [m for _, m, _ in reader.messages([KEYS[f"{eye}_events"]])]
    events = np.concatenate([m.events for m in packets_of_eye])
    if not len(events):
        raise RecordingError(f"{recording}: no {eye} events to export")
    array = np.zeros(len(events), faery.EVENTS_DTYPE)
    array["t"], array["x"], array["y"], array["on"] = events["t"], events["x"], events["y"], events["p"]
    size = (packets_of_eye[0].width, packets_of_eye[0].height)
    faery.events_stream_from_array(array, dimensions=size).to_file(str(out), zero_t0=False)
    return int(len(events))
