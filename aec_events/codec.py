"""One codec for every transport (docs/conventions.md): stage messages <-> ROS 2 messages in CDR bytes.

rosbags' typestore registers the message definitions shipped in ``aec_events/msg`` and does
the CDR. Events travel as ``event_camera_msgs/msg/EventPacket`` in the upstream EVT 3.0
convention (encoding "evt3", as event_camera_codecs, event_camera_py and the Metavision SDK read
it): the words hold the absolute sensor time on the 24-bit EVT 3.0 clock, every packet starts
with TIME_HIGH and TIME_LOW, ``time_base`` is 0, ``header.stamp`` is the first event's time (the
packet's start when it is empty), ``seq`` counts the topic's packets from 0 and
``header.frame_id`` is the eye's optical frame. Decoding is stateful, one ``Evt3Decoder`` per
topic, as upstream's is. Message stamps are nanoseconds of the sensor clock.

``FORMAT`` numbers this convention; recordings say which one they hold (``recording.py``), and
``MessageDecoder(1)`` reads the first one (event times after each packet's ``time_base``).
A ``TorsionCommand`` in the layout before ``controller`` and ``seq`` were appended (older
recordings) reads with controller "" and seq 0 (``EARLIER_LAYOUTS``).
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from .events import EVENT_DTYPE
from .geometry import SENSOR_HEIGHT, SENSOR_WIDTH
from .messages import (CameraModel, EventImage, EventPacket, EyeTransforms, FrameTransform, HeadJointState,
                       Joints, Reward, SaccadeMarker, TorsionCommand)

MSG_DIR = Path(__file__).with_name("msg")
TYPES = {EventPacket: "event_camera_msgs/msg/EventPacket", SaccadeMarker: "aec_msgs/msg/SaccadeMarker",
         Joints: "aec_msgs/msg/Gaze", TorsionCommand: "aec_msgs/msg/TorsionCommand",
         Reward: "aec_msgs/msg/Reward"}
# the pictures (aec_events/pictures.py): standard ROS 2 types, as the tools people look with read them
PICTURE_TYPES = {EventImage: "sensor_msgs/msg/Image", CameraModel: "sensor_msgs/msg/CameraInfo",
                 HeadJointState: "sensor_msgs/msg/JointState", EyeTransforms: "tf2_msgs/msg/TFMessage"}
OWN_TYPES = tuple(TYPES.values())  # defined by the .msg files of aec_events/msg
TYPES.update(PICTURE_TYPES)
# a layout a type had before fields were appended to it, read where the bytes are too short for
# the current one (CDR has no field names: only the length tells them apart)
EARLIER_LAYOUTS = {TYPES[TorsionCommand]: "aec_msgs/msg/TorsionCommandV0"}
FORMAT = 2                   # 1: times after each packet's time_base; 2: upstream EVT 3.0 (absolute)
FRAME_IDS = {"left": "left_camera_optical_frame", "right": "right_camera_optical_frame"}

EVT3_CLOCK_US = 1 << 24      # the 24-bit EVT 3.0 clock rolls over every 16.777216 s
MAX_PACKET_WORDS = 1 << 26   # 128 MB: a TIME_HIGH every 4096 us makes a packet of 76 h that long
# event_camera_codecs: a TIME_HIGH up to 10 steps (of 4096 us) below the last one is a sensor
# bit error, not a rollover; any larger step back is one rollover
ROLLOVER_SLACK = 10
(_ADDR_Y, _ADDR_X, _VECT_BASE_X, _VECT_12, _VECT_8, _TIME_LOW, _CONTINUED_4, _TIME_HIGH,
 _EXT_TRIGGER, _OTHERS, _CONTINUED_12) = 0, 2, 3, 4, 5, 6, 7, 8, 10, 14, 15
TRIGGER_DTYPE = np.dtype([("t", "<i8"), ("edge", "u1"), ("id", "u1")])


class CodecError(ValueError):
    """A payload that does not decode to a valid message: raised with what was wrong."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_HUMBLE)
    definitions = {}
    for typename in (*OWN_TYPES, *EARLIER_LAYOUTS.values()):
        text = (MSG_DIR / f"{typename.rsplit('/', 1)[1]}.msg").read_text()
        definitions.update(get_types_from_msg(text, typename))
    store.register(definitions)
    return store


def msg_definition(typename: str) -> str:
    """The .msg text of one of our types (for MCAP schemas)."""
    return (MSG_DIR / f"{typename.rsplit('/', 1)[1]}.msg").read_text()


# --- EVT 3.0 ----------------------------------------------------------------------------------
def encode_evt3(events: np.ndarray, t_start_us: int, t_end_us: int | None = None,
                width: int = 2048, height: int = 2048, after_us: int | None = None) -> np.ndarray:
    """EVT 3.0 words (uint16, little endian, as uint8) of one packet of sorted events over
    [t_start_us, t_end_us] (default: to the last event), absolute times on the 24-bit clock.

    TIME_HIGH and TIME_LOW open the packet (its start). TIME_HIGH then follows every step of the
    clock's upper 12 bits (each 4096 us) up to the end, as a Prophesee sensor sends it: the
    Metavision decoders (the evt3 package's among them) see a rollover only as a step back of
    nearly the whole clock. Each event is an EVT_ADDR_X word, preceded by TIME_LOW where the
    time changes or a TIME_HIGH came (those decoders reset the low bits on TIME_HIGH) and by
    EVT_ADDR_Y where y changes (and before the first event). TIME_LOW of the end closes the
    packet when the end is later than the last event, so a decoder knows the end. ``after_us``,
    the end of the topic's previous packet, fills the silence before the start with its
    TIME_HIGH steps too (when shorter than one rollover, which no decoder could tell)."""
    if t_end_us is None:
        t_end_us = int(events["t"][-1]) if len(events) else int(t_start_us)
    marks = np.r_[int(t_start_us), events["t"].astype(np.int64), int(t_end_us)]
    if marks[0] < 0 or np.any(np.diff(marks) < 0):
        raise CodecError("evt3: events must be sorted, within [start, end] of the packet, the start "
                         "not negative")
    x, y = events["x"].astype(np.uint16), events["y"].astype(np.uint16)
    if len(events) and (x.max() >= min(width, 2048) or y.max() >= min(height, 2048)):
        raise CodecError(f"evt3: events outside the {min(width, 2048)} x {min(height, 2048)} sensor")
    high, low = marks >> 12, (marks & 0xFFF).astype(np.uint16)
    previous_high = high[0] - 1  # before the start's TIME_HIGH, with the silence before it
    if after_us is not None and 0 <= int(t_start_us) - int(after_us) < EVT3_CLOCK_US:
        previous_high = min(int(after_us) >> 12, previous_high)
    steps = np.diff(np.r_[previous_high, high])  # TIME_HIGH words before each mark
    is_event = np.ones(len(marks), bool)
    is_event[[0, -1]] = False
    new_low = np.r_[True, marks[1:] != marks[:-1]] | (steps > 0)
    y_mark = np.r_[0, y, 0].astype(np.uint16)
    new_y = np.zeros(len(marks), bool)
    new_y[1:-1] = np.r_[True, y[1:] != y[:-1]][:len(events)]
    count = steps + new_low + new_y + is_event
    if count.sum() > MAX_PACKET_WORDS:  # a span from hostile times: refused before allocating
        raise CodecError(f"evt3: a packet over {t_start_us}..{t_end_us} us takes {int(count.sum())} words, "
                         f"more than {MAX_PACKET_WORDS}")
    start = np.cumsum(count) - count
    words = np.empty(int(count.sum()), np.uint16)
    is_high = np.ones(len(words), bool)
    at = start + steps
    words[at[new_low]] = (_TIME_LOW << 12) | low[new_low]
    is_high[at[new_low]] = False
    at = at + new_low
    words[at[new_y]] = (_ADDR_Y << 12) | y_mark[new_y]
    is_high[at[new_y]] = False
    at = at + new_y
    words[at[is_event]] = (_ADDR_X << 12) | (events["p"].astype(np.uint16) << 11) | x
    is_high[at[is_event]] = False
    # the TIME_HIGH words fill the rest: one per step of the upper bits, in order from the start's
    first = (int(previous_high) + 1) & 0xFFF
    words[is_high] = (_TIME_HIGH << 12) | (np.arange(first, first + int(steps.sum()), dtype=np.uint32) & 0xFFF)
    return words.astype("<u2").view(np.uint8)


def _words(data) -> np.ndarray:
    raw = np.frombuffer(bytes(data), np.uint8)
    if len(raw) % 2:
        raise CodecError(f"evt3: {len(raw)} bytes is not a whole number of 16-bit words")
    return raw.view("<u2")


def _latest(initial, values: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The latest of ``values`` set at or before each word (``count``: how many were set so
    far), ``initial`` before the first: decoder state carried word by word, vectorized."""
    return np.r_[np.asarray([initial], np.int64), values.astype(np.int64)][count]


def _vector_events(words, code, first, base_x, polarity):
    """(word index, bit, x, polarity) of the VECT_12 / VECT_8 events of words[first:], and the
    base x and polarity after them. VECT_BASE_X sets the base; each vector advances it."""
    seg, c = words[first:], code[first:]
    is_base, is_12, is_8 = c == _VECT_BASE_X, c == _VECT_12, c == _VECT_8
    step = np.where(is_12, 12, 0) + np.where(is_8, 8, 0)
    done = np.cumsum(step) - step  # x steps of the vectors before each word
    base_count = np.cumsum(is_base)
    base = (_latest(base_x, seg[is_base] & 0x7FF, base_count) + done
            - _latest(0, done[is_base], base_count))
    pol = _latest(polarity, (seg[is_base] >> 11) & 1, base_count)
    rows = np.flatnonzero(is_12 | is_8)
    bits = np.where(is_8[rows], seg[rows] & 0xFF, seg[rows] & 0xFFF).astype(np.int64)
    row, bit = np.nonzero((bits[:, None] >> np.arange(12)) & 1 == 1)
    x = (base[rows][row] + bit) & 0xFFFF  # a uint16 in upstream's decoder
    after = (int(base[-1] + step[-1]) & 0xFFFF, int(pol[-1])) if len(c) else (base_x, polarity)
    return first + rows[row], bit, x, pol[rows][row], after


class Evt3Decoder:
    """One topic's EVT 3.0 stream, packet by packet, as event_camera_codecs' evt3 decoder reads
    it (the decoder of event_camera_py and event_camera_renderer): state carries from one packet
    to the next, ``time_base`` plays no part.

    - Until a TIME_HIGH and then a TIME_LOW have come in one packet the time is unknown and only
      time words count; events before that are dropped (a stream joined mid-way).
    - Time = the last TIME_HIGH (with its rollovers) | the last TIME_LOW, microseconds. A
      TIME_HIGH more than ``ROLLOVER_SLACK`` steps below the previous one is one rollover of
      the 24-bit clock (+16.777216 s); up to that many below is a sensor bit error, kept as is.
      So consecutive TIME_HIGH words more than 4085 steps (16.73 s) apart, a stream silent that
      long without TIME_HIGH, read one rollover short (or more): upstream cannot tell, and
      neither can this (our packets send every step).
    - Where the packet that gives the time first also carries a ``stamp_us`` that is the sensor
      time of its first event (of its start when empty), congruent to it modulo the clock, as
      ours are, the stamp gives the rollovers before it; otherwise they count from 0, as
      upstream's do (a ROS bag's header stamps are host time).
    - Events outside ``width`` x ``height`` are dropped (counted in ``outside``), as upstream
      drops them; codes EVT 3.0 does not define are a CodecError.

    After ``decode``: ``start_us`` is the packet's start (the time of its first TIME_LOW before
    any event, else the time it came in at) and ``time_us`` its end (the time after its last word).
    """

    def __init__(self, width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT):
        self.width, self.height = int(width), int(height)
        self.valid = False    # the time is known
        self.high_us = 0      # the last TIME_HIGH, shifted, with the rollovers above bit 24
        self.low_us = 0       # the last TIME_LOW
        self.y = 0            # the last EVT_ADDR_Y
        self.base_x = 0       # where the next vector's first bit lies (VECT_BASE_X, advanced by each vector)
        self.polarity = 0     # VECT_BASE_X's polarity
        self.start_us = 0
        self.outside = 0

    @property
    def time_us(self) -> int:
        return self.high_us | self.low_us

    def decode(self, payload, stamp_us: int | None = None, triggers: bool = False):
        """The events of one packet's bytes (and, with ``triggers``, its EXT_TRIGGER events as
        a second array of TRIGGER_DTYPE)."""
        words = _words(payload)
        code = words >> 12
        was_valid, carried_us = self.valid, self.time_us
        is_low, is_y = code == _TIME_LOW, code == _ADDR_Y
        high_at, low_at, y_at = np.flatnonzero(code == _TIME_HIGH), np.flatnonzero(is_low), np.flatnonzero(is_y)
        highs = (words[high_at] & 0xFFF).astype(np.int64)
        back = highs < np.r_[(self.high_us >> 12) & 0xFFF, highs[:-1]] - ROLLOVER_SLACK
        high_table = np.r_[self.high_us, (((self.high_us >> 24) + np.cumsum(back)) << 24) | (highs << 12)]
        low_table = np.r_[self.low_us, words[low_at] & 0xFFF].astype(np.int64)
        self.high_us, self.low_us = int(high_table[-1]), int(low_table[-1])
        first = 0  # the first word read for events
        if not was_valid:  # the first TIME_LOW after a TIME_HIGH in this packet gives the time
            k = np.searchsorted(low_at, high_at[0]) if len(high_at) else len(low_at)
            if k == len(low_at):
                empty = np.zeros(0, EVENT_DTYPE)
                return (empty, np.zeros(0, TRIGGER_DTYPE)) if triggers else empty
            first = int(low_at[k]) + 1
        self.valid = True
        rest = code[first:]
        unknown = (rest == 1) | (rest == 9) | (rest - 11 <= 2)  # 11..13: uint16 wraps below 11
        if unknown.any():
            i = first + int(np.argmax(unknown))
            raise CodecError(f"evt3: word {i}: code {int(code[i])} is not EVT 3.0")
        at = first + np.flatnonzero(rest == _ADDR_X)
        x, p = words[at] & 0x7FF, (words[at] >> 11) & 1
        if np.any((rest >= _VECT_BASE_X) & (rest <= _VECT_8)):
            v_at, bit, vx, vp, (self.base_x, self.polarity) = _vector_events(words, code, first, self.base_x,
                                                                            self.polarity)
            order = np.argsort(np.r_[at * 16, v_at * 16 + bit], kind="stable")  # word order, then bit
            at, x, p = np.r_[at, v_at][order], np.r_[x, vx][order], np.r_[p, vp][order]
        # the state at each event: the latest TIME_HIGH, TIME_LOW and EVT_ADDR_Y before it
        low_count = np.cumsum(is_low, dtype=np.int32)

        def time_at(i):
            return high_table[np.searchsorted(high_at, i, "right")] | low_table[low_count[i]]
        t = time_at(at)
        skipped_y = int(np.searchsorted(y_at, first))  # upstream reads no y before the time is known
        y_table = np.r_[self.y, words[y_at[skipped_y:]] & 0x7FF].astype(np.int64)
        y = y_table[np.cumsum(is_y, dtype=np.int32)[at] - skipped_y]
        self.y = int(y_table[-1])
        # the start: the first TIME_LOW before the first event (the one that gave the time,
        # when it came now), else the time the packet came in at
        k = np.searchsorted(low_at, first - (not was_valid))
        end = at[0] if len(at) else len(words)
        if k < len(low_at) and low_at[k] < end:
            self.start_us = int(time_at(low_at[k]))
        else:
            self.start_us = carried_us
        if not was_valid and stamp_us is not None:
            delta = int(stamp_us) - (int(t[0]) if len(t) else self.start_us)
            if delta > 0 and delta % EVT3_CLOCK_US == 0:  # the stamp's upper bits
                t, high_table = t + delta, high_table + delta
                self.high_us += delta
                self.start_us += delta
        inside = (x < self.width) & (y < self.height)
        events = np.empty(int(np.count_nonzero(inside)), EVENT_DTYPE)
        if len(events) < len(at):
            self.outside += len(at) - len(events)
            t, x, y, p = t[inside], x[inside], y[inside], p[inside]
        events["t"], events["x"], events["y"], events["p"] = t, x, y, p
        if not triggers:
            return events
        at = first + np.flatnonzero(rest == _EXT_TRIGGER)
        out = np.empty(len(at), TRIGGER_DTYPE)
        out["t"] = time_at(at)
        out["edge"], out["id"] = words[at] & 1, (words[at] >> 8) & 0xF
        return events, out


def evt3_event_count(data) -> int:
    """The events an EVT 3.0 buffer carries (EVT_ADDR_X words and the set bits of VECT_12 and
    VECT_8), counted without decoding: what a dropped packet held."""
    words = _words(data)
    code = words >> 12
    vectors = words[(code == _VECT_12) | (code == _VECT_8)]
    bits = np.where((vectors >> 12) == _VECT_8, vectors & 0xFF, vectors & 0xFFF)
    set_bits = int(np.unpackbits(bits.astype(">u2").view(np.uint8)).sum()) if len(bits) else 0
    return int(np.count_nonzero(code == _ADDR_X)) + set_bits


def packet_event_count(payload) -> int:
    """The events of an EventPacket's CDR payload (``evt3_event_count`` of its buffer); 0 for a
    payload that is no EventPacket in EVT 3.0 (its decoding names what is wrong)."""
    try:
        msg = typestore().deserialize_cdr(bytes(payload), TYPES[EventPacket])
        return evt3_event_count(msg.events) if msg.encoding == "evt3" else 0
    except Exception:  # any malformed payload: counted as none here, rejected by the decoder
        return 0


def decode_evt3(data, width: int = SENSOR_WIDTH, height: int = SENSOR_HEIGHT) -> np.ndarray:
    """The events of a whole EVT 3.0 stream (one fresh ``Evt3Decoder``)."""
    return Evt3Decoder(width, height).decode(data)


# --- messages <-> CDR -------------------------------------------------------------------------
def _header(store, t_us: int, frame_id: str = ""):
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    ns = int(t_us) * 1000
    return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _t_us(header) -> int:
    return _stamp_ns(header) // 1000


_EYE_WORD = re.compile(r"(?<![a-z])(left|right)(?![a-z])")


def eye_of(topic: str | None, frame_id: str = "", what: str = "EventPacket") -> str:
    """The eye of an event topic (a word ``left`` or ``right`` in it: ``aec/sensor/left/events``,
    ``/stereo/right/events``, ``/cam_left/events``), else of its frame id."""
    for name in (topic or "", frame_id):
        found = set(_EYE_WORD.findall(name.lower()))
        if len(found) == 1:
            return found.pop()
    raise CodecError(f"{what} on {topic!r} with frame_id {frame_id!r}: neither names one eye "
                     "(left or right)")


def to_ros(message, seq: int = 0, after_us: int | None = None):
    """(typename, rosbags message object) of one of our messages; ``seq`` numbers an EventPacket
    on its topic, ``after_us`` is the end of the topic's previous packet (``encode_evt3``)."""
    store = typestore()
    typename = TYPES.get(type(message))
    if typename is None:
        raise CodecError(f"no ROS type for {type(message).__name__}")
    cls = store.types[typename]
    if isinstance(message, EventPacket):
        if message.eye not in FRAME_IDS:
            raise CodecError(f"EventPacket of eye {message.eye!r}: expected left or right")
        words = encode_evt3(message.events, message.t_start_us, message.t_end_us, message.width,
                            message.height, after_us)
        stamp_us = message.events["t"][0] if len(message.events) else message.t_start_us
        return typename, cls(header=_header(store, stamp_us, FRAME_IDS[message.eye]), height=int(message.height),
                             width=int(message.width), seq=int(seq), time_base=0, encoding="evt3",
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
                             pre_cyclovergence_deg=float(message.pre_cyclovergence),
                             controller=str(message.controller), seq=max(int(message.seq), 0))
    if isinstance(message, Reward):
        return typename, cls(header=_header(store, message.t_us), iteration=int(message.iteration),
                             reward=float(message.reward),
                             scale_errors=np.asarray(message.scale_errors, np.float64))
    return typename, _picture_to_ros(store, cls, message)


def _picture_to_ros(store, cls, message):
    if isinstance(message, EventImage):
        height, width, _ = message.rgb.shape
        return cls(header=_header(store, message.t_us, FRAME_IDS[message.eye]), height=height, width=width,
                   encoding="rgb8", is_bigendian=0, step=3 * width,
                   data=np.ascontiguousarray(message.rgb, np.uint8).reshape(-1))
    if isinstance(message, CameraModel):
        k = np.asarray(message.camera_matrix, np.float64)
        roi = store.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                              do_rectify=False)
        return cls(header=_header(store, message.t_us, FRAME_IDS[message.eye]), height=int(message.height),
                   width=int(message.width), distortion_model="plumb_bob", d=np.zeros(5), k=k.reshape(-1),
                   r=np.eye(3).reshape(-1), p=np.c_[k, np.zeros(3)].reshape(-1), binning_x=0, binning_y=0, roi=roi)
    if isinstance(message, HeadJointState):
        return cls(header=_header(store, message.t_us), name=list(message.names),
                   position=np.asarray(message.positions_rad, np.float64), velocity=np.zeros(0), effort=np.zeros(0))
    Stamped, Transform = store.types["geometry_msgs/msg/TransformStamped"], store.types["geometry_msgs/msg/Transform"]
    Vector3, Quaternion = store.types["geometry_msgs/msg/Vector3"], store.types["geometry_msgs/msg/Quaternion"]
    return cls(transforms=[Stamped(header=_header(store, message.t_us, f.parent), child_frame_id=f.child,
                                   transform=Transform(translation=Vector3(*map(float, f.translation_m)),
                                                       rotation=Quaternion(*map(float, f.rotation_xyzw))))
                           for f in message.transforms])


def _picture(typename: str, msg, topic: str | None):
    """One of the pictures from its rosbags message; what our pictures cannot be is a CodecError."""
    if typename == PICTURE_TYPES[EventImage]:
        height, width = int(msg.height), int(msg.width)
        if msg.encoding != "rgb8" or int(msg.step) != 3 * width or len(msg.data) != 3 * width * height:
            raise CodecError(f"Image: an rgb8 image of {width} x {height} px has step {3 * width} and "
                             f"{3 * width * height} bytes, got {msg.encoding!r}, step {msg.step}, {len(msg.data)} bytes")
        return EventImage(eye_of(topic, msg.header.frame_id, "Image"), _t_us(msg.header),
                          np.asarray(msg.data, np.uint8).reshape(height, width, 3).copy())
    if typename == PICTURE_TYPES[CameraModel]:
        return CameraModel(eye_of(topic, msg.header.frame_id, "CameraInfo"), _t_us(msg.header), int(msg.width),
                           int(msg.height), np.asarray(msg.k, np.float64).reshape(3, 3).copy())
    if typename == PICTURE_TYPES[HeadJointState]:
        if len(msg.name) != len(msg.position):
            raise CodecError(f"JointState: {len(msg.name)} names but {len(msg.position)} positions")
        return HeadJointState(_t_us(msg.header), tuple(msg.name), tuple(map(float, msg.position)))
    transforms = tuple(FrameTransform(t.header.frame_id, t.child_frame_id,
                                      (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z),
                                      (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                                       t.transform.rotation.w)) for t in msg.transforms)
    return EyeTransforms(_t_us(msg.transforms[0].header) if msg.transforms else 0, transforms,
                         static=(topic or "").rstrip("/").endswith("tf_static"))


def _packet(msg, eye: str, decoder: Evt3Decoder | None, format: int) -> EventPacket:
    if msg.encoding != "evt3":
        raise CodecError(f"EventPacket encoding {msg.encoding!r}: only evt3 is read")
    width, height = int(msg.width), int(msg.height)
    if format == 1:  # times after time_base, each packet on its own; the end in the stamp
        t0 = int(msg.time_base) // 1000
        events = decode_evt3(msg.events, width, height)
        events["t"] += t0
        return EventPacket(eye, t0, _t_us(msg.header), events, int(msg.seq), width, height)
    decoder = decoder or Evt3Decoder(width, height)
    decoder.width, decoder.height = width, height
    stamp_ns = _stamp_ns(msg.header)
    events = decoder.decode(msg.events, stamp_ns // 1000 if stamp_ns % 1000 == 0 else None)
    if not decoder.valid:  # no time in the stream yet: nothing decodes
        return EventPacket(eye, stamp_ns // 1000, stamp_ns // 1000, events, int(msg.seq), width, height)
    return EventPacket(eye, decoder.start_us, decoder.time_us, events, int(msg.seq), width, height)


def from_ros(typename: str, msg, topic: str | None = None, decoder: Evt3Decoder | None = None,
             format: int = FORMAT, eye: str | None = None):
    """One of our messages from a rosbags message object of ``typename``. An EventPacket's eye
    is ``eye``, else taken from ``topic`` (else its frame id); ``decoder`` is its topic's
    (a fresh one without)."""
    if typename == TYPES[EventPacket]:
        return _packet(msg, eye or eye_of(topic, msg.header.frame_id), decoder, format)
    if typename == TYPES[SaccadeMarker]:
        return SaccadeMarker(msg.kind, _t_us(msg.header), int(msg.fixation),
                             tuple(map(float, msg.target_left_px)), tuple(map(float, msg.target_right_px)))
    if typename == TYPES[Joints]:
        return Joints(_t_us(msg.header), float(msg.version_deg), float(msg.tilt_deg), float(msg.vergence_deg),
                      int(msg.fixation), msg.phase)
    if typename == TYPES[TorsionCommand]:
        return TorsionCommand(_t_us(msg.header), int(msg.iteration), float(msg.cycloversion_deg),
                              float(msg.cyclovergence_deg), float(msg.pre_cycloversion_deg),
                              float(msg.pre_cyclovergence_deg), int(msg.fixation),
                              getattr(msg, "controller", ""), int(getattr(msg, "seq", 0)))
    if typename == TYPES[Reward]:
        return Reward(_t_us(msg.header), int(msg.iteration), float(msg.reward),
                      tuple(map(float, msg.scale_errors)))
    if typename in PICTURE_TYPES.values():
        return _picture(typename, msg, topic)
    raise CodecError(f"unknown message type {typename!r}")


def _earlier_layout(typename: str, payload):
    """The message of bytes in the layout ``typename`` had before fields were appended to it
    (``EARLIER_LAYOUTS``), or None where it has none or they are not that either."""
    if typename not in EARLIER_LAYOUTS:
        return None
    try:
        return typestore().deserialize_cdr(bytes(payload), EARLIER_LAYOUTS[typename])
    except Exception:
        return None


class MessageEncoder:
    """Our messages -> (type name, CDR bytes) for one publisher or recording: each eye's
    EventPackets numbered (``seq``) from 0, as upstream drivers number a topic's messages, and
    their TIME_HIGH steps continued from the previous packet's end."""

    def __init__(self):
        self.seq: dict[str, int] = {}      # eye -> the next packet's number
        self.end_us: dict[str, int] = {}   # eye -> the last packet's end

    def encode(self, message) -> tuple[str, bytes]:
        if not isinstance(message, EventPacket):
            typename, msg = to_ros(message)
            return typename, bytes(typestore().serialize_cdr(msg, typename))
        seq = self.seq.get(message.eye, 0)
        typename, msg = to_ros(message, seq, self.end_us.get(message.eye))
        payload = bytes(typestore().serialize_cdr(msg, typename))
        self.seq[message.eye], self.end_us[message.eye] = seq + 1, int(message.t_end_us)
        return typename, payload


class MessageDecoder:
    """(type name, CDR bytes, topic) -> our messages for one subscriber or reader: one
    ``Evt3Decoder`` per event topic. ``format`` is the convention of the bytes (``FORMAT``)."""

    def __init__(self, format: int = FORMAT):
        if format not in (1, FORMAT):
            raise CodecError(f"wire format {format}: this codec reads 1 to {FORMAT}")
        self.format = format
        self.evt3: dict[str, Evt3Decoder] = {}   # topic (or eye, without one) -> its decoder

    def decode(self, typename: str, payload, topic: str | None = None, eye: str | None = None):
        """A message from CDR bytes; a payload that is not a valid ``typename`` is a CodecError."""
        if typename not in TYPES.values():
            raise CodecError(f"unknown message type {typename!r}")
        try:
            msg = typestore().deserialize_cdr(bytes(payload), typename)
        except Exception as exc:
            msg = _earlier_layout(typename, payload)
            if msg is None:
                raise CodecError(f"{typename}: malformed CDR payload ({type(exc).__name__}: {exc})") from None
        if typename != TYPES[EventPacket]:
            return from_ros(typename, msg, topic)
        eye = eye or eye_of(topic, msg.header.frame_id)
        decoder = self.evt3.setdefault(topic or eye, Evt3Decoder(int(msg.width), int(msg.height)))
        return from_ros(typename, msg, decoder=decoder, format=self.format, eye=eye)


def encode(message) -> tuple[str, bytes]:
    """(typename, CDR bytes) of one message on its own (an EventPacket numbered 0)."""
    return MessageEncoder().encode(message)


def decode(typename: str, payload, topic: str | None = None) -> object:
    """A message from CDR bytes on its own (a fresh decoder: exact for our packets, which
    carry their time); a payload that is not a valid ``typename`` is a CodecError."""
    return MessageDecoder().decode(typename, payload, topic)
