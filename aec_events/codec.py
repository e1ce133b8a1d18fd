"""One codec for every transport (docs/conventions.md): stage messages <-> ROS 2 messages in CDR bytes.

rosbags' typestore registers the message definitions shipped in ``aec_events/msg`` and does
the CDR. Events travel as EVT 3.0 words in ``event_camera_msgs/msg/EventPacket`` (encoding
"evt3"), so third-party decoders read them (the evt3 package, faery, event_camera_codecs):
``time_base`` is the packet's start in nanoseconds and event times are microseconds after it
(24-bit EVT 3.0 time: a packet spans at most 16.7 s). Message stamps are nanoseconds of the
sensor clock.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .events import EVENT_DTYPE, empty_events
from .geometry import SENSOR_HEIGHT, SENSOR_WIDTH
from .messages import EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand

MSG_DIR = Path(__file__).with_name("msg")
TYPES = {EventPacket: "event_camera_msgs/msg/EventPacket", SaccadeMarker: "aec_msgs/msg/SaccadeMarker",
         Joints: "aec_msgs/msg/Gaze", TorsionCommand: "aec_msgs/msg/TorsionCommand",
         Reward: "aec_msgs/msg/Reward"}
EVT3_TIME_SPAN_US = 1 << 24
_ADDR_Y, _ADDR_X, _TIME_LOW, _TIME_HIGH = 0x0, 0x2, 0x6, 0x8


class CodecError(ValueError):
    """A payload that does not decode to a valid message: raised with what was wrong."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_HUMBLE)
    definitions = {}
    for typename in TYPES.values():
        text = (MSG_DIR / f"{typename.rsplit('/', 1)[1]}.msg").read_text()
        definitions.update(get_types_from_msg(text, typename))
    store.register(definitions)
    return store


def msg_definition(typename: str) -> str:
    """The .msg text of one of our types (for MCAP schemas)."""
    return (MSG_DIR / f"{typename.rsplit('/', 1)[1]}.msg").read_text()


# --- EVT 3.0 ----------------------------------------------------------------------------------
def encode_evt3(events: np.ndarray, t0_us: int) -> np.ndarray:
    """EVT 3.0 words (uint16, little endian, as uint8) of sorted events, times after t0_us.
    Each event is an EVT_ADDR_X word, preceded by TIME_HIGH, TIME_LOW and ADDR_Y words where
    those change (and before the first event)."""
    if len(events) == 0:
        return np.zeros(0, np.uint8)
    t = events["t"].astype(np.int64) - int(t0_us)
    if t[0] < 0 or np.any(np.diff(t) < 0) or t[-1] >= EVT3_TIME_SPAN_US:
        raise CodecError("evt3: events must be sorted, at or after the packet start and span "
                         f"less than {EVT3_TIME_SPAN_US} us")
    x, y = events["x"].astype(np.uint16), events["y"].astype(np.uint16)
    if x.max() >= 2048 or y.max() >= 2048:
        raise CodecError("evt3: addresses must be below 2048")
    high, low = (t >> 12).astype(np.uint16), (t & 0xFFF).astype(np.uint16)
    first = np.zeros(len(t), bool)
    first[0] = True
    new_high = first | np.r_[False, high[1:] != high[:-1]]
    new_low = new_high | np.r_[False, low[1:] != low[:-1]]
    new_y = new_high | np.r_[False, y[1:] != y[:-1]]
    count = 1 + new_high.astype(np.int64) + new_low + new_y
    start = np.cumsum(count) - count
    words = np.empty(int(count.sum()), np.uint16)
    words[start[new_high]] = (_TIME_HIGH << 12) | high[new_high]
    at = start + new_high
    words[at[new_low]] = (_TIME_LOW << 12) | low[new_low]
    at = at + new_low
    words[at[new_y]] = (_ADDR_Y << 12) | y[new_y]
    at = at + new_y
    words[at] = (_ADDR_X << 12) | (events["p"].astype(np.uint16) << 11) | x
    return words.astype("<u2").view(np.uint8)


def decode_evt3(data, t0_us: int, width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT) -> np.ndarray:
    """Events of EVT 3.0 bytes, decoded by the third-party evt3 package."""
    import evt3
    raw = bytes(data)
    if len(raw) % 2:
        raise CodecError(f"evt3: {len(raw)} bytes is not a whole number of 16-bit words")
    if not raw:
        return empty_events()
    try:
        decoded = evt3.decode_bytes(raw, sensor_width=width, sensor_height=height)
    except Exception as exc:  # the decoder's own error, named
        raise CodecError(f"evt3: undecodable payload ({exc})") from None
    events = np.empty(len(decoded.x), EVENT_DTYPE)
    events["t"] = decoded.timestamp.astype(np.int64) + int(t0_us)
    events["x"], events["y"] = decoded.x, decoded.y
    events["p"] = decoded.polarity.astype(bool)
    return events


# --- messages <-> CDR -------------------------------------------------------------------------
def _header(store, t_us: int, frame_id: str = ""):
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    ns = int(t_us) * 1000
    return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


def _t_us(header) -> int:
    return (int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)) // 1000


def to_ros(message):
    """(typename, rosbags message object) of one of our messages."""
    store = typestore()
    typename = TYPES.get(type(message))
    if typename is None:
        raise CodecError(f"no ROS type for {type(message).__name__}")
    cls = store.types[typename]
    if isinstance(message, EventPacket):
        words = encode_evt3(message.events, message.t_start_us)
        return typename, cls(header=_header(store, message.t_end_us, message.eye), height=int(message.height),
                             width=int(message.width), seq=max(int(message.fixation), 0),
                             time_base=int(message.t_start_us) * 1000, encoding="evt3",
                             is_bigendian=False, events=words)
    if isinstance(message, SaccadeMarker):
        return typename, cls(header=_header(store, message.t_us), kind=message.kind,
                             fixation=max(int(message.fixation), 0),
                             target_left_px=np.asarray(message.target_left_px, np.float64),
                             target_right_px=np.asarray(message.target_right_px, np.float64))
    if isinstance(message, Joints):
        return typename, cls(header=_header(store, message.t_us), fixation=max(int(message.fixation), 0),
                             phase=message.phase, version_deg=float(message.version),
                             tilt_deg=float(message.tilt), vergence_deg=float(message.vergence))
    if isinstance(message, TorsionCommand):
        return typename, cls(header=_header(store, message.t_us), iteration=int(message.iteration),
                             fixation=max(int(message.fixation), 0),
                             cycloversion_deg=float(message.cycloversion),
                             cyclovergence_deg=float(message.cyclovergence),
                             left_deg=float(message.left), right_deg=float(message.right),
                             pre_cycloversion_deg=float(message.pre_cycloversion),
                             pre_cyclovergence_deg=float(message.pre_cyclovergence))
    return typename, cls(header=_header(store, message.t_us), iteration=int(message.iteration),
                         reward=float(message.reward),
                         scale_errors=np.asarray(message.scale_errors, np.float64))


def from_ros(typename: str, msg):
    """One of our messages from a rosbags message object of ``typename``."""
    if typename == TYPES[EventPacket]:
        if msg.encoding != "evt3":
            raise CodecError(f"EventPacket encoding {msg.encoding!r}: only evt3 is read")
        if msg.header.frame_id not in ("left", "right"):
            raise CodecError(f"EventPacket frame_id {msg.header.frame_id!r}: expected left or right")
        t0 = int(msg.time_base) // 1000
        events = decode_evt3(msg.events, t0, int(msg.width), int(msg.height))
        return EventPacket(msg.header.frame_id, t0, _t_us(msg.header), events, int(msg.seq),
                           int(msg.width), int(msg.height))
    if typename == TYPES[SaccadeMarker]:
        return SaccadeMarker(msg.kind, _t_us(msg.header), int(msg.fixation),
                             tuple(map(float, msg.target_left_px)), tuple(map(float, msg.target_right_px)))
    if typename == TYPES[Joints]:
        return Joints(_t_us(msg.header), float(msg.version_deg), float(msg.tilt_deg), float(msg.vergence_deg),
                      int(msg.fixation), msg.phase)
    if typename == TYPES[TorsionCommand]:
        return TorsionCommand(_t_us(msg.header), int(msg.iteration), float(msg.cycloversion_deg),
                              float(msg.cyclovergence_deg), float(msg.pre_cycloversion_deg),
                              float(msg.pre_cyclovergence_deg), int(msg.fixation))
    if typename == TYPES[Reward]:
        return Reward(_t_us(msg.header), int(msg.iteration), float(msg.reward),
                      tuple(map(float, msg.scale_errors)))
    raise CodecError(f"unknown message type {typename!r}")


def encode(message) -> tuple[str, bytes]:
    """(typename, CDR bytes)."""
    typename, msg = to_ros(message)
    return typename, bytes(typestore().serialize_cdr(msg, typename))


def decode(typename: str, payload) -> object:
    """A message from CDR bytes; a payload that is not a valid ``typename`` is a CodecError."""
    if typename not in TYPES.values():
        raise CodecError(f"unknown message type {typename!r}")
    try:
        msg = typestore().deserialize_cdr(bytes(payload), typename)
    except Exception as exc:
        raise CodecError(f"{typename}: malformed CDR payload ({type(exc).__name__}: {exc})") from None
    return from_ros(typename, msg)
