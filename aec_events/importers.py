"""Real recordings into our MCAP, and events back out for DV users.

- AEDAT4 (iniVation DV: DAVIS346 and other DV cameras), read by the ``aedat`` package: the
  events stream of the file, one eye;
- ``.npz``: event arrays, either one structured array ``events`` (fields t, x, y, p) or four
  arrays ``t``, ``x``, ``y``, ``p``;
- a side file (JSON) may add what a camera file cannot hold: the commanded gaze and the
  saccade markers, and the camera offset. Without it those channels are marked
  absent in the metadata, and training from the file says they are missing.

Events become ``EventPacket`` messages of ``packet_us`` each, merged in time with the side
file's messages. Times stay those of the file (microseconds). Export writes one eye's events
to AEDAT4 with ``faery``.

Side file::

    {"offset_deg": 10.0,
     "joints":   [[t_us, version, tilt, vergence, fixation, "pre" | "post"], ...],
     "saccades": [[t_us, "plan" | "onset" | "offset", fixation, lx, ly, rx, ry], ...]}
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .codec import EVT3_TIME_SPAN_US
from .events import EVENT_DTYPE
from .messages import MARKER_KINDS, PHASES, EventPacket, Joints, SaccadeMarker
from .recording import RecordingError, RecordingReader, RecordingWriter
from .transport import KEYS

MAX_TIME_US = (1 << 31) * 1_000_000 - EVT3_TIME_SPAN_US  # a stamp's seconds are int32, less a packet
MAX_PACKETS = 1_000_000               # event packets an import makes (2.8 h at 10 ms)


AEDAT4_MAGIC = b"#!AER-DAT4.0\r\n"


def _check_aedat4_description(path: Path) -> None:
    """The file's description (the XML string of its IOHeader flatbuffer) must be UTF-8: the
    aedat package aborts the whole process on one that is not (a panic across its FFI)."""
    import struct
    with open(path, "rb") as f:
        head = f.read(len(AEDAT4_MAGIC) + 4)
        if len(head) < len(AEDAT4_MAGIC) + 4 or not head.startswith(AEDAT4_MAGIC):
            return  # not AEDAT4 at all: the decoder says so
        size = struct.unpack_from("<I", head, len(AEDAT4_MAGIC))[0]
        buf = f.read(min(size, path.stat().st_size))  # no more than the file holds
    try:  # root table -> its vtable -> field 2 (the description) -> the string
        table = struct.unpack_from("<I", buf, 0)[0]
        vtable = table - struct.unpack_from("<i", buf, table)[0]
        if struct.unpack_from("<H", buf, vtable)[0] < 10:
            return  # no description field
        at = table + struct.unpack_from("<H", buf, vtable + 8)[0]
        start = at + struct.unpack_from("<I", buf, at)[0]
        text = buf[start + 4:start + 4 + struct.unpack_from("<I", buf, start)[0]]
    except struct.error:
        return  # offsets off the header: the decoder says so
    try:
        text.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{path}: not a readable AEDAT4 file (its description is not UTF-8: "
                             f"{exc})") from None


def read_aedat4(path) -> tuple[np.ndarray, tuple[int, int]]:
    """(events, (width, height)) of the events stream of an AEDAT4 file."""
    import aedat
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    _check_aedat4_description(path)
    try:
        decoder = aedat.Decoder(str(path))
        streams = decoder.id_to_stream()
        ids = [i for i, s in streams.items() if s.get("type") == "events"]
        if not ids:
            raise RecordingError(f"{path}: no events stream (streams: "
                                 f"{', '.join(s.get('type', '?') for s in streams.values()) or 'none'})")
        size = (int(streams[ids[0]]["width"]), int(streams[ids[0]]["height"]))
        chunks = [packet["events"] for packet in decoder
                  if "events" in packet and packet.get("stream_id", ids[0]) == ids[0]]
    except (RecordingError, KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # the reader's own error, named (a Rust panic is a BaseException)
        raise RecordingError(f"{path}: not a readable AEDAT4 file ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
    if not chunks or not sum(len(c) for c in chunks):
        raise RecordingError(f"{path}: the events stream holds no events")
    raw = np.concatenate(chunks)
    events = np.empty(len(raw), EVENT_DTYPE)
    events["t"], events["x"], events["y"] = raw["t"].astype(np.int64), raw["x"], raw["y"]
    events["p"] = raw["on"] if "on" in (raw.dtype.names or ()) else raw[raw.dtype.names[3]]
    return events, size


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


def packets(events: np.ndarray, eye: str, packet_us: int, size) -> list[EventPacket]:
    """Consecutive packets of ``packet_us`` over the events' time span."""
    t = events["t"]
    edges = np.arange(int(t[0]), int(t[-1]) + packet_us + 1, packet_us)
    cuts = np.searchsorted(t, edges)
    return [EventPacket(eye, int(a), int(b), events[i:j], -1, *size) for a, b, i, j in
            zip(edges[:-1], edges[1:], cuts[:-1], cuts[1:])]


def import_recording(out, left=None, right=None, side=None, packet_us: int = 10_000) -> dict:
    """Write our MCAP from camera files (AEDAT4 or .npz) per eye and an optional side file."""
    from .geometry import SENSOR_HEIGHT, SENSOR_WIDTH
    if left is None and right is None:
        raise RecordingError("import needs --left and/or --right")
    if not 1 <= packet_us <= EVT3_TIME_SPAN_US:
        raise RecordingError(f"--packet-us must be 1..{EVT3_TIME_SPAN_US} (an EVT 3.0 packet's span), "
                             f"got {packet_us}")
    messages, info, sources = [], {"source": "import"}, {}
    for eye, path in (("left", left), ("right", right)):
        if path is None:
            continue
        if Path(path).suffix.lower() == ".npz":
            events, size = read_npz(path), (SENSOR_WIDTH, SENSOR_HEIGHT)
        else:
            events, size = read_aedat4(path)
        check_events(events, size, path)
        span = int(events["t"][-1]) - int(events["t"][0])
        if span // packet_us >= MAX_PACKETS:  # one packet a packet_us, empty ones too, all in memory
            raise RecordingError(f"{path}: events span {span / 1e6:.0f} s, more than {MAX_PACKETS} packets "
                                 f"of {packet_us} us (--packet-us) an import holds")
        sources[eye] = {"file": str(path), "events": int(len(events)), "width": size[0], "height": size[1],
                        "t_first_us": int(events["t"][0]), "t_last_us": int(events["t"][-1])}
        messages += packets(events, eye, packet_us, size)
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
    with RecordingWriter(out, info) as writer:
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
