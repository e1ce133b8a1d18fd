"""Recordings (docs/recordings.md): the message stream persisted in MCAP, and read back.

After the mcap package, a writer and a reader kept apart. A recording is MCAP with the ``ros2``
profile: one channel per message key of ``transport.KEYS`` (topic ``/`` + key, as
zenoh-bridge-ros2dds names them), ``ros2msg`` schemas (each type's definition with its dependencies, from the codec's
typestore), ``cdr`` messages (the codec's bytes: the same bytes zenoh carries), in zstd chunks.
``log_time`` is the sensor clock (ns), ``publish_time`` the wall clock when it was written.
A metadata record ``aec-events`` says what made the file: the run config, seed, versions, the
codec's wire format (``codec.FORMAT``; a file without one holds format 1), and which channels an
imported file lacks. Readers decode each file in its own format.

The writer also draws the pictures of what it writes (``pictures.Pictures``): each eye's
events as images with its camera model, the head's joint states and the eyes' TF, on the
channels of the standard ROS 2 types that Foxglove, Rerun and RViz draw.
"""

from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata as package_metadata
from pathlib import Path

from .codec import FORMAT, PICTURE_TYPES, TYPES, CodecError, MessageDecoder, MessageEncoder, typestore
from .messages import EventPacket, Joints
from .transport import KEYS, key_for

METADATA_NAME = "aec-events"
SENSOR_KEYS = (KEYS["joints"], KEYS["saccade"], KEYS["left_events"], KEYS["right_events"])


class RecordingError(ValueError):
    """A recording that cannot be read as asked: named with its file and the problem."""


def topic_of(key: str) -> str:
    return "/" + key


def key_of(topic: str) -> str:
    return topic.lstrip("/")


def message_time_ns(message) -> int:
    """The sensor-clock time of a message (an event packet is complete at its end)."""
    return 1000 * int(message.t_end_us if isinstance(message, EventPacket) else message.t_us)


def versions() -> dict:
    out = {"python": platform.python_version()}
    for name in ("aec-events", "mcap", "rosbags", "eclipse-zenoh", "torch", "numpy"):
        try:
            out[name] = package_metadata.version(name)
        except package_metadata.PackageNotFoundError:
            out[name] = None
    return out


class _ClosedOnExit:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RecordingWriter(_ClosedOnExit):
    """Write messages (ours, or CDR bytes as they came off zenoh) to an MCAP file."""

    def __init__(self, path, info: dict | None = None, chunk_size: int = 1 << 20, pictures: bool = True,
                 calibrated: bool = True):
        """``pictures``: draw them (``pictures.Pictures``; the head's offset and baseline from
        ``info``'s config); ``calibrated``: the cameras are the emulated DAVIS346's (an
        imported camera's intrinsics are unknown)."""
        from mcap.well_known import MessageEncoding, Profile
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=Profile.ROS2, library=f"aec-events {versions()['aec-events']}")
        self._message_encoding = MessageEncoding.CDR
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._encoder = MessageEncoder()
        self.counts: dict[str, int] = {}           # key -> messages written, the pictures apart
        self.picture_counts: dict[str, int] = {}   # key -> pictures drawn and written
        self._last_log_ns = 0
        self.bytes_written = 0
        self.pictures = _pictures_of((info or {}).get("config") or {}, calibrated) if pictures else None
        self._writer.add_metadata(METADATA_NAME, {k: json.dumps(v) for k, v in
                                                  {"versions": versions(), "format": FORMAT,
                                                   **(info or {})}.items()})

    def _channel(self, key: str, typename: str) -> int:
        from mcap.well_known import SchemaEncoding
        if key not in self._channels:
            if typename not in self._schemas:
                text, _ = typestore().generate_msgdef(typename, ros_version=2)
                self._schemas[typename] = self._writer.register_schema(typename, SchemaEncoding.ROS2,
                                                                       text.encode())
            self._channels[key] = self._writer.register_channel(topic_of(key), self._message_encoding,
                                                                self._schemas[typename])
        return self._channels[key]

    def write_payload(self, key: str, typename: str, payload: bytes, log_time_ns: int,
                      publish_time_ns: int | None = None) -> None:
        channel = self._channel(key, typename)
        self._last_log_ns = max(self._last_log_ns, int(log_time_ns))
        self._writer.add_message(channel, log_time=int(log_time_ns), data=payload,
                                 publish_time=time.time_ns() if publish_time_ns is None else int(publish_time_ns),
                                 sequence=self._sequence)
        self._sequence += 1
        counts = self.picture_counts if typename in PICTURE_TYPES.values() else self.counts
        counts[key] = counts.get(key, 0) + 1
        self.bytes_written += len(payload)

    def write(self, message) -> None:
        typename, payload = self._encoder.encode(message)
        self.write_payload(key_for(message), typename, payload, message_time_ns(message))
        self.draw(message)

    def draw(self, message) -> None:
        """The pictures of a message written (``write`` draws its own; one written as payload
        is drawn by this). Each is logged when the message that completed it came (an image
        once its eye's events have passed its period), so log times keep the file's order;
        its stamp is its own time."""
        if self.pictures is not None:
            self._write_pictures(self.pictures.take(message), message_time_ns(message))

    def _write_pictures(self, pictures, log_time_ns: int) -> None:
        for picture in pictures:
            typename, payload = self._encoder.encode(picture)
            self.write_payload(key_for(picture), typename, payload, max(message_time_ns(picture), log_time_ns))

    def close(self) -> None:
        if self._file.closed:
            return
        if self.pictures is not None:  # the images still open, logged after the last message
            self._write_pictures(self.pictures.flush(), self._last_log_ns)
        self._writer.finish()
        self._file.close()


def _pictures_of(config: dict, calibrated: bool):
    """The pictures' stage of a run's config (its head's offset and baseline, where it holds
    valid ones)."""
    from .geometry import BASELINE_M
    from .pictures import Pictures

    def number(name, default):
        value = config.get(name)
        valid = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        return float(value) if valid else default
    baseline_mm = number("baseline_mm", BASELINE_M * 1000)
    return Pictures(offset_deg=number("offset_deg", 0.0),
                    baseline_m=baseline_mm / 1000 if baseline_mm > 0 else BASELINE_M, calibrated=calibrated)


@dataclass(frozen=True)
class Record:
    key: str
    typename: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int


@lru_cache(maxsize=None)
def _record_reader():
    """mcap's StreamReader, parsing each record from its own bytes. Upstream parses a record
    from the file stream itself, so a length inside a record that claims more than the record
    holds (one flipped bit: a map's or an index's length) reads on through the rest of the file
    a few bytes a call, seconds for a 3 MB file; here it ends at the record's end."""
    import struct
    from io import BytesIO
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import StreamReader

    class RecordBoundedReader(StreamReader):
        def _read_record(self, opcode: int, length: int):
            body = self._stream.read(length)  # one read: the data section's CRC sees the same bytes
            if len(body) < length:
                raise EndOfFile()
            outer, self._stream = self._stream, ReadDataStream(BytesIO(body))
            try:
                return super()._read_record(opcode, length)
            except (EndOfFile, struct.error):
                raise McapError(f"a record (opcode {opcode:#04x}) whose fields run past its length of "
                                f"{length} bytes") from None
            finally:
                self._stream = outer
    return RecordBoundedReader


def stream_records(file, validate_crcs: bool = False):
    """The records of an MCAP file from its start (chunks opened), each parsed within its own
    length; no record can be longer than the file."""
    size = file.seek(0, 2)
    file.seek(0)
    return _record_reader()(file, skip_magic=False, validate_crcs=validate_crcs, record_size_limit=size).records


class RecordingReader(_ClosedOnExit):
    """Read a recording; every problem is a RecordingError that names the file."""

    def __init__(self, path):
        from mcap.reader import make_reader
        self.path = Path(path)
        try:
            is_file = self.path.is_file()
        except OSError as exc:  # e.g. a name too long
            raise RecordingError(f"{self.path}: {exc.strerror}") from None
        if not is_file:
            raise RecordingError(f"{self.path}: no such file")
        self._file = open(self.path, "rb")
        try:
            header = self._read_header()
            try:
                intact = self._summary_intact()
                self._file.seek(0)
                self.summary = make_reader(self._file).get_summary() if intact else None
            except Exception:  # no readable footer: cut short, or never finished
                self.summary = None
        except RecordingError:
            self._file.close()
            raise
        if header.profile != "ros2":
            self._file.close()
            raise RecordingError(f"{self.path}: MCAP profile {header.profile!r}, expected 'ros2'")
        self.truncated = self.summary is None
        self.info = self._read_info()
        self.format = self.info.get("format", 1)
        if isinstance(self.format, bool) or not isinstance(self.format, int) or self.format < 1:
            self._file.close()  # a damaged metadata record
            raise RecordingError(f"{self.path}: wire format {self.format!r} in the metadata is none")
        if self.format > FORMAT:
            self._file.close()
            raise RecordingError(f"{self.path}: wire format {self.format}, newer than this aec-events "
                                 f"reads ({FORMAT})")

    def _read_header(self):
        from mcap.records import Header
        try:
            first = next(iter(stream_records(self._file)))
        except Exception as exc:
            raise RecordingError(f"{self.path}: not an MCAP file ({type(exc).__name__}: {exc})") from None
        if not isinstance(first, Header):
            raise RecordingError(f"{self.path}: not an MCAP file (no header record)")
        return first

    def _summary_intact(self) -> bool:
        """Whether the footer's CRC of the summary section matches it (the mcap reader does not
        check it: a damaged summary would list channels the file does not hold). A file
        without one (CRC 0) is taken as it is."""
        import struct
        import zlib
        footer = struct.Struct("<BQQQI")  # opcode, record length, summary start, offset start, CRC
        size = self.path.stat().st_size
        if size < footer.size + 8:
            return False
        self._file.seek(size - 8 - footer.size)
        opcode, _, summary_start, _, crc = footer.unpack(self._file.read(footer.size))
        if crc == 0 or opcode != 0x02:
            return crc == 0
        covered_end = size - 8 - 4  # from the summary through the footer's fields before its CRC
        if not 0 < summary_start <= covered_end:
            return False
        self._file.seek(summary_start)
        return zlib.crc32(self._file.read(covered_end - summary_start)) == crc

    def _read_info(self) -> dict:
        """The ``aec-events`` metadata record (written first, so a truncated file has it too)."""
        from mcap.records import Metadata
        try:
            for record in stream_records(self._file):
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return {k: json.loads(v) for k, v in record.metadata.items()}
        except Exception:
            pass  # a file cut before or inside its metadata has none
        return {}

    def channels(self) -> dict[str, tuple[str, int]]:
        """{key: (type name, message count)} from the summary."""
        if self.truncated:
            raise RecordingError(f"{self.path}: no summary (truncated?); read it with allow_truncated=True")
        counts = self.summary.statistics.channel_message_counts if self.summary.statistics else {}
        lacking = [c.topic for c in self.summary.channels.values() if c.schema_id not in self.summary.schemas]
        if lacking:  # a damaged summary
            raise RecordingError(f"{self.path}: channel {', '.join(lacking)} has no schema in the summary")
        return {key_of(c.topic): (self.summary.schemas[c.schema_id].name, counts.get(cid, 0))
                for cid, c in self.summary.channels.items()}

    def require(self, keys) -> None:
        """A clear error if the recording lacks channels a consumer needs."""
        have = set(self.channels())
        missing = [k for k in keys if k not in have]
        if missing:
            absent = self.info.get("absent", [])
            why = f" (the importer marked them absent: {', '.join(absent)})" if absent else ""
            raise RecordingError(f"{self.path}: no channel {', '.join(topic_of(k) for k in missing)}{why}")

    def records(self, keys=None, start_ns: int | None = None, end_ns: int | None = None,
                allow_truncated: bool = False):
        """Records in file order (the order they were written), optionally only some keys and
        a log-time range [start_ns, end_ns). A truncated or corrupt file is an error, or with
        ``allow_truncated`` ends at its last whole message."""
        from mcap.records import Channel, Message, Schema
        topics = None if keys is None else {topic_of(k) for k in keys}
        listed = None if self.summary is None else {c.topic for c in self.summary.channels.values()}
        schemas, channels = {}, {}
        count = 0
        try:
            for record in stream_records(self._file, validate_crcs=True):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                if not isinstance(record, Message):
                    continue
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise RecordingError(f"{self.path}: a message on channel id {record.channel_id}, which "
                                         "no channel record before it defines")
                if (start_ns is not None and record.log_time < start_ns) or \
                        (end_ns is not None and record.log_time >= end_ns):
                    continue
                schema = schemas.get(channel.schema_id)
                if listed is not None and channel.topic not in listed:  # a damaged channel record
                    raise RecordingError(f"{self.path}: a record on channel {channel.topic!r}, which the "
                                         "summary does not list")
                if topics is not None and channel.topic not in topics:
                    continue
                if schema is None or schema.name not in TYPES.values():
                    raise RecordingError(f"{self.path}: channel {channel.topic} has type "
                                         f"{schema.name if schema else None!r}, not one of ours")
                count += 1
                yield Record(key_of(channel.topic), schema.name, record.data, record.log_time,
                             record.publish_time)
        except RecordingError:
            raise
        except Exception as exc:
            if not allow_truncated:
                raise RecordingError(f"{self.path}: truncated or corrupt after {count} messages "
                                     f"({type(exc).__name__}: {exc})") from None

    def time_window_ns(self, start_s: float | None, end_s: float | None, allow_truncated: bool = False):
        """(start, end) log times in ns of a window given in seconds after the first message."""
        if start_s is None and end_s is None:
            return None, None
        first = next(self.records(allow_truncated=allow_truncated), None)
        if first is None:
            raise RecordingError(f"{self.path}: no messages")
        t0 = first.log_time_ns
        return (None if start_s is None else t0 + int(start_s * 1e9),
                None if end_s is None else t0 + int(end_s * 1e9))

    def messages(self, keys=None, start_ns=None, end_ns=None, allow_truncated=False):
        """(key, message, log time ns) decoded by the codec in the file's format, one EVT 3.0
        decoder per channel."""
        decoder = MessageDecoder(self.format)
        for record in self.records(keys, start_ns, end_ns, allow_truncated):
            try:
                yield record.key, decoder.decode(record.typename, record.payload, record.key), record.log_time_ns
            except CodecError as exc:
                raise RecordingError(f"{self.path}: {topic_of(record.key)} at {record.log_time_ns} ns: {exc}") from None

    def wire_records(self, start_ns=None, end_ns=None, allow_truncated=False):
        """Records with payloads in the codec's current format: as stored, or, for a file of an
        older format, its event packets decoded and encoded again."""
        if self.format == FORMAT:
            yield from self.records(None, start_ns, end_ns, allow_truncated)
            return
        decoder, encoder = MessageDecoder(self.format), MessageEncoder()
        for record in self.records(None, start_ns, end_ns, allow_truncated):
            if record.typename == TYPES[EventPacket]:
                try:
                    payload = encoder.encode(decoder.decode(record.typename, record.payload, record.key))[1]
                except CodecError as exc:
                    raise RecordingError(f"{self.path}: {topic_of(record.key)} at {record.log_time_ns} ns: "
                                         f"{exc}") from None
                record = Record(record.key, record.typename, payload, record.log_time_ns, record.publish_time_ns)
            yield record

    def close(self) -> None:
        self._file.close()


# --- a recording as the sensor ------------------------------------------------------------------
@dataclass(frozen=True)
class RecordedFixation:
    """One saccade of a recording: its messages, and the commanded gaze before and after
    (``Joints``, read like the schedule's ``Gaze``)."""
    index: int
    pre_commanded: object
    post_commanded: object
    messages: tuple


def _shifted(message, shift_us: int, fixation: int):
    """A message moved by shift_us on the sensor clock and (a marker or joints) renumbered to
    ``fixation``."""
    from dataclasses import replace
    if isinstance(message, EventPacket):
        events = message.events.copy()
        events["t"] += shift_us
        return replace(message, t_start_us=message.t_start_us + shift_us,
                       t_end_us=message.t_end_us + shift_us, events=events)
    return replace(message, t_us=message.t_us + shift_us, fixation=fixation)


class RecordedSensor:
    """The sensor's messages of a recording, one saccade at a time: the eyes of a fixation
    source (``deliver``), as the emulated head is. A saccade runs from its pre-saccadic ``Joints`` to the next one's;
    fixations are numbered from 0 in file order. With ``loop`` the recording starts over at its
    end, later on the sensor clock, so time never goes backwards for the address filter."""

    def __init__(self, path, loop: bool = True, start_s: float | None = None, end_s: float | None = None):
        self.reader = RecordingReader(path)
        self.reader.require(SENSOR_KEYS)
        self.loop = loop
        self.start_ns, self.end_ns = self.reader.time_window_ns(start_s, end_s)
        self.position = 0      # fixations handed out
        self._open(0)

    def _groups(self):
        """The messages of each saccade, from its pre-saccadic joints to the next saccade's."""
        group = None
        for _, message, _ in self.reader.messages(SENSOR_KEYS, self.start_ns, self.end_ns):
            if isinstance(message, Joints) and message.phase == "pre":
                if group:
                    yield group
                group = []
            if group is not None:  # what precedes the first saccade belongs to none
                group.append(message)
        if group:
            yield group

    def _open(self, skip: int) -> None:
        self._pass, self._in_pass = 0, 0
        self._first_us = self._last_us = None  # the recording's span, from the first pass
        self._iterator = self._groups()
        for _ in range(skip):
            self._take()

    def _take(self):
        while True:
            for group in self._iterator:
                if self._pass == 0:
                    self._first_us = group[0].t_us if self._first_us is None else self._first_us
                    self._last_us = max(message_time_ns(m) // 1000 for m in group)
                k = self.position
                self._in_pass += 1
                self.position += 1
                shift_us = self._pass * (self._last_us - self._first_us + 1)
                return k, [_shifted(m, shift_us, k) for m in group]
            if self._in_pass == 0:
                raise RecordingError(f"{self.reader.path}: no saccade (pre-saccadic joints) in the "
                                     "recording" + (" range" if self.start_ns or self.end_ns else ""))
            if not self.loop:
                raise RecordingError(f"{self.reader.path}: the recording ends after "
                                     f"{self.position} fixations")
            self._pass, self._in_pass = self._pass + 1, 0
            self._iterator = self._groups()

    def next_fixation(self) -> RecordedFixation:
        k, messages = self._take()
        joints = [m for m in messages if isinstance(m, Joints)]
        post = next((j for j in joints if j.phase == "post"), None)
        if post is None:
            raise RecordingError(f"{self.reader.path}: saccade {k} has no post-saccadic joints")
        return RecordedFixation(k, joints[0], post, tuple(messages))

    def deliver(self):
        """The next saccade as the eyes deliver it (``fixation_source.Eyes``)."""
        from .fixation_source import FixationDelivery
        fixation = self.next_fixation()
        return FixationDelivery(fixation, fixation.pre_commanded, fixation.post_commanded, list(fixation.messages))

    def state_dict(self) -> dict:
        return {"position": self.position}

    def load_state_dict(self, state: dict) -> None:
        if "position" not in state:  # checkpoints that kept it twice, as schedule and sensor
            state = state["schedule"]
        if state["position"] != self.position:
            self.position = 0
            self._open(int(state["position"]))
