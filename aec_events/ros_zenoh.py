"""rmw_zenoh's wire format, so that ROS 2 nodes on zenoh (Jazzy and later, rmw_zenoh_cpp) see ours
and ours see theirs (docs/ros2.md).

The format, as rmw_zenoh's design document and sources define it:

- A topic's samples go on ``<domain>/<topic without its leading slash>/<DDS type name>/<type hash>``,
  e.g. ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``: the type name as DDS
  registers it, the hash the RIHS01 hash of the type's description (REP-2011, computed here by
  rosbags' ``hash_rihs01``, the algorithm of rosidl_generator_type_description).
- Every sample carries a 33-byte attachment (zenoh's own serialization of the three values):
  the publisher's sequence number (int64 little endian, from 1), the source time (int64 little
  endian, nanoseconds since the epoch), 16, the length of what follows, and the publisher's
  16-byte gid. A subscriber drops a sample without it.
- The graph is discovered through liveliness tokens under the ``@ros2_lv`` admin space: one per
  node, ``@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>``, and one
  per publisher (``MP``) or subscription (``MS``), ``.../<node id>/<entity id>/MP/<enclave>/
  <namespace>/<node>/<topic>/<DDS type name>/<type hash>/<QoS>``, every ``/`` inside a name
  written ``%`` (``/`` alone: ``%``). The QoS is written field by field, each left empty where
  it equals rmw_zenoh's default (``Qos.keyexpr``).
- An entity's gid is the XXH3 128-bit hash of its token, low 64 bits first, each little endian.

The pure functions write and read these strings and bytes; ``RosNode`` is one zenoh session
seen as one ROS 2 node: its tokens, its publishers and subscriptions.
"""

from __future__ import annotations

import re
import struct
import time
from dataclasses import dataclass
from functools import lru_cache

ADMIN_SPACE = "@ros2_lv"
NAMESPACE = "/aec"            # our nodes' ROS namespace: /aec/sensor, /aec/encoder, ...
DOMAIN_IDS = range(0, 233)    # the ROS_DOMAIN_ID values ROS 2 documents
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
ATTACHMENT = struct.Struct("<qqB16s")   # sequence number, source time ns, gid length, gid
GID_BYTES = 16

# rmw's QoS enums (rmw/types.h) and its infinite duration (sec, nsec)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC = 1
INFINITE = (9223372036, 854775807)

_DDS_TYPE = re.compile(r"([A-Za-z]\w*)::(msg)::dds_::([A-Za-z]\w*)_")
_TYPE_HASH = re.compile(r"RIHS01_[0-9a-f]{64}")


class RmwFormatError(ValueError):
    """A key or attachment not in rmw_zenoh's format; ``reason`` names the kind (a node's drop
    counter): ``wrong_type``, ``no_attachment`` or ``bad_attachment``."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


# --- names ------------------------------------------------------------------------------------
def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``, the name DDS (and rmw_zenoh) registers."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def ros_type_name(dds_type: str) -> str:
    """``pkg::msg::dds_::Name_`` -> ``pkg/msg/Name``."""
    match = _DDS_TYPE.fullmatch(dds_type)
    if match is None:
        raise RmwFormatError("wrong_type", f"{dds_type!r} is not a DDS message type name (pkg::msg::dds_::Name_)")
    return "/".join(match.groups())


@lru_cache(maxsize=None)
def type_hash(ros_type: str) -> str:
    """The RIHS01 hash of one of the codec's types (ours, upstream's and the standard ones)."""
    from .codec import typestore
    return typestore().hash_rihs01(ros_type)


def mangle(name: str) -> str:
    """A name inside a token: each ``/`` written ``%``."""
    return name.replace("/", "%")


def qualified(topic: str) -> str:
    """The fully qualified ROS name of a topic given with or without its leading slash."""
    return "/" + topic.strip("/")


def topic_key(domain_id: int, topic: str, ros_type: str) -> str:
    """The key a topic's samples go on."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def split_topic_key(key: str) -> tuple[int, str, str, str]:
    """(domain, topic with its leading slash, ROS type, type hash) of a topic's key."""
    parts = key.split("/")
    if len(parts) < 4 or re.fullmatch(r"[0-9]+", parts[0]) is None:  # str.isdigit takes "¹" too
        raise RmwFormatError("wrong_type", f"{key}: not <domain>/<topic>/<type>/<hash>")
    if _TYPE_HASH.fullmatch(parts[-1]) is None:
        raise RmwFormatError("wrong_type", f"{key}: does not end in a RIHS01 type hash")
    try:
        ros_type = ros_type_name(parts[-2])
    except RmwFormatError as exc:
        raise RmwFormatError(exc.reason, f"{key}: {exc}") from None
    return int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type, parts[-1]


# --- tokens -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Qos:
    """A ROS 2 QoS profile (rmw's enums, durations as (sec, nsec)); the defaults are
    rmw_zenoh's, which its tokens leave out."""
    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: int = AUTOMATIC
    liveliness_lease: tuple[int, int] = INFINITE

    def keyexpr(self) -> str:
        """``reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,lease
        s,ns``, a value written only where it differs from the default."""
        d = Qos()
        groups = [[(self.reliability, d.reliability)], [(self.durability, d.durability)],
                  [(self.history, d.history), (self.depth, d.depth)],
                  zip(self.deadline, d.deadline), zip(self.lifespan, d.lifespan),
                  [(self.liveliness, d.liveliness), *zip(self.liveliness_lease, d.liveliness_lease)]]
        return ":".join(",".join("" if value == default else str(value) for value, default in group)
                        for group in groups)


# what our publishers do (transport.declare_publisher: lossless, blocking when congested), in
# rmw_zenoh's terms: RELIABLE + KEEP_ALL is the profile it gives congestion control BLOCK
LOSSLESS = Qos(history=KEEP_ALL)


def node_token(domain_id: int, zid: str, node_id: int, name: str, namespace: str = "/",
               enclave: str = "/") -> str:
    """A node's liveliness token."""
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(node_id), NODE, mangle(enclave),
                     mangle(namespace), mangle(name)])


def entity_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, node_name: str,
                 topic: str, ros_type: str, qos: Qos = Qos(), namespace: str = "/", enclave: str = "/") -> str:
    """A publisher's (``MP``) or subscription's (``MS``) liveliness token."""
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(entity_id), kind, mangle(enclave),
                     mangle(namespace), mangle(node_name), mangle(qualified(topic)), dds_type_name(ros_type),
                     type_hash(ros_type), qos.keyexpr()])


def gid(token: str) -> bytes:
    """An entity's gid: XXH3-128 of its token, the low 64 bits then the high, little endian
    (what rmw_zenoh copies out of the hash on a little-endian machine)."""
    import xxhash
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_BYTES, "little")


# --- attachments ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_BYTES:
            raise ValueError(f"a gid has {GID_BYTES} bytes, not {len(self.gid)}")
        return ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_BYTES, self.gid)

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        if data is None:
            raise RmwFormatError("no_attachment", "no attachment (rmw_zenoh drops such a sample)")
        if len(data) != ATTACHMENT.size:
            raise RmwFormatError("bad_attachment", f"an attachment of {len(data)} bytes, not {ATTACHMENT.size}")
        sequence_number, source_timestamp_ns, gid_length, gid_bytes = ATTACHMENT.unpack(data)
        if gid_length != GID_BYTES:
            raise RmwFormatError("bad_attachment", f"an attachment whose gid has {gid_length} bytes, not {GID_BYTES}")
        return cls(sequence_number, source_timestamp_ns, gid_bytes)


@dataclass(frozen=True)
class TopicSample:
    """A sample read by rmw_zenoh's rules, in the shape of the plain one (``key_expr``: the
    topic without its leading slash, our key; ``encoding``: the ROS type; ``payload``: the CDR
    bytes as zenoh gave them), so that what reads plain samples reads it unchanged."""
    key_expr: str
    encoding: str
    payload: object
    attachment: Attachment


def read_sample(sample, topics: dict[str, str]) -> TopicSample:
    """A zenoh sample on a topic's key as ``TopicSample``; ``topics``: the topics expected
    (fully qualified) and their ROS types. Another topic, type or type hash, or no valid
    attachment, is an RmwFormatError."""
    key = str(sample.key_expr)
    _, topic, ros_type, hash_ = split_topic_key(key)
    if topics.get(topic) != ros_type:
        raise RmwFormatError("wrong_type", f"{key}: not a topic of ours with type {ros_type}")
    if hash_ != type_hash(ros_type):
        raise RmwFormatError("wrong_type", f"{key}: {ros_type} hashes to {type_hash(ros_type)} here (another definition)")
    try:
        attachment = Attachment.decode(None if sample.attachment is None else sample.attachment.to_bytes())
    except RmwFormatError as exc:
        raise RmwFormatError(exc.reason, f"{key}: {exc}") from None
    return TopicSample(topic.lstrip("/"), ros_type, sample.payload, attachment)


# --- a session as a ROS 2 node -----------------------------------------------------------------
class RosPublisher:
    """A ROS 2 publisher: a lossless zenoh publisher on the topic's key (``LOSSLESS``), its
    token, and on every sample the attachment (sequence numbers from 1, the wall clock)."""

    def __init__(self, session, key: str, token: str, ros_type: str):
        import zenoh
        self.key, self.token_key, self.ros_type = key, token, ros_type
        self.gid = gid(token)
        self.sequence_number = 0   # of the last sample put
        self._publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = session.liveliness().declare_token(token)

    def put(self, payload, encoding: str | None = None) -> None:
        """Put CDR bytes; ``encoding``, where given, must be the topic's type (rmw_zenoh leaves
        a sample's encoding at zenoh's default: the type is in the key)."""
        if encoding is not None and str(encoding) != self.ros_type:
            raise ValueError(f"a {encoding} on {self.key}, whose type is {self.ros_type}")
        self.sequence_number += 1
        attachment = Attachment(self.sequence_number, time.time_ns(), self.gid)
        self._publisher.put(payload, attachment=attachment.encode())

    def undeclare(self) -> None:
        self._token.undeclare()
        self._publisher.undeclare()


class RosNode:
    """One zenoh session as one ROS 2 node ``<namespace>/<name>`` on a ROS domain: its token, a
    token per publisher and subscription (entity ids counted from 1, the node's being 0, as
    rmw_zenoh counts a context's), rmw_zenoh's keys and attachments."""

    def __init__(self, session, domain_id: int, name: str, namespace: str = NAMESPACE):
        if domain_id not in DOMAIN_IDS:
            raise ValueError(f"ROS domain id {domain_id}: ROS 2 takes 0 to {DOMAIN_IDS[-1]}")
        self.session, self.domain_id, self.name, self.namespace = session, int(domain_id), name, namespace
        self.zid = str(session.info.zid())
        self.node_id = 0
        self._next_entity_id = 1
        self.token_key = node_token(self.domain_id, self.zid, self.node_id, name, namespace)
        self._tokens = [session.liveliness().declare_token(self.token_key)]
        self._publishers: list[RosPublisher] = []

    def _entity_token(self, kind: str, topic: str, ros_type: str) -> str:
        entity_id, self._next_entity_id = self._next_entity_id, self._next_entity_id + 1
        return entity_token(self.domain_id, self.zid, self.node_id, entity_id, kind, self.name, topic,
                            ros_type, LOSSLESS, self.namespace)

    def publisher(self, topic: str, ros_type: str) -> RosPublisher:
        publisher = RosPublisher(self.session, topic_key(self.domain_id, topic, ros_type),
                                 self._entity_token(PUBLISHER, topic, ros_type), ros_type)
        self._publishers.append(publisher)
        return publisher

    def subscribe(self, key_expr: str, topics: dict[str, str], callback, on_dropped):
        """A zenoh subscriber on the keys of the topics under the plain ``key_expr`` (e.g.
        ``aec/sensor/**``), and a subscription token for each of ``topics`` (topic -> ROS type).
        ``callback`` gets each valid sample as a TopicSample, ``on_dropped(reason, detail)`` hears
        of the others. The caller undeclares the subscriber."""
        import zenoh
        expected = {qualified(topic): ros_type for topic, ros_type in topics.items()}

        def on_sample(sample):
            try:
                read = read_sample(sample, expected)
            except RmwFormatError as exc:
                on_dropped(exc.reason, str(exc))
            else:
                callback(read)
        rmw_key_expr = zenoh.KeyExpr.autocanonize(f"{self.domain_id}/{key_expr.strip('/')}/*/*")
        subscriber = self.session.declare_subscriber(rmw_key_expr, on_sample)
        liveliness = self.session.liveliness()  # tokens after the subscriber, as rmw_zenoh does
        self._tokens += [liveliness.declare_token(self._entity_token(SUBSCRIPTION, topic, ros_type))
                         for topic, ros_type in topics.items()]
        return subscriber

    def close(self) -> None:
        for publisher in self._publishers:
            publisher.undeclare()
        for token in reversed(self._tokens):
            token.undeclare()
        self._publishers, self._tokens = [], []
